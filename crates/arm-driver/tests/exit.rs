//! Every way out of the driver loop ends in the safe state (unless the run finished cleanly),
//! the final `FLAG_STOPPING` sample and `Driver::shutdown`: a failing `write_torques`, a
//! panic in `read_sensors`, no first command, and a clean end for contrast.
//!
//! The SDK runs for real, over iceoryx2 in a test domain of its own; only the arm is a test
//! implementation of `Driver` (the hardware abstraction), which records what the SDK asked
//! of it. A thread of the test stands in for estimator and controller: it subscribes to the
//! sensor samples and, where the test wants, answers each with a command.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arm_driver::{
    run_driver, Driver, DriverArgs, DriverConfig, DriverError, DriverSummary, Fault, SafeAction,
    SensorReading, SensorSample, StopReason, TorqueCommand, PAPER_TWO_LINK_TOML,
};
use arm_ipc::{create_node, SampleRx, SampleTx, WaitConfig};
use clap::Parser;
use shared_types::SampleHeader;

/// A unique iceoryx2 domain; on drop removes what a domain keeps for its lifetime. Declare it
/// first in a test, so it is dropped after every node of the domain.
struct TestDomain(String);

impl TestDomain {
    fn new(test: &str) -> Self {
        Self(format!("drv-{test}-{}", std::process::id()))
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        arm_ipc::remove_domain_leftovers(&self.0);
    }
}

/// A two-link arm that records the SDK's calls and fails where it is told to.
#[derive(Default)]
struct TestArm {
    fail_write_at: Option<u64>,
    panic_read_at: Option<u64>,
    /// The last `write_torques` call (tick, torque).
    last_write: Option<(u64, [f64; 2])>,
    /// Every `enter_safe_state` call.
    safe_actions: Vec<SafeAction>,
    shutdowns: u32,
    /// Every `read_sensors` ('r'), `write_torques` ('w') and `between_ticks` ('b') call
    /// with its tick, in order.
    calls: Vec<(char, u64)>,
}

impl Driver for TestArm {
    fn name(&self) -> &'static str {
        "exit-test"
    }

    fn n_links(&self) -> usize {
        2
    }

    fn read_sensors(&mut self, k: u64, out: &mut SensorReading) -> Result<(), DriverError> {
        if self.panic_read_at == Some(k) {
            panic!("test arm: encoder bus panicked at tick {k}");
        }
        out.link_pos_rad[..2].fill(0.1);
        out.arm_time_s = k as f64 * 1e-3;
        self.calls.push(('r', k));
        Ok(())
    }

    fn write_torques(&mut self, k: u64, torque_nm: &[f64]) -> Result<(), DriverError> {
        self.calls.push(('w', k));
        self.last_write = Some((k, [torque_nm[0], torque_nm[1]]));
        if self.fail_write_at == Some(k) {
            return Err(DriverError::fault(
                "writing the amplifiers",
                std::io::Error::other("CAN bus off"),
            ));
        }
        Ok(())
    }

    fn between_ticks(&mut self, k: u64) -> Result<(), DriverError> {
        self.calls.push(('b', k));
        Ok(())
    }

    fn enter_safe_state(&mut self, action: SafeAction) -> Result<(), DriverError> {
        self.safe_actions.push(action);
        Ok(())
    }

    fn shutdown(&mut self) -> Result<(), DriverError> {
        self.shutdowns += 1;
        Ok(())
    }
}

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    driver: DriverArgs,
}

fn args(domain: &TestDomain, extra: &[&str]) -> DriverArgs {
    let mut a = vec!["driver-test", "--domain", domain.0.as_str()];
    a.extend_from_slice(extra);
    Args::parse_from(a).driver
}

fn config(safe_action: &str) -> DriverConfig {
    let text = PAPER_TWO_LINK_TOML.replace(
        "safe_action = \"zero_torque\"",
        &format!("safe_action = \"{safe_action}\""),
    );
    DriverConfig::from_toml_str(&text).unwrap()
}

/// What the stand-in peer saw.
struct Seen {
    /// Samples before the final one.
    samples: u64,
    /// Those with `FLAG_SAFE_STATE`.
    safe_samples: u64,
    /// The final sample.
    last: SensorSample,
}

/// Estimator and controller in one thread: subscribes to `arm/sensor`, publishes on
/// `arm/command`, answers each sample with a zero torque if `answer`; returns at the final
/// sample.
fn peer(domain: &TestDomain, answer: bool) -> JoinHandle<Seen> {
    let domain = domain.0.clone();
    std::thread::spawn(move || {
        let (node, _) = create_node(&domain, "arm-test-peer").unwrap();
        let mut rx = SampleRx::<SensorSample>::open(&node, WaitConfig::default()).unwrap();
        let mut tx = SampleTx::<TorqueCommand>::open(&node).unwrap();
        let (mut samples, mut safe_samples) = (0, 0);
        let t0 = Instant::now();
        loop {
            assert!(t0.elapsed() < Duration::from_secs(60), "no final sample");
            let Some(s) = rx.recv(Duration::from_millis(100)).unwrap() else {
                continue;
            };
            if s.header.has(SensorSample::FLAG_STOPPING) {
                return Seen {
                    samples,
                    safe_samples,
                    last: s,
                };
            }
            samples += 1;
            safe_samples += u64::from(s.header.has(SensorSample::FLAG_SAFE_STATE));
            if answer {
                let c = TorqueCommand {
                    header: SampleHeader::new(2, s.header.seq),
                    ..TorqueCommand::default()
                };
                tx.send(&c).unwrap();
            }
        }
    })
}

fn log_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("arm-driver-exit-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn stopping(s: &SensorSample) -> bool {
    s.header.has(SensorSample::FLAG_STOPPING)
}

fn safe(s: &SensorSample) -> bool {
    s.header.has(SensorSample::FLAG_SAFE_STATE)
}

#[test]
fn a_failing_write_ends_in_the_safe_state_the_final_sample_and_shutdown() {
    let domain = TestDomain::new("write");
    let dir = log_dir("write");
    let seen = peer(&domain, true);
    let dir_arg = dir.to_str().unwrap();
    let a = args(
        &domain,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "200",
            "--log-dir",
            dir_arg,
        ],
    );
    let mut arm = TestArm {
        fail_write_at: Some(40),
        ..TestArm::default()
    };
    let err = run_driver(&mut arm, &config("zero_torque"), &a).unwrap_err();
    // The error keeps its source: the context, the driver's words and the OS-level cause.
    let chain = format!("{err:#}");
    assert!(
        chain.contains("writing torques at tick 40: writing the amplifiers: CAN bus off"),
        "{chain}"
    );
    assert_eq!(arm.safe_actions, [SafeAction::ZeroTorque]);
    assert_eq!(arm.shutdowns, 1);
    assert_eq!(arm.last_write.map(|w| w.0), Some(40));
    let seen = seen.join().unwrap();
    assert_eq!(seen.samples, 41, "samples 0..=40");
    assert_eq!(seen.safe_samples, 0, "the fault came after sample 40");
    assert!(stopping(&seen.last) && safe(&seen.last));
    assert_eq!(seen.last.header.seq, 40, "40 ticks completed");
    // The summary is written after a driver fault too.
    let text = std::fs::read_to_string(dir.join("driver_summary.json")).unwrap();
    let s: DriverSummary = serde_json::from_str(&text).unwrap();
    assert_eq!(s.stop_reason, StopReason::DriverFault);
    assert_eq!(s.cycles, 40);
    let stop = s.safe_stop.unwrap();
    assert_eq!((stop.fault, stop.cycle), (Fault::DriverFault, 40));
    assert!(stop.detail.contains("CAN bus off"), "{}", stop.detail);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_panic_in_read_still_ends_in_the_safe_state_the_final_sample_and_shutdown() {
    let domain = TestDomain::new("panic");
    let seen = peer(&domain, true);
    let a = args(&domain, &["--mode", "lockstep", "--cycles", "200"]);
    let mut arm = TestArm {
        panic_read_at: Some(25),
        ..TestArm::default()
    };
    let cfg = config("hold_last");
    let r = catch_unwind(AssertUnwindSafe(|| run_driver(&mut arm, &cfg, &a)));
    assert!(r.is_err(), "the panic goes on after the guard");
    assert_eq!(arm.safe_actions, [SafeAction::HoldLast]);
    assert_eq!(arm.shutdowns, 1);
    assert_eq!(arm.last_write.map(|w| w.0), Some(24));
    let seen = seen.join().unwrap();
    assert_eq!(seen.samples, 25);
    assert!(stopping(&seen.last) && safe(&seen.last));
    assert_eq!(seen.last.header.seq, 25);
}

#[test]
fn without_any_command_the_driver_ends_in_the_safe_state() {
    let domain = TestDomain::new("nocmd");
    let seen = peer(&domain, false);
    let a = args(&domain, &["--stall-timeout-s", "0.3"]);
    let mut arm = TestArm::default();
    let t = Instant::now();
    let err = run_driver(&mut arm, &config("zero_torque"), &a).unwrap_err();
    assert!(t.elapsed() < Duration::from_secs(20));
    assert!(
        format!("{err:#}").contains("no first command for sample 0 within 0.3 s"),
        "{err:#}"
    );
    assert_eq!(arm.safe_actions, [SafeAction::ZeroTorque]);
    assert_eq!(arm.last_write, Some((0, [0.0, 0.0])), "the safe torque");
    assert_eq!(arm.shutdowns, 1);
    let seen = seen.join().unwrap();
    assert_eq!((seen.samples, seen.safe_samples), (1, 0));
    assert!(stopping(&seen.last) && safe(&seen.last));
    assert_eq!(seen.last.header.seq, 1);
}

#[test]
fn a_clean_end_leaves_the_arm_as_it_was_and_still_shuts_down() {
    let domain = TestDomain::new("clean");
    let seen = peer(&domain, true);
    let a = args(&domain, &["--mode", "lockstep", "--cycles", "50"]);
    let mut arm = TestArm::default();
    let s = run_driver(&mut arm, &config("zero_torque"), &a).unwrap();
    assert_eq!((s.cycles, s.stop_reason), (50, StopReason::Completed));
    assert_eq!(s.send_failures, 0);
    assert!(s.safe_stop.is_none());
    assert!(arm.safe_actions.is_empty());
    assert_eq!(arm.shutdowns, 1);
    let seen = seen.join().unwrap();
    assert_eq!(seen.samples, 50);
    assert!(stopping(&seen.last) && !safe(&seen.last));
    assert_eq!(seen.last.header.seq, 50);
}

#[test]
fn each_tick_is_read_written_and_settled_once_in_order_in_both_modes() {
    for mode in ["realtime", "lockstep"] {
        let domain = TestDomain::new(&format!("order-{mode}"));
        let seen = peer(&domain, true);
        let a = args(&domain, &["--mode", mode, "--cycles", "60"]);
        let mut arm = TestArm::default();
        let s = run_driver(&mut arm, &config("zero_torque"), &a).unwrap();
        assert_eq!(
            (s.cycles, s.stop_reason),
            (60, StopReason::Completed),
            "{mode}"
        );
        seen.join().unwrap();
        // The driver's work between ticks k and k + 1 (a simulated arm's integration) comes
        // after tick k's torque and before tick k + 1's reading, whether the loop does it
        // in the spin before the next tick (realtime) or at once (lockstep).
        let want: Vec<(char, u64)> = (0..60)
            .flat_map(|k| [('r', k), ('w', k), ('b', k)])
            .collect();
        assert_eq!(arm.calls, want, "{mode}");
    }
}
