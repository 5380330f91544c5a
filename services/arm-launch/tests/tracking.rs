//! Motion through the three processes over real iceoryx2: `config/paper_tracking.toml` in
//! lockstep gives the in-process `run.csv` byte for byte and the same bytes twice, meets the
//! paper's 0.02 rad while moving with the NDO (and reports the figure without it), and does
//! so in realtime too; the three-link scenario meets its tolerances.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use arm_report::summary::{read_summary, Summary};

mod common;
use common::{bin_dir, launcher_in, serial, tmp};

fn config(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name)
}

fn launch(cfg: &Path, out: &Path, extra: &[&str]) {
    let o = launcher_in(&bin_dir(), cfg, out, extra)
        .args(["--no-plots", "--no-record"])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "arm-launch {extra:?}: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
}

fn tracking_max(run: &Path) -> (Summary, Vec<f64>) {
    let s = read_summary(&run.join("summary.json")).unwrap();
    let t = s
        .tracking
        .clone()
        .expect("a run with [motion] reports its tracking");
    let max = t.tracking_max_rad.clone();
    (s, max)
}

#[test]
fn a_lockstep_tracking_run_is_the_in_process_run_byte_for_byte_and_meets_0_02_rad() {
    let _one = serial();
    let d = tmp("tracking_lockstep");
    let cfg = config("paper_tracking.toml");
    let (a, b, p) = (d.join("a"), d.join("b"), d.join("in"));
    launch(&cfg, &a, &["--mode", "lockstep", "--domain", "sys_trk_a"]);
    launch(
        &cfg,
        &b,
        &["--mode", "lockstep", "--domain", "sys_trk_b", "--ndo", "on"],
    );
    launch(&cfg, &p, &["--in-process"]);
    for setting in ["ndo_on", "ndo_off"] {
        let csv = std::fs::read(a.join(setting).join("run.csv")).unwrap();
        assert!(
            csv.starts_with(b"t,")
                && std::str::from_utf8(&csv[..4000])
                    .unwrap()
                    .contains(",qd1,qd2\n")
        );
        assert!(
            csv == std::fs::read(p.join(setting).join("run.csv")).unwrap(),
            "{setting}: three processes and in-process differ"
        );
    }
    assert!(
        std::fs::read(a.join("ndo_on/run.csv")).unwrap()
            == std::fs::read(b.join("ndo_on/run.csv")).unwrap(),
        "two lockstep runs differ"
    );
    let (s, on) = tracking_max(&a.join("ndo_on"));
    assert!(on.iter().all(|&e| e < 0.02), "NDO on: {on:?}");
    let goal = &s.tracking.as_ref().unwrap().goals[0];
    assert_eq!(goal.result, "succeeded", "{}", goal.detail);
    assert!(goal.slowdown > 1.0);
    // Without the NDO the same figure, reported for comparison: the disturbances win.
    let (_, off) = tracking_max(&a.join("ndo_off"));
    assert!(off.iter().all(|&e| e > 0.1), "NDO off: {off:?}");
}

#[test]
fn a_realtime_tracking_run_meets_0_02_rad() {
    let _one = serial();
    let d = tmp("tracking_realtime");
    let out = d.join("rt");
    launch(
        &config("paper_tracking.toml"),
        &out,
        &["--domain", "sys_trk_rt", "--ndo", "on", "--no-preflight"],
    );
    let (s, on) = tracking_max(&out.join("ndo_on"));
    assert!(s.completed, "{:?}", s.warnings);
    assert!(on.iter().all(|&e| e < 0.02), "realtime, NDO on: {on:?}");
}

#[test]
fn three_links_track_within_their_tolerances_through_the_processes() {
    let _one = serial();
    let d = tmp("tracking_three");
    let out = d.join("three");
    launch(
        &config("three_link_tracking.toml"),
        &out,
        &["--mode", "lockstep", "--domain", "sys_trk_3", "--ndo", "on"],
    );
    let (s, on) = tracking_max(&out.join("ndo_on"));
    assert_eq!(on.len(), 3);
    assert!(on.iter().all(|&e| e < 0.02), "{on:?}");
    let t = s.tracking.unwrap();
    assert!(
        t.goals.iter().all(|g| g.result == "succeeded"),
        "{:?}",
        t.goals
    );
}
