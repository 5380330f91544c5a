//! [`RobotEmulator`]: a robot controller speaking FJR1, for tests on loopback. It simulates
//! the scenario's actual arm with [`Plant`] (parameters and disturbances) and behaves like a
//! hardware controller would: it keeps its own clock, streams STATE r every period, applies
//! the TORQUE answering r if it arrived before tick r+1 (else holds the last torque and
//! counts a miss), has its own watchdog, and refuses and counts every datagram it must not
//! apply.
//!
//! Session: the emulator waits (without limit) for a HELLO, answers HELLO_ACK and sends
//! STATE 0, then waits (without limit: the robot holds still until the stream starts) for
//! TORQUE 0. From then on:
//!
//! - `realtime`: tick r+1 is at `T + r / rate`, T = arrival of TORQUE 0. Between ticks it
//!   collects the answer to r; at the tick it integrates one period with it and sends the
//!   next STATE. A tick more than a period late re-anchors the clock (counted as overrun).
//! - `lockstep`: the tick happens as soon as TORQUE r arrives (or after the lockstep timeout,
//!   a miss), so runs are deterministic.
//!
//! TORQUE validation: undecodable (by [`RejectClass`]), wrong n_links, non-finite → refused;
//! seq ≠ r → refused as duplicate (the seq last applied or already answered), late (older) or
//! future. A TORQUE flagged SAFE means "apply zero now" whatever its seq. Watchdog: no valid
//! torque for `watchdog_periods` ticks → zero torque until a valid one comes back.
//!
//! With a [`Key`] every datagram must carry a valid tag of the session (HELLO: of its own
//! nonce), else it is refused and counted (`rejected_auth`); a HELLO that fails for the key
//! (no tag, a tag without a key here, another key) is answered with a refusal so the bridge
//! can name the mismatch. A BYE ends the session only inside the sequence window: its seq
//! at most the current tick and at most the window behind it.

use std::io::{self, ErrorKind};
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::{AsFd, BorrowedFd};
use std::time::{Duration, Instant};

use arm_control::config::Scenario;
use arm_control::stack::Plant;
use serde::Serialize;
use shared_types::MAX_LINKS;
use tracing::{info, warn};

use crate::net::wait_readable;
use crate::protocol::{
    flags, Datagram, DecodeError, Key, Kind, RejectClass, Session, MAX_DATAGRAM, VERSION,
};

/// How the emulated robot keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EmuMode {
    /// Its own clock at the scenario's rate.
    Realtime,
    /// One tick per TORQUE (deterministic).
    Lockstep,
}

/// Emulator settings.
#[derive(Debug, Clone)]
pub struct EmuConfig {
    /// Timing mode.
    pub mode: EmuMode,
    /// Ticks without a valid torque before the watchdog applies zero torque (>= 1).
    pub watchdog_periods: u32,
    /// Send a bad-CRC, a truncated, a duplicated and a stale STATE now and then.
    pub inject_faults: bool,
    /// One injected fault every this many ticks (the four kinds in turn), >= 4.
    pub inject_every: u64,
    /// Lockstep: how long to wait for TORQUE r (r >= 1) before counting a miss.
    pub lockstep_timeout: Duration,
    /// Sessions to serve before exiting (0: until a signal). After each BYE the arm is reset
    /// to x(0) and the next HELLO opens a new session (the launcher's `--ndo both` runs two).
    pub sessions: u64,
    /// The shared key (tags on every datagram), or none (a trusted link).
    pub key: Option<Key>,
    /// How far behind the current tick a BYE's seq may be.
    pub seq_window: u64,
}

impl Default for EmuConfig {
    fn default() -> Self {
        Self {
            mode: EmuMode::Realtime,
            watchdog_periods: 3,
            inject_faults: false,
            inject_every: 50,
            lockstep_timeout: Duration::from_secs(5),
            sessions: 1,
            key: None,
            seq_window: arm_schema::config::UdpLinkConfig::DEFAULT_SEQ_WINDOW,
        }
    }
}

/// What the emulator did; printed as JSON at exit.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EmuStats {
    /// Timing mode (`realtime` / `lockstep`).
    pub mode: String,
    /// Links.
    pub n_links: usize,
    /// Rate \[Hz\].
    pub rate_hz: f64,
    /// Sessions ended by a BYE.
    pub sessions: u64,
    /// HELLOs received.
    pub hellos: u64,
    /// HELLOs refused (wrong n_links, rate or mode, or another session open).
    pub hellos_refused: u64,
    /// Ticks integrated.
    pub ticks: u64,
    /// STATEs sent (not counting injected faults).
    pub states_sent: u64,
    /// Ticks that applied a fresh valid torque.
    pub torques_applied: u64,
    /// Ticks without a valid torque in time (last torque held, or zero by the watchdog).
    pub misses: u64,
    /// Times the watchdog switched to zero torque.
    pub watchdog_trips: u64,
    /// Ticks at zero torque by the watchdog.
    pub watchdog_ticks: u64,
    /// TORQUEs flagged SAFE received.
    pub safe_commands: u64,
    /// Ticks at zero torque because of a SAFE command.
    pub safe_ticks: u64,
    /// Undecodable: bad magic, version, kind, length or n_links.
    pub rejected_malformed: u64,
    /// Truncated.
    pub rejected_truncated: u64,
    /// CRC mismatch.
    pub rejected_checksum: u64,
    /// NaN/inf torque.
    pub rejected_nonfinite: u64,
    /// TORQUE with the seq already answered or last applied.
    pub rejected_duplicate: u64,
    /// TORQUE older than the current tick (arrived after its tick).
    pub rejected_late: u64,
    /// TORQUE for a tick not reached yet.
    pub rejected_future: u64,
    /// Datagrams from an address other than the session's peer.
    pub rejected_foreign: u64,
    /// Datagrams without a valid tag (with a key), or with a tag (without one).
    pub rejected_auth: u64,
    /// BYEs outside the sequence window (ahead of the current tick, or too far behind).
    pub rejected_window: u64,
    /// Valid datagrams of a kind a robot does not expect (STATE, HELLO_ACK, TORQUE before
    /// HELLO).
    pub rejected_unexpected: u64,
    /// Injected bad-CRC STATEs.
    pub injected_checksum: u64,
    /// Injected truncated STATEs.
    pub injected_truncated: u64,
    /// Injected duplicated STATEs.
    pub injected_duplicate: u64,
    /// Injected stale STATEs.
    pub injected_stale: u64,
    /// Injected STATEs with a wrong tag (with a key only).
    pub injected_bad_tag: u64,
    /// Realtime ticks more than a period late (clock re-anchored).
    pub overruns: u64,
    /// Seq of the last applied fresh torque (null if none).
    pub last_applied_seq: Option<u64>,
    /// Torque applied over the last tick [N m].
    pub last_applied_torque_nm: Vec<f64>,
    /// Link angles after the last tick \[rad\].
    pub final_link_pos_rad: Vec<f64>,
    /// `bye`, `signal`.
    pub stop_reason: String,
}

/// The emulated robot controller on one bound socket.
pub struct RobotEmulator {
    cfg: EmuConfig,
    plant: Plant,
    /// The arm at x(0), for the next session.
    plant0: Plant,
    n: usize,
    rate_hz: f64,
    period_ns: u64,
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    /// The session's nonces (the bridge's from its HELLO, this robot's from the ACK).
    session: Session,
    /// Current tick: STATE r was sent, TORQUE r is awaited.
    r: u64,
    /// TORQUE 0 arrived (the clock runs).
    started: bool,
    answer: Option<[f64; MAX_LINKS]>,
    safe_now: bool,
    /// Torque applied over the last tick.
    u: [f64; MAX_LINKS],
    /// Consecutive ticks without a valid torque.
    no_valid: u32,
    watchdog: bool,
    last_tick_safe: bool,
    rx: [u8; MAX_DATAGRAM],
    tx: [u8; MAX_DATAGRAM],
    s: EmuStats,
}

enum Event {
    None,
    Bye,
}

impl RobotEmulator {
    /// The emulator for `scenario` on `sock` (made non-blocking here).
    pub fn new(cfg: EmuConfig, scenario: &Scenario, sock: UdpSocket) -> io::Result<Self> {
        sock.set_nonblocking(true)?;
        let n = scenario.n();
        let period_ns = (1e9 / scenario.timing.rate_hz).round() as u64;
        let s = EmuStats {
            mode: match cfg.mode {
                EmuMode::Realtime => "realtime".to_owned(),
                EmuMode::Lockstep => "lockstep".to_owned(),
            },
            n_links: n,
            rate_hz: scenario.timing.rate_hz,
            ..EmuStats::default()
        };
        Ok(Self {
            cfg: EmuConfig {
                watchdog_periods: cfg.watchdog_periods.max(1),
                inject_every: cfg.inject_every.max(4),
                ..cfg
            },
            plant: Plant::new(scenario),
            plant0: Plant::new(scenario),
            n,
            rate_hz: scenario.timing.rate_hz,
            period_ns,
            sock,
            peer: None,
            session: Session::default(),
            r: 0,
            started: false,
            answer: None,
            safe_now: false,
            u: [0.0; MAX_LINKS],
            no_valid: 0,
            watchdog: false,
            last_tick_safe: false,
            rx: [0; MAX_DATAGRAM],
            tx: [0; MAX_DATAGRAM],
            s,
        })
    }

    /// Runs until the last session's BYE or until `stop` (e.g. a signalfd) becomes readable.
    pub fn run(mut self, stop: Option<BorrowedFd<'_>>) -> io::Result<EmuStats> {
        let period = Duration::from_nanos(self.period_ns);
        // Realtime: STATE r (r >= 1) is sent at anchor + (r - 1) period.
        let mut anchor = Instant::now();
        let mut deadline: Option<Instant> = None;
        let lockstep = self.cfg.mode == EmuMode::Lockstep;
        loop {
            let ready = wait_readable(self.sock.as_fd(), stop, deadline)?;
            if ready.second {
                self.s.stop_reason = "signal".to_owned();
                info!("termination signal received, stopping");
                break;
            }
            let mut bye = false;
            loop {
                match self.sock.recv_from(&mut self.rx) {
                    Ok((len, from)) => {
                        if let Event::Bye = self.on_datagram(len, from)? {
                            bye = true;
                            break;
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == ErrorKind::Interrupted => {}
                    // An ICMP error of an earlier send (the peer's port closed): the peer
                    // is gone; keep running on the watchdog until BYE or a signal.
                    Err(e) if e.kind() == ErrorKind::ConnectionRefused => {}
                    Err(e) => return Err(e),
                }
                if lockstep && self.started && self.answer_in() {
                    self.tick()?;
                    deadline = Some(Instant::now() + self.cfg.lockstep_timeout);
                }
                if !self.started && self.answer_in() {
                    // Tick 0: the robot held still until the stream started; the clock
                    // starts now.
                    self.started = true;
                    self.tick()?;
                    anchor = Instant::now();
                    deadline = Some(if lockstep {
                        anchor + self.cfg.lockstep_timeout
                    } else {
                        anchor + period
                    });
                }
            }
            if bye {
                self.s.sessions += 1;
                if self.cfg.sessions != 0 && self.s.sessions >= self.cfg.sessions {
                    self.s.stop_reason = "bye".to_owned();
                    info!(ticks = self.s.ticks, "BYE from the bridge, stopping");
                    break;
                }
                info!(
                    ticks = self.s.ticks,
                    sessions = self.s.sessions,
                    "BYE from the bridge: arm reset to x(0), waiting for the next HELLO"
                );
                self.reset();
                deadline = None;
                continue;
            }
            let now = Instant::now();
            if self.started && deadline.is_some_and(|d| now >= d) {
                // The answer to r did not come (lockstep: within the timeout) or, realtime,
                // its period is over.
                self.tick()?;
                deadline = Some(if lockstep {
                    Instant::now() + self.cfg.lockstep_timeout
                } else {
                    let mut due = anchor + Duration::from_nanos(self.period_ns * self.r);
                    let now = Instant::now();
                    if now > due {
                        // More than a period behind: re-anchor instead of a burst of ticks.
                        self.s.overruns += 1;
                        let back = Duration::from_nanos(self.period_ns * (self.r - 1));
                        anchor = now.checked_sub(back).unwrap_or(now);
                        due = now + period;
                    }
                    due
                });
            }
        }
        let n = self.n;
        self.s.last_applied_torque_nm = self.u[..n].to_vec();
        self.s.final_link_pos_rad = self.plant.state()[..n].to_vec();
        Ok(self.s)
    }

    /// Back to the state before the first HELLO (counters keep counting).
    fn reset(&mut self) {
        self.plant = self.plant0.clone();
        self.peer = None;
        self.session = Session::default();
        self.r = 0;
        self.started = false;
        self.answer = None;
        self.safe_now = false;
        self.u = [0.0; MAX_LINKS];
        self.no_valid = 0;
        self.watchdog = false;
        self.last_tick_safe = false;
    }

    /// The answer for the current tick has arrived (a valid TORQUE r, or a SAFE command).
    fn answer_in(&self) -> bool {
        self.peer.is_some() && (self.answer.is_some() || self.safe_now)
    }

    fn count_reject(&mut self, e: &DecodeError, from: SocketAddr) {
        let s = &mut self.s;
        let count = match e.class() {
            RejectClass::Truncated => &mut s.rejected_truncated,
            RejectClass::Checksum => &mut s.rejected_checksum,
            RejectClass::NonFinite => &mut s.rejected_nonfinite,
            RejectClass::Auth => &mut s.rejected_auth,
            RejectClass::Malformed => &mut s.rejected_malformed,
        };
        *count += 1;
        if *count <= 3 {
            if let DecodeError::BadVersion { found } = e {
                warn!(
                    %from,
                    "datagram rejected: FJR protocol version {found}, this robot speaks \
                     version {VERSION} (update the side that is behind)"
                );
            } else {
                warn!(%from, "datagram rejected: {e}");
            }
        }
    }

    fn on_datagram(&mut self, len: usize, from: SocketAddr) -> io::Result<Event> {
        let frame = Datagram::decode_unverified(&self.rx[..len]).and_then(|d| {
            // A HELLO is looked at even when its tag fails, to answer with a refusal.
            if d.kind == Kind::Hello {
                return Ok(d);
            }
            Datagram::decode_auth(&self.rx[..len], self.cfg.key.as_ref(), self.session)
        });
        let d = match frame {
            Ok(d) => d,
            Err(e) => {
                if self.peer.is_some_and(|p| p != from) {
                    self.s.rejected_foreign += 1;
                    return Ok(Event::None);
                }
                self.count_reject(&e, from);
                return Ok(Event::None);
            }
        };
        if d.kind == Kind::Hello {
            let checked =
                Datagram::decode_auth(&self.rx[..len], self.cfg.key.as_ref(), self.session);
            if let Err(e) = checked {
                let key_mismatch = e.class() == RejectClass::Auth;
                self.count_reject(&e, from);
                if key_mismatch && self.peer.is_none() {
                    // Tell the bridge: it names the mismatch (no key on one side, or two
                    // keys). A refusal opens nothing.
                    self.refuse_hello(&d, from, &e.to_string())?;
                }
                return Ok(Event::None);
            }
            self.on_hello(&d, from)?;
            return Ok(Event::None);
        }
        if self.peer != Some(from) {
            if self.peer.is_some() {
                self.s.rejected_foreign += 1;
            } else {
                self.s.rejected_unexpected += 1;
            }
            return Ok(Event::None);
        }
        match d.kind {
            Kind::Bye if d.seq > self.r || self.r - d.seq > self.cfg.seq_window => {
                // A replayed BYE of an old tick, or one for a tick not reached.
                self.s.rejected_window += 1;
                if self.s.rejected_window <= 3 {
                    warn!(
                        %from,
                        seq = d.seq,
                        r = self.r,
                        window = self.cfg.seq_window,
                        "BYE rejected: its seq is outside the sequence window"
                    );
                }
                Ok(Event::None)
            }
            Kind::Bye => Ok(Event::Bye),
            Kind::Torque if d.n() != self.n => {
                self.s.rejected_malformed += 1;
                Ok(Event::None)
            }
            Kind::Torque => {
                self.on_torque(&d);
                Ok(Event::None)
            }
            Kind::Hello | Kind::HelloAck | Kind::State => {
                self.s.rejected_unexpected += 1;
                Ok(Event::None)
            }
        }
    }

    /// Answers a HELLO with a refusal (nothing opened).
    fn refuse_hello(&mut self, d: &Datagram, from: SocketAddr, why: &str) -> io::Result<()> {
        self.s.hellos += 1;
        self.s.hellos_refused += 1;
        warn!(%from, "refusing HELLO: {why}");
        let lockstep = self.cfg.mode == EmuMode::Lockstep;
        let fl = flags::REFUSED
            | if lockstep {
                flags::LOCKSTEP
            } else {
                flags::NONE
            };
        let mut ack = Datagram::new(Kind::HelloAck, self.n as u16, fl, d.seq, Session::nonce());
        ack.payload_mut()[0] = self.rate_hz;
        let len = ack.encode_auth(&mut self.tx, self.cfg.key.as_ref(), Session::default());
        self.send_to(len, from)
    }

    fn on_hello(&mut self, d: &Datagram, from: SocketAddr) -> io::Result<()> {
        self.s.hellos += 1;
        let lockstep = self.cfg.mode == EmuMode::Lockstep;
        let why = if d.n() != self.n {
            Some(format!(
                "it is for {} links, this robot has {}",
                d.n_links, self.n
            ))
        } else if (d.payload()[0] - self.rate_hz).abs() > 1e-9 * self.rate_hz {
            Some(format!(
                "it runs at {} Hz, this robot at {} Hz",
                d.payload()[0],
                self.rate_hz
            ))
        } else if d.has(flags::LOCKSTEP) != lockstep {
            Some(format!(
                "it runs in {} mode, this robot in {} mode",
                if d.has(flags::LOCKSTEP) {
                    "lockstep"
                } else {
                    "realtime"
                },
                if lockstep { "lockstep" } else { "realtime" }
            ))
        } else if self.peer.is_some_and(|p| p != from) {
            Some(format!(
                "a session with {} is open",
                self.peer.map_or(String::new(), |p| p.to_string())
            ))
        } else {
            None
        };
        let mut fl = if lockstep {
            flags::LOCKSTEP
        } else {
            flags::NONE
        };
        if let Some(why) = &why {
            self.s.hellos_refused += 1;
            fl |= flags::REFUSED;
            warn!(%from, "refusing HELLO: {why}");
        }
        // The ACK's time field carries this robot's session nonce (its tags bind to both).
        let robot_nonce = if why.is_none() && self.peer == Some(from) && self.started {
            self.session.robot // a repeated HELLO of the open session
        } else {
            Session::nonce()
        };
        let mut ack = Datagram::new(Kind::HelloAck, self.n as u16, fl, d.seq, robot_nonce);
        ack.payload_mut()[0] = self.rate_hz;
        let len = ack.encode_auth(&mut self.tx, self.cfg.key.as_ref(), Session::default());
        self.send_to(len, from)?;
        if why.is_none() {
            if self.peer.is_none() {
                info!(
                    peer = %from,
                    n = self.n,
                    rate_hz = self.rate_hz,
                    authenticated = self.cfg.key.is_some(),
                    "session open"
                );
            }
            self.peer = Some(from);
            if !self.started {
                // Until the stream starts, the latest HELLO's nonces are the session's.
                self.session = Session {
                    bridge: d.seq,
                    robot: robot_nonce,
                };
            }
            if !self.started {
                self.send_state()?;
            }
        }
        Ok(())
    }

    fn on_torque(&mut self, d: &Datagram) {
        let s = &mut self.s;
        if d.has(flags::SAFE) {
            s.safe_commands += 1;
            if !self.safe_now && s.safe_commands <= 3 {
                warn!(seq = d.seq, r = self.r, "SAFE command: zero torque now");
            }
            self.safe_now = true;
            return;
        }
        if d.seq == self.r {
            if self.answer.is_some() {
                s.rejected_duplicate += 1;
            } else {
                let mut u = [0.0; MAX_LINKS];
                u[..self.n].copy_from_slice(d.payload());
                self.answer = Some(u);
            }
        } else if d.seq < self.r {
            if Some(d.seq) == s.last_applied_seq {
                s.rejected_duplicate += 1;
            } else {
                s.rejected_late += 1;
            }
        } else {
            s.rejected_future += 1;
        }
    }

    /// Integrates tick r with the torque due, then sends STATE r+1.
    fn tick(&mut self) -> io::Result<()> {
        let s = &mut self.s;
        let zero = [0.0; MAX_LINKS];
        let mut safe = false;
        let u = if self.safe_now {
            s.safe_ticks += 1;
            self.no_valid = 0;
            safe = true;
            zero
        } else if let Some(u) = self.answer {
            if self.watchdog {
                self.watchdog = false;
                info!(r = self.r, "valid torques are back: watchdog released");
            }
            self.no_valid = 0;
            s.torques_applied += 1;
            s.last_applied_seq = Some(self.r);
            u
        } else {
            s.misses += 1;
            self.no_valid += 1;
            if self.no_valid >= self.cfg.watchdog_periods {
                if !self.watchdog {
                    self.watchdog = true;
                    s.watchdog_trips += 1;
                    warn!(
                        r = self.r,
                        periods = self.no_valid,
                        "no valid torque: watchdog applies zero torque"
                    );
                }
                s.watchdog_ticks += 1;
                safe = true;
                zero
            } else {
                self.u
            }
        };
        self.u = u;
        self.plant.step(&u[..self.n]);
        s.ticks += 1;
        self.last_tick_safe = safe;
        self.r += 1;
        self.answer = None;
        self.safe_now = false;
        self.send_state()
    }

    fn time_ns(&self) -> u64 {
        self.r * self.period_ns
    }

    fn send_state(&mut self) -> io::Result<()> {
        let Some(peer) = self.peer else {
            return Ok(());
        };
        let n = self.n;
        let fl = if self.last_tick_safe {
            flags::SAFE
        } else {
            flags::NONE
        };
        let mut d = Datagram::new(Kind::State, n as u16, fl, self.r, self.time_ns());
        // Positions as the simulated encoders report them (quantised, noisy when configured),
        // speeds exact: the same sensor reading the in-process plant gives.
        let mut y = [0.0; 2 * MAX_LINKS];
        self.plant.measure(&mut y);
        let payload = d.payload_mut();
        payload[..2 * n].copy_from_slice(&y[..2 * n]);
        payload[2 * n..4 * n].copy_from_slice(&self.plant.state()[2 * n..4 * n]);
        let key = self.cfg.key.as_ref();
        let len = d.encode_auth(&mut self.tx, key, self.session);
        self.send_to(len, peer)?;
        self.s.states_sent += 1;
        let every = self.cfg.inject_every;
        // With a key, a fifth fault: a STATE whose tag is wrong (CRC right).
        let kinds = if key.is_some() { 5 } else { 4 };
        if self.cfg.inject_faults && self.r > 0 && self.r.is_multiple_of(every) {
            match (self.r / every) % kinds {
                0 => {
                    self.tx[len - 1] ^= 0x5a; // the CRC no longer matches
                    self.send_to(len, peer)?;
                    self.s.injected_checksum += 1;
                }
                1 => {
                    self.send_to(len - 9, peer)?;
                    self.s.injected_truncated += 1;
                }
                2 => {
                    self.send_to(len, peer)?;
                    self.s.injected_duplicate += 1;
                }
                3 => {
                    d.seq = self.r - 2;
                    let len = d.encode_auth(&mut self.tx, key, self.session);
                    self.send_to(len, peer)?;
                    self.s.injected_stale += 1;
                }
                _ => {
                    // The next tick's STATE, with one tag byte wrong and a matching CRC: only
                    // the tag tells it from the real one.
                    d.seq = self.r + 1;
                    let len = d.encode_auth(&mut self.tx, key, self.session);
                    let tag_at = len - crate::protocol::CRC_LEN - 1;
                    self.tx[tag_at] ^= 0x01;
                    let crc = crc32fast::hash(&self.tx[..len - crate::protocol::CRC_LEN]);
                    self.tx[len - crate::protocol::CRC_LEN..len]
                        .copy_from_slice(&crc.to_le_bytes());
                    self.send_to(len, peer)?;
                    self.s.injected_bad_tag += 1;
                }
            }
        }
        Ok(())
    }

    fn send_to(&self, len: usize, to: SocketAddr) -> io::Result<()> {
        match self.sock.send_to(&self.tx[..len], to) {
            Ok(_) => Ok(()),
            // A full buffer or a peer that went away loses the datagram, as on a wire.
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::ConnectionRefused
                ) =>
            {
                Ok(())
            }
            Err(e) => Err(e),
        }
    }
}
