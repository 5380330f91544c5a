//! The loop's topology as data: a fourth process, the example pass-through filter between
//! estimator and controller (`config/topology-filter.toml`, `examples/pass_through_stage.rs`),
//! runs from the table alone, with no change to the launcher. Real processes over real
//! iceoryx2 in lockstep; the filter forwards every estimate unchanged, so the paper run's
//! `run.csv` keeps its recorded SHA-256 through four processes.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use arm_report::summary::read_summary;
use arm_schema::StageSummary;

mod common;
use common::{
    bin_dir, golden_run_csv_sha256, launcher_in, lockstep_launcher, scenario_with, serial,
    sha256_hex, tmp,
};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .unwrap()
        .to_path_buf()
}

/// The example stage, built if `scripts/test.sh` has not (it builds the examples first).
fn example_stage(bins: &Path) -> PathBuf {
    let exe = bins.join("examples").join("pass-through-stage");
    if !exe.exists() {
        let st = Command::new(env!("CARGO"))
            .args([
                "build",
                "-p",
                "arm-examples",
                "--example",
                "pass-through-stage",
            ])
            .current_dir(repo())
            .status()
            .unwrap();
        assert!(st.success(), "building the example stage failed");
    }
    assert!(exe.exists(), "{} missing", exe.display());
    exe
}

#[test]
fn a_four_stage_loop_runs_from_the_table_and_keeps_the_paper_runs_bytes() {
    let _one = serial();
    let bins = bin_dir();
    example_stage(&bins);
    let d = tmp("topology4");
    let cfg = scenario_with(&d, 20.0, &[]);
    let out = d.join("out");
    let table = repo().join("config/topology-filter.toml");
    // Recorded: the recorder takes its channels from the same table.
    let st = launcher_in(&bins, &cfg, &out, &["--domain", "sys_topo4"])
        .args(["--mode", "lockstep", "--ndo", "on", "--no-plots"])
        .arg("--topology")
        .arg(&table)
        .status()
        .unwrap();
    assert!(
        st.success(),
        "arm-launch --topology {} failed: {st}",
        table.display()
    );
    let run = out.join("ndo_on");
    let csv = std::fs::read(run.join("run.csv")).unwrap();
    assert_eq!(
        sha256_hex(&csv),
        golden_run_csv_sha256("ndo_on"),
        "run.csv through the filter differs from the recorded three-process run"
    );
    // The filter ran as a stage of the loop: its own log and summary, merged into the run's.
    let rows = std::fs::read_to_string(run.join("filter.csv")).unwrap();
    assert_eq!(rows.lines().count(), 20_001, "header + one row per cycle");
    let f: StageSummary = arm_testkit::read_json(&run.join("filter_summary.json"));
    assert_eq!(f.role, "filter");
    assert_eq!((f.cycles, f.lost_samples, f.invalid_inputs), (20_000, 0, 0));
    let s = read_summary(&run.join("summary.json")).unwrap();
    assert!(s.completed, "{:?}", s.warnings);
    assert!(s.processes.as_ref().unwrap().contains_key("filter"));
    assert_eq!(
        s.latency_ns.as_ref().unwrap()["filter_compute"].count,
        20_000
    );
    // Every service of the table recorded, each cycle's sample on each, none absent.
    let counts: arm_record::RecordCounts = arm_testkit::read_json(&run.join("record.json"));
    let channels: Vec<(&str, u64, u64)> = counts
        .channels
        .iter()
        .map(|c| (c.topic.as_str(), c.messages, c.missing))
        .collect();
    assert_eq!(
        channels,
        [
            ("/arm/sensor", 20_000, 0),
            ("/arm/estimate", 20_000, 0),
            ("/arm/estimate/filtered", 20_000, 0),
            ("/arm/command", 20_000, 0),
        ]
    );
    assert!(counts.final_sample);
    // The controller read the filter's service, not the estimator's.
    let log = std::fs::read_to_string(run.join("controller.log")).unwrap_or_default();
    assert!(!log.contains("ERROR"), "{log}");
}

#[test]
fn a_table_that_is_no_loop_is_refused_before_anything_starts() {
    let bins = bin_dir();
    let d = tmp("topology_bad");
    let cfg = scenario_with(&d, 1.0, &[]);
    let text = std::fs::read_to_string(repo().join("config/topology.toml")).unwrap();
    // The controller reads a service nobody publishes.
    let bad = text.replace(
        "input = { service = \"arm/estimate\", contract = \"StateEstimate\" }",
        "input = { service = \"arm/estimate/nobody\", contract = \"StateEstimate\" }",
    );
    assert_ne!(bad, text);
    let table = d.join("bad.toml");
    std::fs::write(&table, bad).unwrap();
    let out = d.join("out");
    let o = lockstep_launcher(&bins, &cfg, &out, "sys_topo_bad")
        .arg("--topology")
        .arg(&table)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("bad.toml")
            && err.contains("nobody publishes its input \"arm/estimate/nobody\""),
        "{err}"
    );
    // Refused before any process ran: no log of any role.
    assert!(!out.join("ndo_on").join("driver.log").exists());
}
