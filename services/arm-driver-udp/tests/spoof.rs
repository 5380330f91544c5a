//! Hostile datagrams against real processes: the unchanged estimator and controller, the
//! bridge and the emulator in lockstep, and a test that forges datagrams from the robot's
//! (or the bridge's) address and port on a raw socket (root: `CAP_NET_RAW`), as a spoofer on
//! the link would. Without a key the sequence window refuses a forged far-off seq and BYEs
//! outside it; with a key every datagram without this session's tag is refused and counted.
//! Keys that are not owner-only or too short, and mismatched peers, are refused by name.
#![allow(clippy::unwrap_used)]

mod common;

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::os::fd::AsRawFd;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use arm_driver::{DriverSummary, StopReason};
use arm_udp::protocol::{flags, Datagram, Key, Kind, Session, MAX_DATAGRAM};
use common::{
    domain, json, kid, read, scenario_with_watchdog, serial, spawn_emulator, tmp, Kid,
    LONG_WATCHDOG_PERIODS,
};
use nix::sys::socket::{self, AddressFamily, MsgFlags, SockFlag, SockProtocol, SockType};

/// A run long enough for the test to act in its middle; it ends on its own.
const CYCLES: u64 = 20_000;

/// A key in hex: 32 bytes of `b`.
fn key_hex(b: u8) -> String {
    format!("{b:02x}").repeat(32) + "\n"
}

/// Writes `text` to `dir/name` with `mode`.
fn write_key(dir: &Path, name: &str, text: &str, mode: u32) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    p
}

/// The paper scenario (long watchdogs, see `common`) with `[driver.udp]` `extra` lines.
fn scenario(dir: &Path, extra: &str) -> PathBuf {
    let p = scenario_with_watchdog(dir, LONG_WATCHDOG_PERIODS, &[]);
    if !extra.is_empty() {
        let mut text = std::fs::read_to_string(&p).unwrap();
        text.push_str("\n[driver.udp]\n");
        text.push_str(extra);
        std::fs::write(&p, text).unwrap();
    }
    p
}

/// One UDP datagram with a forged source address and port, through a raw IPv4 socket
/// (`IPPROTO_RAW`: the test writes the IP header; the kernel fills in its checksum).
fn spoof(from: SocketAddrV4, to: SocketAddrV4, payload: &[u8]) {
    let fd = socket::socket(
        AddressFamily::Inet,
        SockType::Raw,
        SockFlag::empty(),
        SockProtocol::Raw,
    )
    .unwrap_or_else(|e| {
        panic!("this test forges datagrams on a raw socket and must run as root (CAP_NET_RAW): {e}")
    });
    let udp_len = 8 + payload.len();
    let total = 20 + udp_len;
    let mut p = Vec::with_capacity(total);
    p.extend_from_slice(&[0x45, 0]);
    p.extend_from_slice(&(total as u16).to_be_bytes());
    p.extend_from_slice(&[0, 0, 0x40, 0, 64, 17, 0, 0]); // id, DF, ttl 64, UDP, checksum
    p.extend_from_slice(&from.ip().octets());
    p.extend_from_slice(&to.ip().octets());
    p.extend_from_slice(&from.port().to_be_bytes());
    p.extend_from_slice(&to.port().to_be_bytes());
    p.extend_from_slice(&(udp_len as u16).to_be_bytes());
    p.extend_from_slice(&[0, 0]); // no UDP checksum (allowed over IPv4)
    p.extend_from_slice(payload);
    let dst = socket::SockaddrIn::from(to);
    let sent = socket::sendto(fd.as_raw_fd(), &p, &dst, MsgFlags::empty()).unwrap();
    assert_eq!(sent, p.len());
}

/// The local port of the socket connected to `remote` (the bridge's, connected to the
/// robot), from `/proc/net/udp`.
fn connected_port(remote: SocketAddrV4) -> Option<u16> {
    let want = format!(
        "{:08X}:{:04X}",
        u32::from_le_bytes(remote.ip().octets()),
        remote.port()
    );
    let table = std::fs::read_to_string("/proc/net/udp").unwrap();
    table.lines().skip(1).find_map(|l| {
        let f: Vec<&str> = l.split_whitespace().collect();
        (f.get(2) == Some(&want.as_str()))
            .then(|| u16::from_str_radix(f[1].rsplit(':').next()?, 16).ok())
            .flatten()
    })
}

fn v4(a: SocketAddr) -> SocketAddrV4 {
    match a {
        SocketAddr::V4(a) => a,
        SocketAddr::V6(a) => panic!("{a}: IPv4 expected"),
    }
}

/// A datagram as a spoofer would make it: well formed, CRC right, tagged with `key` (a key
/// the spoofer has, i.e. a wrong one) when given.
fn forged(kind: Kind, seq: u64, key: Option<&Key>) -> Vec<u8> {
    let mut d = Datagram::new(kind, 2, flags::NONE, seq, seq.wrapping_mul(1_000_000));
    if kind == Kind::State {
        d.payload_mut().fill(0.25);
    }
    let mut buf = [0u8; MAX_DATAGRAM];
    let s = Session {
        bridge: 1,
        robot: 2,
    };
    let len = d.encode_auth(&mut buf, key, s);
    buf[..len].to_vec()
}

/// Emulator, estimator, controller and bridge in lockstep for [`CYCLES`].
struct Stack {
    emu: Kid,
    est: Kid,
    ctl: Kid,
    drv: Kid,
    robot: SocketAddrV4,
    dir: arm_testkit::TmpDir,
}

fn start(name: &str, extra: &str, emu_extra: &[&str]) -> Stack {
    let dir = tmp(name);
    let cfg = scenario(&dir, extra);
    let cfg = cfg.to_str().unwrap().to_owned();
    let stats = dir.join("emu.json");
    let wd = LONG_WATCHDOG_PERIODS.to_string();
    let mut emu_args = vec![
        "--config",
        &cfg,
        "--mode",
        "lockstep",
        "--watchdog-periods",
        &wd,
        "--stats",
        stats.to_str().unwrap(),
    ];
    emu_args.extend_from_slice(emu_extra);
    let (emu, addr) = spawn_emulator(&emu_args, &dir);
    let dom = domain(name);
    let logs = dir.to_str().unwrap().to_owned();
    let common = [
        "--config",
        &cfg,
        "--domain",
        &dom,
        "--log-dir",
        &logs,
        "--mode",
        "lockstep",
    ];
    let est = kid("arm-estimator", &common, &dir, "estimator");
    let ctl = kid("arm-controller", &common, &dir, "controller");
    let addr_s = addr.to_string();
    let cycles = CYCLES.to_string();
    let mut drv_args = common.to_vec();
    drv_args.extend_from_slice(&["--robot-addr", &addr_s, "--cycles", &cycles]);
    let drv = kid("arm-driver-udp", &drv_args, &dir, "driver");
    Stack {
        emu,
        est,
        ctl,
        drv,
        robot: v4(addr),
        dir,
    }
}

impl Stack {
    fn logs(&self) -> String {
        ["driver.err", "emu.err", "estimator.err", "controller.err"]
            .iter()
            .map(|f| format!("--- {f}\n{}", read(&self.dir, f)))
            .collect()
    }

    /// Waits until the loop runs (rows in driver.csv), then returns the bridge's address.
    fn running_bridge(&self) -> SocketAddrV4 {
        common::wait_rows(
            &self.dir.join("driver.csv"),
            500,
            Duration::from_secs(60),
            || self.logs(),
        );
        let port = connected_port(self.robot)
            .unwrap_or_else(|| panic!("no socket connected to {}", self.robot));
        SocketAddrV4::new(Ipv4Addr::LOCALHOST, port)
    }

    /// The bridge exits 0, then the others stop on their own.
    fn finish(&mut self) {
        let st = self.drv.wait_for(Duration::from_secs(120));
        assert!(st.success(), "bridge failed: {st}\n{}", self.logs());
        for k in [&mut self.est, &mut self.ctl, &mut self.emu] {
            let st = k.wait_for(Duration::from_secs(20));
            assert!(
                st.success(),
                "{}: {st}\n{}",
                k.name,
                read(&self.dir, "emu.err")
            );
        }
    }

    fn summary(&self) -> DriverSummary {
        arm_testkit::read_json(&self.dir.join("driver_summary.json"))
    }
}

fn counter(s: &DriverSummary, k: &str) -> u64 {
    *s.driver_counters
        .get(k)
        .unwrap_or_else(|| panic!("no counter {k} in {:?}", s.driver_counters))
}

/// The run went to its end as if nothing had been sent: every cycle read a real STATE, the
/// robot applied every torque.
fn assert_clean(st: &Stack) -> (DriverSummary, serde_json::Value) {
    let s = st.summary();
    assert_eq!(s.stop_reason, StopReason::Completed, "{s:?}\n{}", st.logs());
    assert!(s.safe_stop.is_none(), "{:?}", s.safe_stop);
    assert_eq!(s.cycles, CYCLES);
    assert_eq!(counter(&s, "states_read"), CYCLES);
    assert_eq!(counter(&s, "lost_datagrams"), 0);
    let e = json(&st.dir.join("emu.json"));
    assert_eq!(e["torques_applied"], CYCLES, "{e}");
    assert_eq!(e["misses"], 0, "{e}");
    assert_eq!(e["stop_reason"], "bye", "{e}");
    (s, e)
}

#[test]
fn a_spoofed_state_with_a_huge_seq_is_refused_and_the_run_completes() {
    let _s = serial();
    let mut st = start("spoof_state", "", &[]);
    let bridge = st.running_bridge();
    // From the robot's address and port: the connected socket takes it as the robot's.
    spoof(st.robot, bridge, &forged(Kind::State, u64::MAX / 2, None));
    st.finish();
    let (s, _) = assert_clean(&st);
    assert_eq!(counter(&s, "rejected_window"), 1, "{:?}", s.driver_counters);
    let log = read(&st.dir, "driver.err");
    assert!(
        log.contains("outside the sequence window"),
        "the rejection is logged:\n{log}"
    );
}

#[test]
fn spoofed_byes_outside_the_window_are_refused_and_the_run_goes_on() {
    let _s = serial();
    // A window of 100 ticks: the robot is past tick 500 when the BYEs come.
    let mut st = start("spoof_bye", "seq_window = 100\n", &[]);
    let bridge = st.running_bridge();
    // To the bridge, as the robot: a replayed BYE of tick 0 and one far ahead.
    spoof(st.robot, bridge, &forged(Kind::Bye, 0, None));
    spoof(st.robot, bridge, &forged(Kind::Bye, u64::MAX, None));
    // To the robot, as the bridge: a BYE of tick 0.
    spoof(bridge, st.robot, &forged(Kind::Bye, 0, None));
    st.finish();
    let (s, e) = assert_clean(&st);
    assert_eq!(counter(&s, "rejected_window"), 2, "{:?}", s.driver_counters);
    assert_eq!(e["rejected_window"], 1, "{e}");
    assert_eq!(e["sessions"], 1, "{e}");
}

#[test]
fn with_a_key_wrong_tags_are_refused_and_counted_and_the_keyed_run_completes() {
    let _s = serial();
    let dir = tmp("spoof_key_files");
    write_key(&dir, "robot.key", &key_hex(0x5a), 0o600);
    let key_file = dir.join("robot.key");
    let extra = format!("key_file = {:?}\n", key_file.to_str().unwrap());
    // The emulator also injects STATEs of the next tick with one tag byte wrong.
    let mut st = start("spoof_key", &extra, &["--inject-faults"]);
    let bridge = st.running_bridge();
    let wrong = Key::from_bytes(&[0x11; 32]).unwrap();
    // In the window, but tagged with another key, or not tagged at all.
    spoof(st.robot, bridge, &forged(Kind::State, 600, Some(&wrong)));
    spoof(st.robot, bridge, &forged(Kind::State, 600, None));
    spoof(st.robot, bridge, &forged(Kind::Bye, 600, Some(&wrong)));
    spoof(bridge, st.robot, &forged(Kind::Bye, 600, Some(&wrong)));
    st.finish();
    let (s, e) = assert_clean(&st);
    let injected = e["injected_bad_tag"].as_u64().unwrap();
    assert!(injected >= 10, "{e}");
    // Every injected and forged one; a repeated HELLO would add its stale STATE 0 (of the
    // earlier attempt's session, so its tag does not verify either).
    let want = injected + 3;
    let got = counter(&s, "rejected_auth");
    if counter(&s, "hello_attempts") == 1 {
        assert_eq!(got, want, "{:?}", s.driver_counters);
    } else {
        assert!(got >= want, "{:?}", s.driver_counters);
    }
    assert_eq!(e["rejected_auth"], 1, "{e}");
    assert_eq!(e["sessions"], 1, "{e}");
    // The other injected faults are still caught by what catches them.
    for k in ["rejected_checksum", "rejected_truncated", "rejected_stale"] {
        assert!(counter(&s, k) > 0, "{k}: {:?}", s.driver_counters);
    }
    let log = read(&st.dir, "driver.err");
    assert!(log.contains("tag does not verify"), "{log}");
}

/// Runs `arm-driver-udp` against `robot` with scenario `cfg`; returns (exit code, stderr).
fn bridge_once(name: &str, cfg: &Path, robot: SocketAddr) -> (Option<i32>, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_arm-driver-udp"))
        .args(["--config", cfg.to_str().unwrap()])
        .args([
            "--domain",
            &domain(name),
            "--robot-addr",
            &robot.to_string(),
        ])
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn key_files_that_are_not_owner_only_or_too_short_are_refused_by_name() {
    let _s = serial();
    let dir = tmp("spoof_key_mode");
    let open = write_key(&dir, "open.key", &key_hex(1), 0o644);
    let short = write_key(&dir, "short.key", &"ab".repeat(31), 0o600);
    let free: SocketAddr = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    // A relative key_file is taken from the scenario's folder.
    let cfg = scenario(&dir, "key_file = \"open.key\"\n");
    let (code, err) = bridge_once("keymode", &cfg, free);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("[driver.udp] key_file"), "{err}");
    assert!(err.contains(open.to_str().unwrap()), "{err}");
    assert!(err.contains("mode 0644"), "{err}");
    assert!(err.contains("chmod 600"), "{err}");
    // The emulator refuses it the same way.
    let out = std::process::Command::new(common::bin_dir().join("arm-robot-emu"))
        .args([
            "--bind",
            "127.0.0.1:0",
            "--key-file",
            open.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("mode 0644"), "{err}");
    assert!(out.stdout.is_empty(), "it never listened");

    let cfg = scenario(&dir, "key_file = \"short.key\"\n");
    let (code, err) = bridge_once("keymode", &cfg, free);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("has 31 bytes, at least 32"), "{err}");
    assert!(err.contains(short.to_str().unwrap()), "{err}");

    let cfg = scenario(&dir, "seq_window = 0\n");
    let (code, err) = bridge_once("keymode", &cfg, free);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("driver.udp.seq_window = 0 is out of range"),
        "{err}"
    );
}

#[test]
fn peers_with_a_key_on_one_side_only_or_different_keys_refuse_each_other_by_name() {
    let _s = serial();
    let dir = tmp("spoof_mismatch");
    let a = write_key(&dir, "a.key", &key_hex(0xa1), 0o600);
    let b = write_key(&dir, "b.key", &key_hex(0xb2), 0o400);
    let plain = scenario(&dir, "");
    let keyed = dir.join("keyed.toml");
    std::fs::write(
        &keyed,
        std::fs::read_to_string(&plain).unwrap()
            + &format!("\n[driver.udp]\nkey_file = {:?}\n", a.to_str().unwrap()),
    )
    .unwrap();
    let cases: [(&Path, Option<&Path>, &str); 3] = [
        (
            &plain,
            Some(&a),
            "authenticates its datagrams (HMAC-SHA256), and this driver has no key",
        ),
        (&keyed, None, "does not authenticate its datagrams"),
        (&keyed, Some(&b), "the two sides have different keys"),
    ];
    for (i, (bridge_cfg, emu_key, want)) in cases.into_iter().enumerate() {
        let mut args = vec!["--config", plain.to_str().unwrap()];
        if let Some(k) = emu_key {
            args.extend(["--key-file", k.to_str().unwrap()]);
        }
        let (_emu, addr) = spawn_emulator(&args, &dir);
        let (code, err) = bridge_once(&format!("mismatch{i}"), bridge_cfg, addr);
        assert_eq!(code, Some(1), "case {i}: {err}");
        assert!(err.contains(want), "case {i}: {err}");
        assert!(read(&dir, "emu.err").contains("refusing HELLO"), "case {i}");
    }
}

#[test]
fn a_robot_of_another_protocol_version_is_refused_by_name() {
    // A robot speaking version 1 (no tag field): it answers every HELLO with a v1 HELLO_ACK.
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = robot.local_addr().unwrap();
    let answer = std::thread::spawn(move || {
        robot
            .set_read_timeout(Some(Duration::from_secs(30)))
            .unwrap();
        let mut buf = [0u8; 1024];
        let mut answered = 0;
        while let Ok((len, from)) = robot.recv_from(&mut buf) {
            assert!(len >= 20);
            let mut ack = Vec::new();
            ack.extend_from_slice(b"FJR1");
            ack.extend_from_slice(&1u16.to_le_bytes()); // version 1
            ack.extend_from_slice(&2u16.to_le_bytes()); // HELLO_ACK
            ack.extend_from_slice(&2u16.to_le_bytes()); // n
            ack.extend_from_slice(&0u16.to_le_bytes());
            ack.extend_from_slice(&buf[12..20]); // echoes the HELLO's seq
            ack.extend_from_slice(&0u64.to_le_bytes());
            ack.extend_from_slice(&1000.0f64.to_le_bytes());
            let crc = crc32(&ack);
            ack.extend_from_slice(&crc.to_le_bytes());
            robot.send_to(&ack, from).unwrap();
            answered += 1;
            if answered == 5 {
                break;
            }
        }
    });
    let dir = tmp("spoof_version");
    let cfg = scenario(&dir, "");
    let (code, err) = bridge_once("version", &cfg, addr);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("speaks FJR protocol version 1, this driver version 2"),
        "{err}"
    );
    answer.join().unwrap();
}

/// CRC-32 (IEEE), bitwise: independent of the codec under test.
fn crc32(b: &[u8]) -> u32 {
    let mut c = !0u32;
    for &x in b {
        c ^= u32::from(x);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xedb8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}
