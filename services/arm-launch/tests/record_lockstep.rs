#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! A lockstep run waits for its recorder (`arm-driver-* --await-recorder`, which `arm-launch`
//! sets for a recorded lockstep run): real processes over real iceoryx2, the recorder
//! SIGSTOPped mid-run for longer than its queues hold at lockstep speed, and the recording
//! still has every cycle on every channel. A recorder killed mid-run is left behind after
//! the driver's stall timeout, and the run completes.

use std::path::Path;
use std::time::{Duration, Instant};

use arm_report::summary::read_summary;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

mod common;
use common::{driver_summary, launch_recorded, serial, tmp, Launch};

/// Starts a recorded lockstep run of `duration_s` in `domain`; returns it and the recorder's
/// pid once `run.mcap` holds its first chunk (the loop is running).
fn start(dir: &Path, duration_s: f64, domain: &str, extra: &[&str]) -> (Launch, u32) {
    let mut args = vec![
        "--domain",
        domain,
        "--mode",
        "lockstep",
        "--ndo",
        "on",
        "--no-plots",
    ];
    args.extend_from_slice(extra);
    launch_recorded(dir, duration_s, &args, 10_001)
}

fn wait_exit(launch: &mut Launch) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = launch.0.try_wait().unwrap() {
            return st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "arm-launch did not end"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_paused_recorder_makes_a_lockstep_run_wait_and_loses_no_sample() {
    let _turn = serial();
    let dir = tmp("record_paused");
    // 100,000 cycles: a few seconds of lockstep, so the pause lands mid-run.
    let (mut launch, pid) = start(&dir, 100.0, "sys_record_paused", &[]);
    let pid = Pid::from_raw(pid as i32);
    kill(pid, Signal::SIGSTOP).unwrap();
    // Far longer than its queues of 1024 hold at lockstep speed (tens of thousands of
    // cycles a second), and shorter than the driver's stall timeout (5 s).
    std::thread::sleep(Duration::from_millis(1500));
    kill(pid, Signal::SIGCONT).unwrap();
    let st = wait_exit(&mut launch);
    assert!(st.success(), "arm-launch: {st}");

    let run = dir.join("out").join("ndo_on");
    let counts: arm_record::RecordCounts = arm_testkit::read_json(&run.join("record.json"));
    for c in &counts.channels {
        assert_eq!((c.messages, c.missing), (100_000, 0), "{}", c.topic);
    }
    assert!(counts.final_sample);
    let d = driver_summary(&run);
    let w = d.recorder_wait.expect("the driver waited for the recorder");
    // The loop stood while the recorder was stopped: it waited, about as long, and did not
    // give up on it.
    assert!(w.waits >= 1, "{w:?}");
    assert!(w.waited_ms > 1000.0, "{w:?}");
    assert!(!w.left_behind, "{w:?}");
    let s = read_summary(&run.join("summary.json")).unwrap();
    assert!(s.completed, "{:?}", s.warnings);
    assert!(
        !s.warnings.iter().any(|w| w.starts_with("recording")),
        "{:?}",
        s.warnings
    );
}

#[test]
fn a_killed_recorder_is_left_behind_after_the_stall_timeout_and_the_run_completes() {
    let _turn = serial();
    let dir = tmp("record_gone");
    let (mut launch, pid) = start(
        &dir,
        100.0,
        "sys_record_gone",
        &["--driver-arg=--stall-timeout-s=1"],
    );
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
    let st = wait_exit(&mut launch);
    assert!(st.success(), "arm-launch: {st}");

    let run = dir.join("out").join("ndo_on");
    let d = driver_summary(&run);
    assert_eq!(d.cycles, 100_000);
    assert!(d.safe_stop.is_none(), "{:?}", d.safe_stop);
    let w = d.recorder_wait.expect("the driver waited for the recorder");
    assert!(w.left_behind, "{w:?}");
    // It waited the stall timeout once, not once per tick.
    assert!((1000.0..5000.0).contains(&w.waited_ms), "{w:?}");
    let log = std::fs::read_to_string(run.join("driver.log")).unwrap();
    assert!(log.contains("going on without it"), "{log}");
    let s = read_summary(&run.join("summary.json")).unwrap();
    assert!(
        s.warnings.iter().any(|w| w.starts_with("recording")),
        "the summary says the recording is incomplete: {:?}",
        s.warnings
    );
}
