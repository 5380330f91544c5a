//! The robot emulator alone, with this test acting as the bridge over loopback: every
//! malformed, truncated, corrupted, non-finite, duplicated, late or future TORQUE is refused
//! and counted, and never applied (the emulator's next STATE equals a local simulation that
//! only ever saw the valid torques); its watchdog and the SAFE command zero the torque.
//! Judged by order and count (STATE seqs, the emulator's counters), never by how long
//! something took: the host may pause either process for milliseconds.
#![allow(clippy::unwrap_used)]

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use arm_control::config::Scenario;
use arm_control::stack::Plant;
use arm_udp::protocol::{flags, Datagram, Kind, MAX_DATAGRAM};
use common::{json, read, serial, spawn_emulator, tmp};

struct Peer {
    sock: UdpSocket,
    buf: [u8; MAX_DATAGRAM],
}

impl Peer {
    fn new(emu: SocketAddr) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.connect(emu).unwrap();
        sock.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        Self {
            sock,
            buf: [0; MAX_DATAGRAM],
        }
    }

    fn send(&self, d: &Datagram) -> Vec<u8> {
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = d.encode(&mut buf);
        self.sock.send(&buf[..len]).unwrap();
        buf[..len].to_vec()
    }

    fn send_raw(&self, bytes: &[u8]) {
        self.sock.send(bytes).unwrap();
    }

    fn recv(&mut self) -> Datagram {
        let len = loop {
            match self.sock.recv(&mut self.buf) {
                // A blocking receive with a timeout is not restarted after SIGSTOP/SIGCONT
                // (how tests stall a process on purpose).
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                r => break r.unwrap(),
            }
        };
        Datagram::decode(&self.buf[..len]).unwrap()
    }

    /// Blocks for one STATE, then returns the newest queued one (the emulator runs on).
    fn newest_state(&mut self) -> Datagram {
        let mut d = self.recv();
        self.sock.set_nonblocking(true).unwrap();
        while let Ok(len) = self.sock.recv(&mut self.buf) {
            d = Datagram::decode(&self.buf[..len]).unwrap();
        }
        self.sock.set_nonblocking(false).unwrap();
        assert_eq!(d.kind, Kind::State);
        d
    }

    fn hello(&mut self, n: u16, rate: f64, fl: u16) -> Datagram {
        let mut h = Datagram::new(Kind::Hello, n, fl, 9, 0);
        h.payload_mut()[0] = rate;
        self.send(&h);
        let ack = self.recv();
        assert_eq!(ack.kind, Kind::HelloAck);
        assert_eq!(ack.seq, 9, "the ACK echoes the HELLO's seq");
        ack
    }
}

fn torque(seq: u64, u: [f64; 2], fl: u16) -> Datagram {
    let mut d = Datagram::new(Kind::Torque, 2, fl, seq, 0);
    d.payload_mut().copy_from_slice(&u);
    d
}

fn assert_state_is(d: &Datagram, r: u64, plant: &Plant) {
    assert_eq!(d.kind, Kind::State);
    assert_eq!(d.seq, r);
    assert_eq!(d.time_ns, r * 1_000_000);
    let x = plant.state();
    for (i, v) in d.payload().iter().enumerate() {
        assert_eq!(
            v.to_bits(),
            x[i].to_bits(),
            "STATE {r} value {i}: {v} vs local simulation {}",
            x[i]
        );
    }
}

#[test]
fn lockstep_emulator_rejects_and_counts_bad_torques_and_never_applies_them() {
    let _s = serial();
    let dir = tmp("emu-lockstep");
    let stats = dir.join("stats.json");
    let (mut emu, addr) = spawn_emulator(
        &["--mode", "lockstep", "--stats", stats.to_str().unwrap()],
        &dir,
    );
    let mut p = Peer::new(addr);
    let ack = p.hello(2, 1000.0, flags::LOCKSTEP);
    assert!(!ack.has(flags::REFUSED));
    assert!(ack.has(flags::LOCKSTEP));
    assert_eq!((ack.n_links, ack.payload()[0]), (2, 1000.0));

    // The emulator simulates the scenario's actual arm: a local Plant is its twin.
    let mut plant = Plant::new(&Scenario::paper_two_link());
    let s0 = p.recv();
    assert_state_is(&s0, 0, &plant);

    let huge = [1500.0, -1500.0];
    let cycles = 40u64;
    let mut sent = [0u64; 8]; // checksum, truncated, nonfinite, malformed, future, late, duplicate
    let mut u = [0.0; 2];
    let mut last_valid: Vec<u8> = Vec::new();
    for r in 0..cycles {
        // A duplicate of the last applied torque (arrives while r is current).
        if r > 0 {
            p.send_raw(&last_valid);
            sent[6] += 1;
        }
        // Garbage first, all with a torque that would be visible in the next STATE.
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = torque(r, huge, 0).encode(&mut buf);
        let mut bad = buf;
        bad[len - 2] ^= 0x10;
        p.send_raw(&bad[..len]);
        sent[0] += 1;
        p.send_raw(&buf[..len - 5]);
        sent[1] += 1;
        p.send(&torque(r, [f64::NAN, 0.0], 0));
        sent[2] += 1;
        let mut three = Datagram::new(Kind::Torque, 3, 0, r, 0);
        three.payload_mut().fill(1500.0);
        p.send(&three);
        let mut magic = buf;
        magic[0] = b'X';
        p.send_raw(&magic[..len]);
        sent[3] += 2;
        p.send(&torque(r + 3, huge, 0));
        sent[4] += 1;
        if r >= 2 {
            p.send(&torque(r - 2, huge, 0));
            sent[5] += 1;
        }
        // Then the valid answer: a soft spring toward 0.
        let x = plant.state();
        u = [-20.0 * x[0], -10.0 * x[1]];
        last_valid = p.send(&torque(r, u, 0));
        plant.step(&u);
        let next = p.recv();
        assert_state_is(&next, r + 1, &plant);
        assert!(!next.has(flags::SAFE));
    }
    p.send(&Datagram::new(Kind::Bye, 2, 0, cycles, 0));
    let st = emu.wait_for(Duration::from_secs(10));
    assert!(st.success(), "{}", read(&dir, "emu.err"));
    let s = json(&stats);
    let expect = [
        ("rejected_checksum", sent[0]),
        ("rejected_truncated", sent[1]),
        ("rejected_nonfinite", sent[2]),
        ("rejected_malformed", sent[3]),
        ("rejected_future", sent[4]),
        ("rejected_late", sent[5]),
        ("rejected_duplicate", sent[6]),
        ("torques_applied", cycles),
        ("ticks", cycles),
        ("misses", 0),
        ("watchdog_trips", 0),
        ("safe_commands", 0),
        ("hellos", 1),
        ("hellos_refused", 0),
        ("last_applied_seq", cycles - 1),
    ];
    for (k, v) in expect {
        assert_eq!(s[k].as_u64(), Some(v), "{k}: {s}");
    }
    assert_eq!(s["stop_reason"], "bye");
    assert_eq!(s["mode"], "lockstep");
    assert_eq!(s["last_applied_torque_nm"][0].as_f64(), Some(u[0]));
    assert_eq!(s["last_applied_torque_nm"][1].as_f64(), Some(u[1]));
    assert_eq!(s["final_link_pos_rad"][0].as_f64(), Some(plant.state()[0]));
    // The JSON line on stderr says the same.
    let err = read(&dir, "emu.err");
    let line = err.lines().rev().find(|l| l.starts_with('{')).unwrap();
    let from_stderr: serde_json::Value = serde_json::from_str(line).unwrap();
    assert_eq!(from_stderr, s);
}

/// Judged in the robot's own ticks, not in wall time: whether or not the answer to STATE `a`
/// made it, ticks a+1..=a+3 had no valid torque, so from STATE a+4 on every STATE is flagged
/// SAFE (watchdog of 3 periods), however the host ran either process meanwhile.
fn assert_the_watchdog_trips_after_3_silent_ticks(p: &mut Peer, a: u64) {
    loop {
        let d = p.recv();
        assert_eq!(d.kind, Kind::State);
        if d.seq >= a + 4 {
            assert!(
                d.has(flags::SAFE),
                "STATE {} after 3 ticks without torque (last answered {a}) is not flagged SAFE",
                d.seq
            );
        }
        if d.seq >= a + 10 {
            break;
        }
    }
}

/// Sends a SAFE command, then a HELLO of the open session as a barrier: the robot reads its
/// socket in order, so its ACK means the SAFE command was taken, and the first STATE after
/// the ACK comes from a later tick. By then the SAFE tick has happened (before the ACK, or at
/// that STATE), so some STATE up to it is flagged SAFE.
fn assert_a_safe_command_is_obeyed(p: &mut Peer) {
    let s = p.newest_state();
    p.send(&torque(s.seq, [0.0, 0.0], flags::SAFE));
    let mut barrier = Datagram::new(Kind::Hello, 2, flags::NONE, 9, 0);
    barrier.payload_mut()[0] = 1000.0;
    p.send(&barrier);
    let (mut flagged, mut acked) = (false, false);
    loop {
        let d = p.recv();
        flagged |= d.kind == Kind::State && d.has(flags::SAFE);
        if acked && d.kind == Kind::State {
            break;
        }
        if d.kind == Kind::HelloAck {
            assert!(!d.has(flags::REFUSED), "{d:?}");
            acked = true;
        }
    }
    assert!(flagged, "no STATE flagged SAFE after the SAFE command");
}

#[test]
fn realtime_emulator_watchdog_and_safe_command_zero_the_torque() {
    let _s = serial();
    let dir = tmp("emu-watchdog");
    let stats = dir.join("stats.json");
    let (mut emu, addr) = spawn_emulator(
        &[
            "--watchdog-periods",
            "3",
            "--stats",
            stats.to_str().unwrap(),
        ],
        &dir,
    );
    let mut p = Peer::new(addr);
    let ack = p.hello(2, 1000.0, flags::NONE);
    assert!(!ack.has(flags::REFUSED) && !ack.has(flags::LOCKSTEP));
    let s0 = p.recv();
    assert_eq!(s0.seq, 0);
    // The robot waits for TORQUE 0 before its clock starts.
    std::thread::sleep(Duration::from_millis(50));
    p.sock.set_nonblocking(true).unwrap();
    assert!(
        p.sock.recv(&mut p.buf).is_err(),
        "no STATE 1 before TORQUE 0"
    );
    p.sock.set_nonblocking(false).unwrap();
    p.send(&torque(0, [1.0, 1.0], 0));

    // A: answer every STATE (the newest one: the robot runs on its own clock).
    let mut last_answered = 0;
    for _ in 0..30 {
        let s = p.newest_state();
        p.send(&torque(s.seq, [1.0, 1.0], 0));
        last_answered = s.seq;
    }
    // B: stop answering.
    assert_the_watchdog_trips_after_3_silent_ticks(&mut p, last_answered);
    // C: answer again: the first valid torque applied lets the watchdog go. Bounded by a
    // count a stalled host still meets, not by time.
    let mut released = false;
    for _ in 0..1000 {
        let s = p.newest_state();
        if !s.has(flags::SAFE) {
            released = true;
            break;
        }
        p.send(&torque(s.seq, [1.0, 1.0], 0));
    }
    assert!(released, "1000 valid torques did not release the watchdog");
    // D: a SAFE command zeroes the torque for the tick it arrives in, whatever its seq.
    assert_a_safe_command_is_obeyed(&mut p);
    // A BYE counts inside the sequence window only: at the current tick.
    let last = p.newest_state();
    p.send(&Datagram::new(Kind::Bye, 2, 0, last.seq, 0));
    assert!(emu.wait_for(Duration::from_secs(10)).success());
    let s = json(&stats);
    let n = |k: &str| s[k].as_u64().unwrap();
    // Counts, not durations: at least ticks a+3..=a+9 at zero torque by the watchdog.
    assert!(n("watchdog_trips") >= 1, "{s}");
    assert!(n("watchdog_ticks") >= 7, "{s}");
    assert!(n("misses") >= n("watchdog_ticks"), "{s}");
    assert_eq!(n("safe_commands"), 1, "{s}");
    assert_eq!(n("safe_ticks"), 1, "{s}");
    assert!(n("torques_applied") >= 1, "{s}");
    // Every tick applied a fresh torque, missed one, or obeyed the SAFE command.
    assert_eq!(
        n("ticks"),
        n("torques_applied") + n("misses") + n("safe_ticks"),
        "{s}"
    );
    // Nothing was valid after the SAFE command: the torque stayed zero.
    assert_eq!(
        s["last_applied_torque_nm"],
        serde_json::json!([0.0, 0.0]),
        "{s}"
    );
    assert_eq!(s["mode"], "realtime");
    assert!(read(&dir, "emu.err").contains("watchdog applies zero torque"));
}

#[test]
fn emulator_refuses_wrong_sessions_with_a_clear_log_line() {
    let _s = serial();
    let dir = tmp("emu-refuse");
    let stats = dir.join("stats.json");
    let (mut emu, addr) = spawn_emulator(&["--stats", stats.to_str().unwrap()], &dir);
    let mut p = Peer::new(addr);
    // Wrong links, rate, mode: refused, the ACK says what the robot is.
    for (n, rate, fl) in [(3, 1000.0, 0), (2, 500.0, 0), (2, 1000.0, flags::LOCKSTEP)] {
        let ack = p.hello(n, rate, fl);
        assert!(ack.has(flags::REFUSED), "{n} {rate} {fl}");
        assert_eq!((ack.n_links, ack.payload()[0]), (2, 1000.0));
        assert!(!ack.has(flags::LOCKSTEP));
    }
    // A TORQUE before any session is not applied.
    p.send(&torque(0, [9.0, 9.0], 0));
    let ack = p.hello(2, 1000.0, 0);
    assert!(!ack.has(flags::REFUSED));
    assert_eq!(p.recv().seq, 0);
    // A second bridge is refused while the session is open, and its torques are foreign.
    let mut q = Peer::new(addr);
    assert!(q.hello(2, 1000.0, 0).has(flags::REFUSED));
    q.send(&torque(0, [9.0, 9.0], 0));
    // It asks again and is refused again: the emulator reads its socket in order, so the
    // answer means the foreign torque before it is filed (no sleep to wait for that).
    assert!(q.hello(2, 1000.0, 0).has(flags::REFUSED));
    emu.signal("TERM");
    assert!(emu.wait_for(Duration::from_secs(10)).success());
    let s = json(&stats);
    assert_eq!(s["hellos"], 6, "{s}");
    assert_eq!(s["hellos_refused"], 5, "{s}");
    assert_eq!(s["rejected_unexpected"], 1, "{s}");
    assert_eq!(s["rejected_foreign"], 1, "{s}");
    assert_eq!(s["ticks"], 0, "{s}");
    assert_eq!(s["stop_reason"], "signal");
    let log = read(&dir, "emu.err");
    assert!(
        log.contains("refusing HELLO: it is for 3 links, this robot has 2"),
        "{log}"
    );
    assert!(log.contains("refusing HELLO: it runs at 500 Hz"), "{log}");
    assert!(
        log.contains("refusing HELLO: it runs in lockstep mode"),
        "{log}"
    );
    assert!(log.contains("a session with 127.0.0.1:"), "{log}");
}

#[test]
fn emulator_refuses_to_bind_a_non_loopback_address() {
    for bind in ["0.0.0.0:0", "192.0.2.1:4000", "[::]:0"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_arm-robot-emu"))
            .args(["--bind", bind])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{bind}");
        assert!(out.stdout.is_empty(), "{bind}: no listening line");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("loopback only"), "{bind}: {err}");
    }
}
