#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! The recorder in a real run: `arm-launch` starts `arm-record` next to the loop's three
//! processes (real iceoryx2 shared memory), and `run.mcap`, read back with the `mcap` crate,
//! holds one message per cycle on each channel with the values of `run.csv`.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use arm_report::csv::read_run_csv;
use arm_report::summary::read_summary;
use serde_json::Value;

mod common;
use common::{bin_dir, launcher_in, scenario_with, serial, tmp};

/// One realtime run, NDO on, nothing but the logs.
const QUICK: [&str; 4] = ["--ndo", "on", "--no-plots", "--no-preflight"];

/// The messages of one topic by their `seq` (events by position).
type Topic = BTreeMap<u64, Value>;

fn read_mcap(path: &Path) -> (BTreeMap<String, Topic>, Vec<Value>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    let mut events = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(
            (
                schema.encoding.as_str(),
                m.channel.message_encoding.as_str()
            ),
            ("jsonschema", "json")
        );
        let v: Value = serde_json::from_slice(&m.data).unwrap();
        if m.channel.topic == "/arm/events" {
            events.push(v);
            continue;
        }
        let seq = v["seq"].as_u64().unwrap();
        assert_eq!(u64::from(m.sequence), seq, "MCAP sequence = tick");
        let again = topics
            .entry(m.channel.topic.clone())
            .or_default()
            .insert(seq, v);
        assert!(again.is_none(), "{} has seq {seq} twice", m.channel.topic);
    }
    (topics, events)
}

/// `v[key]` as the `n` numbers of a link array, bit patterns.
fn bits(v: &Value, key: &str, n: usize) -> Vec<u64> {
    let a = v[key].as_array().unwrap_or_else(|| panic!("{key} in {v}"));
    assert_eq!(a.len(), n, "{key} holds the n used links only");
    a.iter().map(|x| x.as_f64().unwrap().to_bits()).collect()
}

fn want(a: &[f64]) -> Vec<u64> {
    a.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_realtime_run_records_every_cycle_on_each_channel_with_the_values_of_run_csv() {
    let _turn = serial();
    let dir = tmp("record");
    let cfg = scenario_with(&dir, 2.0, &[]);
    let out = dir.join("out");
    let o = launcher_in(&bin_dir(), &cfg, &out, &["--domain", "sys_record"])
        .args(QUICK)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run = out.join("ndo_on");
    let csv = read_run_csv(&run.join("run.csv")).unwrap();
    let summary = read_summary(&run.join("summary.json")).unwrap();
    let n = csv.n;
    let cycles = csv.records.len() as u64;
    assert_eq!(cycles, 2000, "2 s at 1 kHz");
    let (topics, events) = read_mcap(&run.join("run.mcap"));
    let (sensor, estimate, command) = (
        &topics["/arm/sensor"],
        &topics["/arm/estimate"],
        &topics["/arm/command"],
    );
    for (name, t) in [
        ("sensor", sensor),
        ("estimate", estimate),
        ("command", command),
    ] {
        assert_eq!(t.len() as u64, cycles, "{name}: one message per cycle");
        assert_eq!(
            t.keys().copied().collect::<Vec<_>>(),
            (0..cycles).collect::<Vec<_>>()
        );
    }
    for r in &csv.records {
        let (s, e) = (&sensor[&r.seq], &estimate[&r.seq]);
        assert_eq!(s["sim_time_s"].as_f64().unwrap().to_bits(), r.t.to_bits());
        assert_eq!(bits(s, "link_pos_rad", n), want(&r.q_l[..n]));
        assert_eq!(bits(s, "motor_pos_rad", n), want(&r.q_a[..n]));
        assert_eq!(bits(s, "link_vel_rad_s", n), want(&r.dq_l[..n]));
        assert_eq!(bits(s, "motor_vel_rad_s", n), want(&r.dq_a[..n]));
        assert_eq!(bits(s, "f_link_nm", n), want(&r.f_l[..n]));
        assert_eq!(bits(s, "f_motor_nm", n), want(&r.f_a[..n]));
        assert_eq!(bits(e, "link_vel_hat_rad_s", n), want(&r.dq_l_hat[..n]));
        assert_eq!(bits(e, "motor_vel_hat_rad_s", n), want(&r.dq_a_hat[..n]));
        assert_eq!(bits(e, "f_hat_link_nm", n), want(&r.fhat_l[..n]));
        assert_eq!(bits(e, "f_hat_motor_nm", n), want(&r.fhat_a[..n]));
        // run.csv's u is what the driver applied over [t_k, t_k+1): the next sample says so,
        // and it is command k whenever the next sample names command k as applied.
        if let Some(next) = sensor.get(&(r.seq + 1)) {
            assert_eq!(bits(next, "applied_torque_nm", n), want(&r.u[..n]));
            if next["applied_cmd_seq"].as_u64() == Some(r.seq) {
                assert_eq!(bits(&command[&r.seq], "torque_nm", n), want(&r.u[..n]));
            }
        }
    }
    let kinds: Vec<&str> = events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds.last(), Some(&"final_sample"), "{kinds:?}");
    assert!(!kinds.contains(&"missing_samples"), "{events:?}");
    if summary.safe_stop.is_none() {
        let misses = kinds.iter().filter(|k| **k == "deadline_miss").count() as u64;
        assert_eq!(Some(misses), summary.deadline_misses, "{events:?}");
    }
    let counts: Value =
        serde_json::from_slice(&std::fs::read(run.join("record.json")).unwrap()).unwrap();
    assert_eq!(counts["sensor"], cycles);
    assert!(
        summary.warnings.iter().all(|w| !w.contains("recording")),
        "{:?}",
        summary.warnings
    );
}

#[test]
fn no_record_runs_the_loop_without_a_recorder() {
    let _turn = serial();
    let dir = tmp("no-record");
    let cfg = scenario_with(&dir, 0.3, &[]);
    let out = dir.join("out");
    let o = launcher_in(
        &bin_dir(),
        &cfg,
        &out,
        &["--no-record", "--domain", "sys_norecord"],
    )
    .args(QUICK)
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run = out.join("ndo_on");
    assert!(run.join("run.csv").exists());
    assert!(!run.join("run.mcap").exists());
    assert!(!run.join("recorder.log").exists());
}

#[test]
fn a_recorder_that_cannot_start_is_a_warning_and_the_run_goes_on() {
    let _turn = serial();
    let dir = tmp("record-fails");
    let cfg = scenario_with(&dir, 0.3, &[]);
    // A bin folder whose arm-record exits at once: the loop's binaries, a broken recorder.
    let bins = dir.join("bins");
    std::fs::create_dir_all(&bins).unwrap();
    for b in ["arm-driver-sim", "arm-estimator", "arm-controller"] {
        std::os::unix::fs::symlink(bin_dir().join(b), bins.join(b)).unwrap();
    }
    let fake = bins.join("arm-record");
    std::fs::write(&fake, "#!/bin/sh\necho 'no disk for you' >&2\nexit 7\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = dir.join("out");
    let o = launcher_in(&bins, &cfg, &out, &["--domain", "sys_recfail"])
        .args(QUICK)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("no recording") && stderr.contains("no disk for you"),
        "{stderr}"
    );
    let summary = read_summary(&out.join("ndo_on").join("summary.json")).unwrap();
    assert!(
        summary
            .warnings
            .iter()
            .any(|w| w.contains("exited (exit status: 7)")),
        "{:?}",
        summary.warnings
    );
    assert!(summary.safe_stop.is_none());
}

#[test]
fn the_driver_does_not_start_its_loop_on_an_onlooker_alone() {
    use common::Proc;
    use std::time::Duration;
    let _turn = serial();
    let dir = tmp("onlooker-first");
    let cfg = scenario_with(&dir, 1.0, &[]);
    let domain = "sys_onlooker";
    // The recorder subscribes first, then the controller publishes; no estimator comes.
    let ready = dir.join("ready");
    let mut rec = Command::new(bin_dir().join("arm-record"))
        .args(["--domain", domain, "--out"])
        .arg(dir.join("r.mcap"))
        .arg("--ready-file")
        .arg(&ready)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    arm_testkit::poll_until(Duration::from_secs(20), || ready.exists());
    assert!(ready.exists(), "the recorder subscribed");
    let mut ctl = Proc::start(
        "arm-controller",
        &cfg,
        domain,
        &dir,
        &["--mode", "lockstep"],
    );
    arm_testkit::poll_until(Duration::from_secs(20), || {
        ctl.log_text().contains("waiting for estimates")
    });
    let mut driver = Proc::start(
        "arm-driver-sim",
        &cfg,
        domain,
        &dir,
        &["--mode", "lockstep", "--connect-timeout-s", "2"],
    );
    let st = driver.wait(Duration::from_secs(30));
    let log = driver.log_text();
    // Not "no command for sample 0": sample 0 was never sent to a loop without estimator.
    assert!(!st.success() && log.contains("did not connect"), "{log}");
    ctl.signal(nix::sys::signal::Signal::SIGINT);
    ctl.wait(Duration::from_secs(10));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(rec.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    assert!(rec.wait().unwrap().success());
    let counts: Value =
        serde_json::from_slice(&std::fs::read(dir.join("record.json")).unwrap()).unwrap();
    assert_eq!(counts["sensor"], 0, "{counts}");
}
