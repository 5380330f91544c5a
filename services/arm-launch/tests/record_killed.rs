#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! A recorder killed mid-run: `arm-launch` runs the loop with `arm-record`, the test
//! SIGKILLs `arm-record` once `run.mcap` holds a few chunks, and the file it leaves must read
//! with a streaming reader up to its last complete chunk: Python's `mcap.reader.make_reader`
//! (installed by `scripts/setup.sh`) and the Rust `mcap` crate's message stream, which must
//! agree. The recorder of before wrote each chunk's header with a placeholder length first,
//! so such a file did not read at all.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

mod common;
use common::{child_named, launch_recorded, serial, tmp};

/// Messages per topic, read with the Rust crate's streaming reader: to the end of the data,
/// or to where a file without its end stops.
fn read_rust(bytes: &[u8]) -> BTreeMap<String, u64> {
    let mut topics = BTreeMap::new();
    let opts = mcap::read::Options::IgnoreEndMagic.into();
    for m in mcap::MessageStream::new_with_options(bytes, opts).unwrap() {
        match m {
            Ok(m) => *topics.entry(m.channel.topic.clone()).or_default() += 1,
            Err(mcap::McapError::UnexpectedEof) => break,
            Err(e) => panic!("the Rust reader failed: {e}"),
        }
    }
    topics
}

/// Messages per topic, read with Python's `mcap.reader.make_reader` from a pipe: on a stream
/// it is the streaming reader (on a seekable file it first looks for the summary at the end,
/// which a killed recorder never wrote). Returns the counts and how the stream ended.
fn read_python(path: &Path) -> (BTreeMap<String, u64>, String) {
    let script = r#"
import json, sys
from mcap.reader import make_reader
from mcap.exceptions import EndOfFile
reader = make_reader(sys.stdin.buffer)
assert type(reader).__name__ == "NonSeekingReader", type(reader)
counts, end = {}, "footer"
try:
    # In file order: in log-time order the reader holds messages back until the end.
    for _schema, channel, _message in reader.iter_messages(log_time_order=False):
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
except EndOfFile:
    end = "eof"  # the data stops after its last complete record: no summary, no footer
print(json.dumps({"counts": counts, "end": end}))
"#;
    let o = Command::new("sh")
        .args(["-c", "cat \"$1\" | python3 -c \"$2\"", "sh"])
        .arg(path)
        .arg(script)
        .output()
        .unwrap_or_else(|e| panic!("running python3 (scripts/setup.sh installs mcap): {e}"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !err.contains("No module named 'mcap'"),
        "the Python mcap package is missing: run scripts/setup.sh\n{err}"
    );
    assert!(o.status.success(), "the Python reader failed:\n{err}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    (
        serde_json::from_value(v["counts"].clone()).unwrap(),
        v["end"].as_str().unwrap().to_owned(),
    )
}

#[test]
fn a_killed_recorder_leaves_a_recording_that_reads_to_its_last_complete_chunk() {
    let _turn = serial();
    let dir = tmp("record_killed");
    // Long enough that the kill lands mid-run; the launcher is stopped after it. A few
    // chunks on disk first (zstd-compressed JSON: some tens of kB each).
    let (mut launch, pid) = launch_recorded(
        &dir,
        60.0,
        &[
            "--domain",
            "sys_record_killed",
            "--ndo",
            "on",
            "--no-plots",
            "--no-preflight",
        ],
        100_000,
    );
    let launcher = launch.0.id();
    let mcap_path = dir.join("out").join("ndo_on").join("run.mcap");
    let st = Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    arm_testkit::wait_until(
        Duration::from_secs(30),
        || child_named(launcher, "arm-record").is_none(),
        || "arm-record did not die".to_owned(),
    );
    let _ = Command::new("kill")
        .args(["-TERM", &launcher.to_string()])
        .status();
    arm_testkit::wait_until(
        Duration::from_secs(120),
        || launch.0.try_wait().unwrap().is_some(),
        || "arm-launch did not stop".to_owned(),
    );

    let bytes = std::fs::read(&mcap_path).unwrap();
    // Record by record, as a streaming reader goes: the compressed chunk data may hold
    // eight 0xFF bytes in a row by chance.
    let walk = arm_record::writer::walk_records(&bytes);
    assert!(walk.chunks >= 1, "{walk:?}");
    assert_eq!(
        walk.placeholders, 0,
        "no placeholder length in the file: {walk:?}"
    );
    let rust = read_rust(&bytes);
    let (python, end) = read_python(&mcap_path);
    assert_eq!(end, "eof", "a killed recorder wrote no footer");
    assert_eq!(rust, python, "both readers read the same complete chunks");
    for topic in ["/arm/sensor", "/arm/estimate", "/arm/command"] {
        let n = rust.get(topic).copied().unwrap_or(0);
        assert!(n >= 100, "{topic}: {n} messages in {rust:?}");
    }
    println!(
        "killed recorder: {} bytes, messages per topic {rust:?}",
        bytes.len()
    );
}
