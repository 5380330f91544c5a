#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! Several arms in one launch (`arm-launch --arms`), with real processes over real iceoryx2:
//! every arm runs its own driver, estimator, controller and recorder in its own domain, on
//! one tick grid, and a dead controller in one arm stops that arm only.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

use arm_report::summary::read_summary;
use serde_json::Value;

mod common;
use common::{bin_dir, driver_summary, launcher_in, scenario_with, serial, tmp, wait_rows};

/// The pids of the processes whose command line runs `exe` in `domain`.
fn pids_of(exe: &str, domain: &str) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let runs_exe = args.first().is_some_and(|a| a.ends_with(exe));
        let in_domain = args
            .windows(2)
            .any(|w| w[0] == "--domain" && w[1] == domain);
        if runs_exe && in_domain {
            out.push(pid);
        }
    }
    out
}

fn arms_file(out: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(out.join("arms.json")).unwrap()).unwrap()
}

/// The topics of a recording.
fn topics(path: &Path) -> BTreeSet<String> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap().channel.topic.clone())
        .collect()
}

#[test]
fn a_killed_controller_stops_its_own_arm_and_the_other_runs_on_clean() {
    let _turn = serial();
    let d = tmp("arms_kill");
    let cfg = scenario_with(&d, 6.0, &[]);
    let out = d.join("out");
    let mut launch = launcher_in(&bin_dir(), &cfg, &out, &[]);
    launch.args([
        "--arms",
        "2",
        "--domain",
        "armk",
        "--ndo",
        "on",
        "--no-preflight",
    ]);
    let mut child = launch.spawn().unwrap();
    // Both arms tick; then arm 1's controller dies.
    for arm in ["arm0", "arm1"] {
        wait_rows(
            &out.join(arm).join("ndo_on/driver.csv"),
            500,
            Duration::from_secs(60),
        );
    }
    let victims = pids_of("arm-controller", "armk1");
    assert_eq!(victims.len(), 1, "arm 1's controller: {victims:?}");
    assert!(pids_of("arm-controller", "armk0").len() == 1);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(victims[0]),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the launch did not end"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    // The launch's exit code is the worst arm's: arm 1's safe stop.
    assert_eq!(status.code(), Some(3));

    let arms = arms_file(&out);
    let run = |i: usize| &arms["arms"][i]["runs"][0];
    assert_eq!(run(0)["completed"], true, "{arms:#}");
    assert_eq!(run(0)["exit_code"], 0);
    assert_eq!(run(1)["completed"], false);
    assert_eq!(run(1)["exit_code"], 3);
    assert!(
        run(1)["detail"].as_str().unwrap().contains("safe stop"),
        "{arms:#}"
    );

    // Arm 0 ran its whole run under control; arm 1 stopped safe on the lost controller.
    let s0 = read_summary(&out.join("arm0/ndo_on/summary.json")).unwrap();
    assert!(s0.completed && s0.safe_stop.is_none(), "{:?}", s0.warnings);
    assert_eq!(s0.cycles, 6000);
    let s1 = read_summary(&out.join("arm1/ndo_on/summary.json")).unwrap();
    let stop = s1.safe_stop.expect("arm 1 stopped safe");
    assert_eq!(stop.fault, arm_schema::Fault::ControllerLost, "{stop:?}");

    // One grid: the same epoch, each arm alone on its core (phase 0), tick 1 on time.
    let g0 = driver_summary(&out.join("arm0/ndo_on")).tick_grid.unwrap();
    let g1 = driver_summary(&out.join("arm1/ndo_on")).tick_grid.unwrap();
    assert_eq!(g0.epoch_ns, g1.epoch_ns);
    assert_eq!((g0.late_start_periods, g1.late_start_periods), (0, 0));
    assert_eq!(arms["arms"][0]["core"], 0);
    assert_eq!(arms["arms"][1]["core"], 1);

    // Each arm's recording has its topics under its own prefix.
    let t0 = topics(&out.join("arm0/ndo_on/run.mcap"));
    for t in [
        "/arm0/arm/sensor",
        "/arm0/arm/estimate",
        "/arm0/arm/command",
        "/arm0/arm/events",
    ] {
        assert!(t0.contains(t), "{t} not in {t0:?}");
    }
    assert!(topics(&out.join("arm1/ndo_on/run.mcap"))
        .iter()
        .all(|t| t.starts_with("/arm1/")));
    // Plots per arm, for the runs that completed.
    assert!(out.join("arm0/plots/fig08-09_link_angles.png").is_file());
}

#[test]
fn bad_arms_are_refused_before_anything_runs() {
    let d = tmp("arms_bad");
    let cfg = scenario_with(&d, 1.0, &[]);
    let bad = d.join("bad.toml");
    std::fs::write(&bad, "[arm]\nn_links = 0\n").unwrap();
    let out = d.join("out");
    let run = |extra: &[&str]| {
        let mut c = launcher_in(&bin_dir(), &cfg, &out, &[]);
        c.args(["--domain", "armbad", "--no-preflight"]).args(extra);
        c.output().unwrap()
    };
    let o = run(&["--arms", "2", "--placement", "spread"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("with several arms, --placement"));
    let o = run(&["--arms", "0"]);
    assert_eq!(o.status.code(), Some(2));
    // A bad scenario file among the arms: named, and no arm started.
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_arm-launch"));
    c.args(["--bin-dir"]).arg(bin_dir()).arg("--out").arg(&out);
    c.args(["--domain", "armbad", "--no-preflight", "--arm"])
        .arg(&cfg)
        .arg("--arm")
        .arg(&bad);
    let o = c.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("arm 1: config") && err.contains("bad.toml"),
        "{err}"
    );
    assert!(!out.join("arm0/ndo_on").exists());
}
