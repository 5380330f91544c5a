//! Real processes over real iceoryx2: an echo peer in a second process, recovery after a
//! SIGKILLed peer, and SIGINT ending a blocked wait.
//!
//! The second process is this test binary itself, re-run with `--exact child_process` and
//! the role in an environment variable; no nested cargo build is needed.

// Integration tests: clippy's allow-unwrap-in-tests only covers `#[test]` fns, not the
// helpers (child processes, fixtures) around them.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use arm_ipc::{
    create_node, domain_config, list_peers, monotonic_ns, LatencyRecorder, PeerState, RecvError,
    SampleRx, SampleTx, WaitConfig, WaitStrategy,
};
use shared_types::{SensorSample, TorqueCommand};

mod common;
use common::TestDomain;

const ROLE_ENV: &str = "ARM_SERVICE_TEST_ROLE";
const DOMAIN_ENV: &str = "ARM_SERVICE_TEST_DOMAIN";
const WAIT_ENV: &str = "ARM_SERVICE_TEST_WAIT";
const READY: &str = "@@CHILD-READY@@";
const STOPPED: &str = "@@CHILD-STOPPED@@";

fn strategy_name(s: WaitStrategy) -> &'static str {
    match s {
        WaitStrategy::Busy => "busy",
        WaitStrategy::Yield => "yield",
        WaitStrategy::Futex => "futex",
        WaitStrategy::Event => "event",
        WaitStrategy::SpinBlock => "spin-block",
    }
}

fn parse_strategy(s: &str) -> WaitStrategy {
    match s {
        "busy" => WaitStrategy::Busy,
        "yield" => WaitStrategy::Yield,
        "spin-block" => WaitStrategy::SpinBlock,
        "event" => WaitStrategy::Event,
        _ => WaitStrategy::Futex,
    }
}

struct ChildProc {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl ChildProc {
    fn spawn(role: &str, domain: &str, wait: WaitStrategy) -> Self {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "child_process",
                "--include-ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(ROLE_ENV, role)
            .env(DOMAIN_ENV, domain)
            .env(WAIT_ENV, strategy_name(wait))
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = BufReader::new(child.stdout.take().unwrap());
        Self { child, stdout }
    }

    /// Reads the child's stdout until a line contains `token` (libtest may print its own
    /// "test child_process ..." on the same line).
    fn wait_for_line(&mut self, token: &str) {
        let mut line = String::new();
        loop {
            line.clear();
            let n = self.stdout.read_line(&mut line).unwrap();
            assert!(n > 0, "child exited before printing {token}");
            if line.contains(token) {
                return;
            }
        }
    }

    fn wait_exit(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            if start.elapsed() > timeout {
                let _ = self.child.kill();
                panic!("child did not exit within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for ChildProc {
    fn drop(&mut self) {
        // Never leave a child behind when an assertion fails.
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Entry point of the child processes. Does nothing when run as a normal test.
#[test]
#[ignore = "helper: the other tests in this file run it as a child process"]
fn child_process() {
    let Ok(role) = std::env::var(ROLE_ENV) else {
        return;
    };
    let domain = std::env::var(DOMAIN_ENV).unwrap();
    let wait = WaitConfig::new(parse_strategy(&std::env::var(WAIT_ENV).unwrap()));
    match role.as_str() {
        "echo" => child_echo(&domain, wait),
        "hold" => child_hold(&domain),
        "block" => child_block(&domain, wait),
        other => panic!("unknown role {other}"),
    }
}

/// Answers every sensor sample with a command of the same seq, until FLAG_STOPPING.
fn child_echo(domain: &str, wait: WaitConfig) {
    let (node, _) = create_node(domain, "echo").unwrap();
    let mut rx = SampleRx::<SensorSample>::open(&node, wait).unwrap();
    let mut tx = SampleTx::<TorqueCommand>::open(&node).unwrap();
    println!("{READY}");
    loop {
        let s = rx
            .recv(Duration::from_secs(10))
            .unwrap()
            .expect("echo child: no sample within 10 s");
        let t_receive_ns = monotonic_ns();
        tx.send_with(|c| {
            c.header = s.header;
            c.header.flags = 0;
            c.sim_time_s = s.sim_time_s;
            c.t_sensor_publish_ns = s.t_publish_ns;
            c.t_receive_ns = t_receive_ns;
            c.torque_nm[0] = s.link_pos_rad[0];
            c.t_publish_ns = monotonic_ns();
        })
        .unwrap();
        if s.header.has(SensorSample::FLAG_STOPPING) {
            break;
        }
    }
}

/// Creates services and all four kinds of ports, then waits to be SIGKILLed.
fn child_hold(domain: &str) {
    let (node, _) = create_node(domain, "holder").unwrap();
    let _tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let _rx = SampleRx::<TorqueCommand>::open(&node, WaitConfig::default()).unwrap();
    println!("{READY}");
    std::thread::sleep(Duration::from_secs(60));
    panic!("holder child was not killed");
}

/// Blocks in `recv` with no publisher until SIGINT ends the wait.
fn child_block(domain: &str, wait: WaitConfig) {
    let (node, _) = create_node(domain, "blocker").unwrap();
    let mut rx = SampleRx::<SensorSample>::open(&node, wait).unwrap();
    println!("{READY}");
    let start = Instant::now();
    let r = rx.recv(Duration::from_secs(30));
    assert_eq!(
        r.map(|_| ()),
        Err(RecvError::Stop),
        "after {:?}",
        start.elapsed()
    );
    println!("{STOPPED}");
}

/// Drives 100 lockstep round trips through an echo child; every answer must arrive, in order.
fn echo_round_trips(test: &str, wait: WaitStrategy) {
    let guard = TestDomain::new(test);
    let domain = guard.name();
    let (node, _) = create_node(domain, "driver").unwrap();
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let mut rx = SampleRx::<TorqueCommand>::open(&node, WaitConfig::new(wait)).unwrap();

    let mut child = ChildProc::spawn("echo", domain, wait);
    child.wait_for_line(READY);
    // History is 0: make sure the child's subscriber is connected before the first send.
    assert!(tx.subscriber_count() >= 1);

    let mut rtt = LatencyRecorder::new().unwrap();
    let mut answered = Vec::with_capacity(100);
    for seq in 0..100u64 {
        tx.send_with(|s| {
            s.header = shared_types::SampleHeader::new(2, seq);
            s.sim_time_s = seq as f64 * 1e-3;
            s.link_pos_rad[0] = seq as f64;
            s.t_publish_ns = monotonic_ns();
        })
        .unwrap();
        let c = rx
            .recv(Duration::from_secs(5))
            .unwrap()
            .unwrap_or_else(|| panic!("no answer to seq {seq} within 5 s"));
        rtt.record_span(c.t_sensor_publish_ns, monotonic_ns());
        assert_eq!(
            c.torque_nm[0], seq as f64,
            "payload travelled with seq {seq}"
        );
        answered.push(c.header.seq);
    }
    assert_eq!(answered, (0..100).collect::<Vec<_>>());

    let mut last = SensorSample {
        header: shared_types::SampleHeader::new(2, 100),
        ..Default::default()
    };
    last.header.set(SensorSample::FLAG_STOPPING, true);
    tx.send(&last).unwrap();
    let bye = rx.recv(Duration::from_secs(5)).unwrap().unwrap();
    assert_eq!(bye.header.seq, 100);
    assert!(child.wait_exit(Duration::from_secs(10)).success());
    assert_eq!(
        rx.try_recv().unwrap(),
        None,
        "no duplicate or extra answers"
    );
    // Reported, never asserted: latency is a benchmark figure, not a test criterion.
    eprintln!("{test}: round trip {:?}", rtt.summary());
}

#[test]
fn echo_child_answers_100_samples_in_order_with_futex_wait() {
    echo_round_trips("echo-futex", WaitStrategy::Futex);
}

/// The sender notifies iceoryx2's event only while some receiver waits on it (counted in
/// the doorbell): a child that waits on the event must still be woken for every sample.
#[test]
fn echo_child_answers_100_samples_in_order_with_event_wait() {
    echo_round_trips("echo-event", WaitStrategy::Event);
}

#[test]
fn echo_child_answers_100_samples_in_order_with_every_other_wait_strategy() {
    for wait in [
        WaitStrategy::Busy,
        WaitStrategy::Yield,
        WaitStrategy::SpinBlock,
    ] {
        echo_round_trips(&format!("echo-{}", strategy_name(wait)), wait);
    }
}

/// Every file of `domain` under the iceoryx2 root and /dev/shm.
fn domain_files(domain: &str) -> Vec<String> {
    fn walk(dir: &std::path::Path, prefix: &str, out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if path.is_dir() {
                walk(&path, prefix, out);
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(path.display().to_string());
            }
        }
    }
    let prefix = format!("{domain}.");
    let mut files = Vec::new();
    walk(std::path::Path::new("/tmp/iceoryx2"), &prefix, &mut files);
    walk(std::path::Path::new("/dev/shm"), &prefix, &mut files);
    files.sort();
    files
}

#[test]
fn create_node_after_sigkilled_peer_removes_its_stale_resources_and_services_reopen() {
    let guard = TestDomain::new("sigkill");
    let domain = guard.name();
    let mut child = ChildProc::spawn("hold", domain, WaitStrategy::Event);
    child.wait_for_line(READY);
    let child_pid = child.child.id() as i32;
    child.child.kill().unwrap(); // SIGKILL: no destructor runs, nothing is cleaned up
    child.child.wait().unwrap();

    let left_behind = domain_files(domain);
    eprintln!("left behind by the killed child: {left_behind:#?}");
    assert!(
        !left_behind.is_empty(),
        "the killed child left nothing behind?"
    );
    let peers = list_peers(&domain_config(domain).unwrap()).unwrap();
    assert!(
        peers
            .iter()
            .any(|p| p.name == "holder" && p.pid == child_pid && p.state == PeerState::Dead),
        "{peers:?}"
    );

    let (node, stale) = create_node(domain, "survivor").unwrap();
    assert!(stale.count() > 0, "{stale:?}");
    assert!(
        stale.removed.iter().any(|n| n.contains("holder")),
        "{stale:?}"
    );
    assert!(stale.failed.is_empty(), "{stale:?}");

    // The dead publisher held the only publisher slot of arm/sensor; it must be free again.
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let mut rx = SampleRx::<SensorSample>::open(&node, WaitConfig::default()).unwrap();
    let _cmd_rx = SampleRx::<TorqueCommand>::open(&node, WaitConfig::default()).unwrap();
    tx.send_with(|s| s.header.seq = 42).unwrap();
    assert_eq!(
        rx.recv(Duration::from_secs(1))
            .unwrap()
            .map(|s| s.header.seq),
        Some(42)
    );
    let peers = list_peers(node.config()).unwrap();
    assert!(
        peers.iter().all(|p| p.state == PeerState::Alive),
        "{peers:?}"
    );

    drop((tx, rx, _cmd_rx, node));
    // Everything is gone except what the domain keeps for its lifetime (see `TestDomain`):
    // the node counter and the doorbells of the two services used here.
    let remaining = domain_files(domain);
    let kept = |f: &String| f.ends_with(".global_mgmt") || f.ends_with(arm_ipc::DOORBELL_SUFFIX);
    assert!(
        remaining.iter().all(kept) && remaining.len() <= 3,
        "still on disk: {remaining:#?}"
    );
    assert_eq!(arm_ipc::remove_domain_leftovers(domain), remaining.len());
    assert!(domain_files(domain).is_empty());
}

fn sigint_ends_blocked_recv(test: &str, wait: WaitStrategy) {
    let guard = TestDomain::new(test);
    let mut child = ChildProc::spawn("block", guard.name(), wait);
    child.wait_for_line(READY);
    std::thread::sleep(Duration::from_millis(100)); // let it enter the wait
    let sent = Instant::now();
    let status = Command::new("kill")
        .args(["-INT", &child.child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    child.wait_for_line(STOPPED);
    assert!(child.wait_exit(Duration::from_secs(5)).success());
    // The child asked for a 30 s timeout; it must have ended on the signal, far earlier.
    assert!(
        sent.elapsed() < Duration::from_secs(5),
        "{:?}",
        sent.elapsed()
    );
}

#[test]
fn sigint_ends_a_blocked_event_wait_with_stop() {
    sigint_ends_blocked_recv("sigint-event", WaitStrategy::Event);
}

#[test]
fn sigint_ends_a_spinning_wait_with_stop() {
    sigint_ends_blocked_recv("sigint-yield", WaitStrategy::Yield);
}
