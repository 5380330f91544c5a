#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! `arm-top` on a real run: the launcher runs the loop (real processes, real iceoryx2), the
//! monitor attaches in a tmux pane, its screen is read back with `tmux capture-pane`, and
//! `q` detaches it while the run goes on to a clean end.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use arm_report::summary::read_summary;

mod common;
use common::{bin_dir, launcher_in, scenario_with, serial, tmp};

fn tmux(args: &[&str]) -> std::process::Output {
    Command::new("tmux").args(args).output().unwrap()
}

fn pane(session: &str) -> String {
    String::from_utf8_lossy(&tmux(&["capture-pane", "-p", "-t", session]).stdout).into_owned()
}

/// The rate of `channel` on the screen, if it shows one.
fn rate(screen: &str, channel: &str) -> Option<f64> {
    screen
        .lines()
        .find(|l| l.trim_start().starts_with(channel))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}

/// The CPU column of process `name`, if it shows a number.
fn cpu(screen: &str, name: &str) -> Option<f64> {
    screen
        .lines()
        .find(|l| l.trim_start().starts_with(name))
        .and_then(|l| l.split_whitespace().nth(2))
        .and_then(|v| v.parse().ok())
}

#[test]
fn arm_top_shows_the_running_loop_in_a_terminal_and_detaches_on_q() {
    let _turn = serial();
    let dir = tmp("top");
    let cfg = scenario_with(&dir, 8.0, &[]);
    let out = dir.join("out");
    let domain = "sys_top";
    let quick = [
        "--ndo",
        "on",
        "--no-plots",
        "--no-preflight",
        "--domain",
        domain,
    ];
    let mut run = launcher_in(&bin_dir(), &cfg, &out, &quick)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let session = format!("armtop{}", std::process::id());
    let top = bin_dir().join("arm-top");
    let cmd = format!("{} --domain {domain}", top.display());
    let st = tmux(&[
        "new-session",
        "-d",
        "-s",
        &session,
        "-x",
        "100",
        "-y",
        "32",
        &cmd,
    ]);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    // Refreshed once a second; the first windows may start before the loop does, and a
    // process's CPU needs two reads.
    let mut screen = String::new();
    let steady = arm_testkit::poll_until(Duration::from_secs(30), || {
        screen = pane(&session);
        let at_rate = ["arm/sensor", "arm/estimate", "arm/command"]
            .iter()
            .all(|c| rate(&screen, c).is_some_and(|r| (900.0..=1100.0).contains(&r)));
        at_rate && cpu(&screen, "arm-estimator").is_some()
    });
    assert!(steady, "no 1 kHz and CPU on the screen:\n{screen}");
    let est = cpu(&screen, "arm-estimator").unwrap();
    assert!(est > 0.0 && est < 100.0, "{screen}");
    for want in [
        "driver: running",
        "plant → estimator",
        "sensor → command",
        "deadline misses",
        "arm-estimator",
        "arm-controller",
        "arm-record",
    ] {
        assert!(screen.contains(want), "{want:?} missing in\n{screen}");
    }
    std::fs::write(dir.join("screen.txt"), &screen).unwrap();
    tmux(&["send-keys", "-t", &session, "q"]);
    let gone = arm_testkit::poll_until(Duration::from_secs(10), || {
        !tmux(&["has-session", "-t", &session]).status.success()
    });
    if !gone {
        tmux(&["kill-session", "-t", &session]);
    }
    assert!(gone, "arm-top did not exit on q");
    let st = run.wait().unwrap();
    assert!(st.success(), "the run went on to its end: {st}");
    let s = read_summary(&out.join("ndo_on").join("summary.json")).unwrap();
    assert!(s.safe_stop.is_none() && s.completed, "{:?}", s.safe_stop);
    keep_screen(&dir);
}

/// `ARM_TOP_SCREEN=<file>` keeps the captured screen (the README's capture comes from it).
fn keep_screen(dir: &Path) {
    if let Ok(to) = std::env::var("ARM_TOP_SCREEN") {
        std::fs::copy(dir.join("screen.txt"), to).unwrap();
    }
}
