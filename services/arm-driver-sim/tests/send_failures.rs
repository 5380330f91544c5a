//! A sensor sample iceoryx2 could not loan or send is counted and the loop goes on: a
//! realtime run of the paper scenario through the real binaries (driver, estimator,
//! controller, on core 0 at SCHED_FIFO 20 as the launcher places them), where the driver's
//! send attempts 100 and 101 fail (`--fail-sends-for-test`).
//!
//! Judged by what the failures did, not by how the host ran the rest: the two failures are
//! counted, the two ticks ran without an answer (held torque, deadline misses), the peers
//! never saw samples 100 and 101 and answered the samples after them, and the driver ran
//! all its ticks. A safe stop is not asserted away: a realtime run may have one on a host
//! that stalls a peer for the watchdog's count, which is no business of this test's; but
//! two missing answers cannot be it, so a safe stop must come from a run of stale ticks
//! that does not begin at tick 100.
//!
//! The estimator and controller binaries are built with `cargo build --workspace --bins`.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use arm_driver::DriverRow;
use arm_driver::{DriverSummary, StopReason, PAPER_TWO_LINK_TOML};

/// One service process, killed on drop if still running.
struct Proc {
    name: &'static str,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn start(name: &'static str, dir: &Path, domain: &str, extra: &[&str]) -> Self {
        let driver = PathBuf::from(env!("CARGO_BIN_EXE_arm-driver-sim"));
        let exe = driver.parent().unwrap().join(name);
        assert!(
            exe.exists(),
            "{name} not built: run `cargo build --workspace --bins` first"
        );
        let log = dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new(exe)
            .args(["--config", dir.join("scenario.toml").to_str().unwrap()])
            .args(["--domain", domain, "--log-dir", dir.to_str().unwrap()])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap();
        Self { name, child, log }
    }

    fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let t = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return st;
            }
            assert!(
                t.elapsed() < timeout,
                "{} did not exit within {timeout:?}:\n{}",
                self.name,
                std::fs::read_to_string(&self.log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Removes the domain's lifetime files when the test ends (declared first: dropped last).
struct Domain(String);

impl Drop for Domain {
    fn drop(&mut self) {
        arm_ipc::remove_domain_leftovers(&self.0);
    }
}

/// The seqs in the first column of a stage's CSV log.
fn logged_seqs(path: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect()
}

/// `driver.csv` as (seq, cmd_seq, flags) per row.
fn driver_rows(dir: &Path) -> Vec<(u64, i64, u32)> {
    let text = std::fs::read_to_string(dir.join("driver.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (seq, cmd, flags) = (col("seq"), col("cmd_seq"), col("flags"));
    lines
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            (
                v[seq].parse().unwrap(),
                v[cmd].parse().unwrap(),
                v[flags].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn failed_sensor_sends_are_counted_and_the_run_goes_on() {
    let domain = Domain(format!("driver-sendfail-{}", std::process::id()));
    let dir = std::env::temp_dir().join(format!("arm-driver-sim-sendfail-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = PAPER_TWO_LINK_TOML.replace("duration_s = 20.0", "duration_s = 1.0");
    std::fs::write(dir.join("scenario.toml"), scenario).unwrap();

    let placed = ["--cpu", "0", "--rt-priority", "20"];
    let mut est = Proc::start("arm-estimator", &dir, &domain.0, &placed);
    let mut ctl = Proc::start("arm-controller", &dir, &domain.0, &placed);
    let fail = [&placed[..], &["--fail-sends-for-test", "100,101"]].concat();
    let mut driver = Proc::start("arm-driver-sim", &dir, &domain.0, &fail);
    let st = driver.wait(Duration::from_secs(120));
    let log = std::fs::read_to_string(&driver.log).unwrap_or_default();
    assert!(st.success(), "arm-driver-sim: {st:?}\n{log}");
    assert!(est.wait(Duration::from_secs(10)).success());
    assert!(ctl.wait(Duration::from_secs(10)).success());

    let text = std::fs::read_to_string(dir.join("driver_summary.json")).unwrap();
    let s: DriverSummary = serde_json::from_str(&text).unwrap();
    assert_eq!(s.send_failures, 2, "{text}");
    assert_eq!(s.stop_reason, StopReason::Completed);
    assert_eq!(s.cycles, 1000);
    assert!(s.deadline_misses >= 2, "samples 100 and 101 had no answer");
    assert!(log.contains("send failure injected"), "{log}");
    // Ticks 100 and 101 ran (logged, torque held from an earlier command, a deadline miss).
    let rows = driver_rows(&dir);
    assert_eq!(rows.len(), 1000);
    for (k, (seq, cmd, flags)) in rows.iter().enumerate() {
        assert_eq!(*seq, k as u64, "driver.csv in order, none lost");
        if k == 100 || k == 101 {
            assert!(*cmd < 100, "tick {seq} applied command {cmd}");
            assert_ne!(flags & DriverRow::FLAG_DEADLINE_MISS, 0, "tick {seq}");
            assert_eq!(flags & DriverRow::FLAG_SAFE_STATE, 0, "tick {seq}");
        }
    }
    // The peers never got samples 100 and 101 and went on with the ones after them.
    for log in ["estimator.csv", "controller.csv"] {
        let seqs = logged_seqs(&dir.join(log));
        assert!(!seqs.contains(&100) && !seqs.contains(&101), "{log}");
        assert!(seqs.iter().any(|&k| k > 101), "{log}");
    }
    if let Some(stop) = &s.safe_stop {
        eprintln!("a safe stop in this run: {stop:?}");
        assert!(
            stop.last_good_cycle >= 101 || stop.cycle < 100,
            "the two missing answers started the stale run: {stop:?}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
