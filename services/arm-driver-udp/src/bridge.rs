//! [`UdpArm`]: a [`Driver`] of the driver SDK that bridges the arm's wire contract to a robot
//! controller speaking the FJR1 datagram protocol ([`arm_udp::protocol`]).
//!
//! Per SDK tick k: [`read_sensors`](Driver::read_sensors) blocks until the robot's next
//! valid STATE (the robot keeps the time: [`Clock::Hardware`]) and remembers its seq r;
//! [`write_torques`](Driver::write_torques) answers with TORQUE r. Everything that is not the
//! next valid STATE is refused and counted, never handed to the SDK: undecodable datagrams
//! (by [`RejectClass`]), STATEs with the seq already read (duplicates) or an older one
//! (stale), or one more than the sequence window ahead of the last one accepted; a seq jump
//! within the window counts the datagrams lost in between. When the bridge fell behind and
//! several STATEs are queued, the newest is used and the others counted as skipped. With a
//! [`Key`], every datagram must carry a valid HMAC-SHA256 tag of this session; a BYE counts
//! only when it is authentic and inside the window, like a STATE.
//!
//! The per-tick path allocates nothing: fixed stack buffers, one non-blocking connected
//! socket, `ppoll` for the wait.

use std::io::{self, ErrorKind};
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsFd;
use std::time::{Duration, Instant};

use arm_driver::{Clock, Driver, DriverError, SafeAction, SensorReading};
use tracing::{info, warn};

use arm_udp::net::wait_for;
use arm_udp::protocol::{
    flags, Datagram, DecodeError, Key, Kind, RejectClass, Session, MAX_DATAGRAM, VERSION,
};

/// How to reach the robot.
#[derive(Debug, Clone)]
pub struct BridgeConfig {
    /// The robot controller's address.
    pub robot_addr: SocketAddr,
    /// Links of the scenario (the robot must have as many).
    pub n_links: usize,
    /// Loop rate of the scenario \[Hz\] (the robot must stream at it).
    pub rate_hz: f64,
    /// The SDK runs in lockstep (the robot must too).
    pub lockstep: bool,
    /// Longest wait for the next STATE before [`DriverError::Timeout`].
    pub read_timeout: Duration,
    /// HELLO attempts before giving up.
    pub hello_attempts: u32,
    /// Wait for a HELLO_ACK per attempt.
    pub hello_timeout: Duration,
    /// The shared key: every datagram tagged and checked (`[driver.udp] key_file`). Without
    /// one the link must be trusted.
    pub key: Option<Key>,
    /// How far ahead of the last accepted STATE a seq may be (`[driver.udp] seq_window`).
    pub seq_window: u64,
}

/// Why the session with the robot could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum BridgeConnectError {
    /// The local socket could not be set up.
    #[error("setting up the UDP socket to {addr}: {source}")]
    Socket {
        /// Robot address.
        addr: SocketAddr,
        /// The OS error.
        source: io::Error,
    },
    /// No HELLO_ACK came back.
    #[error(
        "the robot at {addr} did not answer HELLO ({attempts} attempts, {timeout_ms} ms each{refused}); \
         is the robot controller (e.g. arm-robot-emu) running there?"
    )]
    NoAnswer {
        /// Robot address.
        addr: SocketAddr,
        /// Attempts made.
        attempts: u32,
        /// Wait per attempt \[ms\].
        timeout_ms: u64,
        /// ", connection refused" when the host said nothing listens on the port.
        refused: &'static str,
    },
    /// The robot answered, but the two sides do not trust each other's datagrams: another
    /// protocol version, a key on one side only, or different keys.
    #[error("the robot at {addr} {why}")]
    Mismatch {
        /// Robot address.
        addr: SocketAddr,
        /// What differs.
        why: String,
    },
    /// The robot refused the session although links, rate and mode match (it serves
    /// another bridge).
    #[error("the robot at {addr} refused the session (it has one open with another bridge; see its log)")]
    Refused {
        /// Robot address.
        addr: SocketAddr,
    },
    /// The robot has another number of links.
    #[error("the robot at {addr} has {robot_links} links, the scenario {links}")]
    WrongLinks {
        /// Robot address.
        addr: SocketAddr,
        /// The robot's n_links.
        robot_links: u16,
        /// The scenario's.
        links: usize,
    },
    /// The robot streams at another rate.
    #[error("the robot at {addr} runs at {robot_hz} Hz, the scenario at {hz} Hz")]
    WrongRate {
        /// Robot address.
        addr: SocketAddr,
        /// The robot's rate.
        robot_hz: f64,
        /// The scenario's.
        hz: f64,
    },
    /// One side runs in lockstep, the other in realtime.
    #[error("the robot at {addr} runs in {robot} mode, the driver in {driver} mode (give both the same --mode)")]
    WrongMode {
        /// Robot address.
        addr: SocketAddr,
        /// The robot's mode.
        robot: &'static str,
        /// The driver's mode.
        driver: &'static str,
    },
}

/// What the bridge counted; reported in `driver_summary.json` `driver_counters`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeCounters {
    /// STATEs handed to the SDK.
    pub states_read: u64,
    /// Valid STATEs superseded by a newer one queued behind them (the bridge fell behind).
    pub states_skipped: u64,
    /// Seq gaps: STATEs never received.
    pub lost_datagrams: u64,
    /// Undecodable: bad magic, version, kind, length or n_links.
    pub rejected_malformed: u64,
    /// Shorter than the layout.
    pub rejected_truncated: u64,
    /// CRC mismatch.
    pub rejected_checksum: u64,
    /// NaN/inf payload.
    pub rejected_nonfinite: u64,
    /// STATE with the seq of the last one read.
    pub rejected_duplicate: u64,
    /// STATE older than the last one read.
    pub rejected_stale: u64,
    /// Valid datagrams of a kind the robot should not send now (HELLO_ACK, TORQUE, HELLO).
    pub rejected_unexpected: u64,
    /// STATEs or BYEs more than the sequence window ahead of the last accepted STATE (and
    /// BYEs behind it).
    pub rejected_window: u64,
    /// Datagrams without a valid tag (with a key), or with a tag (without one).
    pub rejected_auth: u64,
    /// STATEs flagged SAFE (the robot applied zero torque over its last period).
    pub robot_safe_states: u64,
    /// TORQUEs sent.
    pub torques_sent: u64,
    /// TORQUEs flagged SAFE sent (the SDK's safe state).
    pub safe_sent: u64,
    /// TORQUEs the socket could not send at once (dropped).
    pub send_dropped: u64,
    /// HELLO attempts made.
    pub hello_attempts: u64,
}

/// The UDP bridge: one session with one robot.
#[derive(Debug)]
pub struct UdpArm {
    sock: UdpSocket,
    addr: SocketAddr,
    n: usize,
    read_timeout: Duration,
    /// Seq of the STATE read at the current tick (answered by the next TORQUE).
    robot_seq: u64,
    /// Highest valid STATE seq received (accepted).
    last_seen: Option<u64>,
    /// How far ahead of `last_seen` a seq may be.
    window: u64,
    key: Option<Key>,
    session: Session,
    /// The SDK is in its safe state with zero torque: TORQUEs carry SAFE.
    safe_zero: bool,
    rx: [u8; MAX_DATAGRAM],
    tx: [u8; MAX_DATAGRAM],
    c: BridgeCounters,
}

/// Mode names for messages.
fn mode_name(lockstep: bool) -> &'static str {
    if lockstep {
        "lockstep"
    } else {
        "realtime"
    }
}

impl UdpArm {
    /// Opens the session: connects a UDP socket to the robot and sends HELLO until a
    /// HELLO_ACK answers (checking links, rate and mode). The robot sends STATE 0 after its
    /// ACK; it waits in the socket for the first [`read_sensors`](Driver::read_sensors).
    pub fn connect(cfg: &BridgeConfig) -> Result<Self, BridgeConnectError> {
        let addr = cfg.robot_addr;
        let sock_err = |source| BridgeConnectError::Socket { addr, source };
        let bind: SocketAddr = if addr.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        let sock = UdpSocket::bind(bind).map_err(sock_err)?;
        sock.connect(addr).map_err(sock_err)?;
        sock.set_nonblocking(true).map_err(sock_err)?;
        let mut arm = Self {
            sock,
            addr,
            n: cfg.n_links,
            read_timeout: cfg.read_timeout,
            robot_seq: 0,
            last_seen: None,
            window: cfg.seq_window.max(1),
            key: cfg.key.clone(),
            session: Session::default(),
            safe_zero: false,
            rx: [0; MAX_DATAGRAM],
            tx: [0; MAX_DATAGRAM],
            c: BridgeCounters::default(),
        };
        let ack = arm.hello(cfg)?;
        // The robot reports its own links, rate and mode (also when it refuses): name the
        // mismatch if there is one.
        if ack.n() != cfg.n_links {
            return Err(BridgeConnectError::WrongLinks {
                addr,
                robot_links: ack.n_links,
                links: cfg.n_links,
            });
        }
        let robot_hz = ack.payload()[0];
        if (robot_hz - cfg.rate_hz).abs() > 1e-9 * cfg.rate_hz {
            return Err(BridgeConnectError::WrongRate {
                addr,
                robot_hz,
                hz: cfg.rate_hz,
            });
        }
        if ack.has(flags::LOCKSTEP) != cfg.lockstep {
            return Err(BridgeConnectError::WrongMode {
                addr,
                robot: mode_name(ack.has(flags::LOCKSTEP)),
                driver: mode_name(cfg.lockstep),
            });
        }
        if ack.has(flags::REFUSED) {
            return Err(BridgeConnectError::Refused { addr });
        }
        arm.session = Session {
            bridge: ack.seq,
            robot: ack.time_ns,
        };
        info!(
            robot = %addr,
            local = %arm.sock.local_addr().map_or_else(|e| e.to_string(), |a| a.to_string()),
            n = cfg.n_links,
            rate_hz = robot_hz,
            mode = mode_name(cfg.lockstep),
            authenticated = arm.key.is_some(),
            seq_window = arm.window,
            "session with the robot open"
        );
        Ok(arm)
    }

    fn hello(&mut self, cfg: &BridgeConfig) -> Result<Datagram, BridgeConnectError> {
        let addr = self.addr;
        let mut refused = false;
        // Why the robot's answers could not be used, if it answered at all.
        let mut mismatch: Option<String> = None;
        for attempt in 0..cfg.hello_attempts {
            self.c.hello_attempts += 1;
            let fl = if cfg.lockstep {
                flags::LOCKSTEP
            } else {
                flags::NONE
            };
            // A fresh nonce per attempt: the session's tags bind to it.
            let nonce = Session::nonce();
            let mut d = Datagram::new(Kind::Hello, cfg.n_links as u16, fl, nonce, 0);
            d.payload_mut()[0] = cfg.rate_hz;
            let len = d.encode_auth(&mut self.tx, self.key.as_ref(), Session::default());
            match self.sock.send(&self.tx[..len]) {
                Ok(_) => {}
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => refused = true,
                Err(e) => return Err(BridgeConnectError::Socket { addr, source: e }),
            }
            let until = Instant::now() + cfg.hello_timeout;
            loop {
                match self.sock.recv(&mut self.rx) {
                    Ok(len) => {
                        let got = Datagram::decode_auth(
                            &self.rx[..len],
                            self.key.as_ref(),
                            Session::default(),
                        );
                        match got {
                            Ok(a) if a.kind == Kind::HelloAck && a.seq == nonce => return Ok(a),
                            Ok(_) => {} // an ACK of an earlier attempt, or a STATE 0 after it
                            Err(e) => {
                                if let Some(why) = self.mismatch(&e, len) {
                                    mismatch = Some(why);
                                }
                                self.count_reject(&e);
                            }
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {
                        let now = Instant::now();
                        if now >= until {
                            break;
                        }
                        wait_for(self.sock.as_fd(), until - now)
                            .map_err(|source| BridgeConnectError::Socket { addr, source })?;
                    }
                    Err(e) if e.kind() == ErrorKind::ConnectionRefused => {
                        // Nothing listens (yet): wait out the attempt, then retry.
                        refused = true;
                        std::thread::sleep(until.saturating_duration_since(Instant::now()));
                        break;
                    }
                    Err(e) if e.kind() == ErrorKind::Interrupted => {}
                    Err(e) => return Err(BridgeConnectError::Socket { addr, source: e }),
                }
            }
            warn!(robot = %addr, attempt = attempt + 1, "no HELLO_ACK from the robot yet");
        }
        if let Some(why) = mismatch {
            return Err(BridgeConnectError::Mismatch { addr, why });
        }
        Err(BridgeConnectError::NoAnswer {
            addr,
            attempts: cfg.hello_attempts,
            timeout_ms: cfg.hello_timeout.as_millis() as u64,
            refused: if refused { ", connection refused" } else { "" },
        })
    }

    /// What a datagram refused during the handshake says about the robot, if it is a
    /// disagreement of version or key rather than noise.
    fn mismatch(&self, e: &DecodeError, len: usize) -> Option<String> {
        let raw_kind = (len >= 8).then(|| u16::from_le_bytes([self.rx[6], self.rx[7]]));
        let ack = raw_kind == Some(Kind::HelloAck as u16);
        match e {
            DecodeError::BadVersion { found } => Some(format!(
                "speaks FJR protocol version {found}, this driver version {VERSION}: update \
                 the side that is behind"
            )),
            DecodeError::UnexpectedTag if ack => Some(
                "authenticates its datagrams (HMAC-SHA256), and this driver has no key: set \
                 [driver.udp] key_file to the robot's key"
                    .to_owned(),
            ),
            DecodeError::Unauthenticated if ack => Some(
                "does not authenticate its datagrams (it has no key), and this driver has one \
                 ([driver.udp] key_file): refusing an unauthenticated link"
                    .to_owned(),
            ),
            DecodeError::BadTag if ack => Some(
                "answered with a HELLO_ACK whose tag does not verify with this driver's key: \
                 the two sides have different keys"
                    .to_owned(),
            ),
            _ => None,
        }
    }

    fn count_reject(&mut self, e: &DecodeError) {
        let c = &mut self.c;
        let counter = match e.class() {
            RejectClass::Truncated => &mut c.rejected_truncated,
            RejectClass::Checksum => &mut c.rejected_checksum,
            RejectClass::NonFinite => &mut c.rejected_nonfinite,
            RejectClass::Auth => &mut c.rejected_auth,
            RejectClass::Malformed => &mut c.rejected_malformed,
        };
        *counter += 1;
        let total = *counter;
        if total <= 3 || total.is_multiple_of(1000) {
            warn!(count = total, "datagram from the robot rejected: {e}");
        }
    }

    /// Counts and logs (the first few, then every 1000th) a datagram outside the window.
    fn reject_window(&mut self, kind: Kind, seq: u64) {
        self.c.rejected_window += 1;
        let total = self.c.rejected_window;
        if total <= 3 || total.is_multiple_of(1000) {
            warn!(
                count = total,
                seq,
                last_accepted = ?self.last_seen,
                window = self.window,
                "{kind:?} from the robot rejected: its seq is outside the sequence window"
            );
        }
    }

    /// Whether `seq` is at most the window ahead of the last accepted STATE (the first STATE:
    /// below the window, as a session starts at 0).
    fn in_window(&self, seq: u64) -> bool {
        match self.last_seen {
            Some(last) => seq.saturating_sub(last) <= self.window,
            None => seq < self.window,
        }
    }

    /// Files one received datagram: `Some` if it is a STATE newer than any seen so far.
    fn classify(&mut self, len: usize) -> Result<Option<Datagram>, DriverError> {
        let d = match Datagram::decode_links_auth(
            &self.rx[..len],
            self.n,
            self.key.as_ref(),
            self.session,
        ) {
            Ok(d) => d,
            Err(e) => {
                self.count_reject(&e);
                return Ok(None);
            }
        };
        match d.kind {
            Kind::State => {}
            Kind::Bye => {
                // A BYE counts only inside the window: not behind the last accepted STATE
                // (a replayed one), not beyond the window ahead.
                let behind = self.last_seen.is_some_and(|last| d.seq < last);
                if behind || !self.in_window(d.seq) {
                    self.reject_window(d.kind, d.seq);
                    return Ok(None);
                }
                return Err(DriverError::message(format!(
                    "the robot at {} ended the session (BYE)",
                    self.addr
                )));
            }
            Kind::Hello | Kind::HelloAck | Kind::Torque => {
                self.c.rejected_unexpected += 1;
                return Ok(None);
            }
        }
        match self.last_seen {
            Some(last) if d.seq == last => {
                self.c.rejected_duplicate += 1;
                Ok(None)
            }
            Some(last) if d.seq < last => {
                self.c.rejected_stale += 1;
                let total = self.c.rejected_stale;
                if total <= 3 || total.is_multiple_of(1000) {
                    warn!(
                        count = total,
                        seq = d.seq,
                        last_accepted = last,
                        "STATE from the robot rejected: older than the last accepted one"
                    );
                }
                Ok(None)
            }
            _ if !self.in_window(d.seq) => {
                // Never moves the accepted seq: one forged huge seq must not make every
                // real STATE after it look stale.
                self.reject_window(d.kind, d.seq);
                Ok(None)
            }
            Some(last) => {
                self.c.lost_datagrams += d.seq - last - 1;
                self.last_seen = Some(d.seq);
                Ok(Some(d))
            }
            None => {
                self.last_seen = Some(d.seq);
                Ok(Some(d))
            }
        }
    }

    /// A socket error as a driver fault, keeping the OS error as its source.
    fn io_fault(&self, what: &str, e: io::Error) -> DriverError {
        let context = if e.kind() == ErrorKind::ConnectionRefused {
            format!("{what}: the robot at {} is gone", self.addr)
        } else {
            format!("{what} (robot at {})", self.addr)
        };
        DriverError::fault(context, e)
    }

    fn send_torque(&mut self, torque_nm: &[f64], fl: u16) -> Result<(), DriverError> {
        let mut d = Datagram::new(
            Kind::Torque,
            self.n as u16,
            fl,
            self.robot_seq,
            arm_ipc::monotonic_ns(),
        );
        d.payload_mut().copy_from_slice(&torque_nm[..self.n]);
        let len = d.encode_auth(&mut self.tx, self.key.as_ref(), self.session);
        match self.sock.send(&self.tx[..len]) {
            Ok(_) => {
                self.c.torques_sent += 1;
                if fl & flags::SAFE != 0 {
                    self.c.safe_sent += 1;
                }
                Ok(())
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                self.c.send_dropped += 1;
                Ok(())
            }
            Err(e) => Err(self.io_fault("sending a torque", e)),
        }
    }
}

impl Driver for UdpArm {
    fn name(&self) -> &'static str {
        "udp"
    }

    fn n_links(&self) -> usize {
        self.n
    }

    fn clock(&self) -> Clock {
        Clock::Hardware
    }

    fn read_sensors(&mut self, _k: u64, out: &mut SensorReading) -> Result<(), DriverError> {
        let until = Instant::now() + self.read_timeout;
        let mut newest: Option<Datagram> = None;
        loop {
            match self.sock.recv(&mut self.rx) {
                Ok(len) => {
                    if let Some(d) = self.classify(len)? {
                        if newest.is_some() {
                            self.c.states_skipped += 1;
                        }
                        newest = Some(d);
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    if newest.is_some() {
                        break; // the queue is drained: use the newest STATE
                    }
                    let now = Instant::now();
                    if now >= until {
                        return Err(DriverError::Timeout(self.read_timeout));
                    }
                    wait_for(self.sock.as_fd(), until - now)
                        .map_err(|e| self.io_fault("waiting for a STATE", e))?;
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io_fault("receiving a STATE", e)),
            }
        }
        let Some(d) = newest else {
            return Err(DriverError::Timeout(self.read_timeout));
        };
        let n = self.n;
        self.robot_seq = d.seq;
        self.c.states_read += 1;
        if d.has(flags::SAFE) {
            self.c.robot_safe_states += 1;
        }
        out.link_pos_rad[..n].copy_from_slice(d.state_block(0));
        out.motor_pos_rad[..n].copy_from_slice(d.state_block(1));
        out.link_vel_rad_s[..n].copy_from_slice(d.state_block(2));
        out.motor_vel_rad_s[..n].copy_from_slice(d.state_block(3));
        out.arm_time_s = d.time_ns as f64 * 1e-9;
        out.has_truth = false;
        out.f_link_nm[..n].fill(0.0);
        out.f_motor_nm[..n].fill(0.0);
        Ok(())
    }

    fn write_torques(&mut self, _k: u64, torque_nm: &[f64]) -> Result<(), DriverError> {
        let fl = if self.safe_zero {
            flags::SAFE
        } else {
            flags::NONE
        };
        self.send_torque(torque_nm, fl)
    }

    fn enter_safe_state(&mut self, action: SafeAction) -> Result<(), DriverError> {
        match action {
            SafeAction::ZeroTorque => {
                // Tell the robot now, not at the end of the tick.
                self.safe_zero = true;
                let zeros = [0.0; arm_driver::MAX_LINKS];
                self.send_torque(&zeros[..self.n], flags::SAFE)
            }
            // Holding the last torque is what the SDK writes every tick; nothing to send.
            SafeAction::HoldLast => Ok(()),
        }
    }

    fn leave_safe_state(&mut self) -> Result<(), DriverError> {
        self.safe_zero = false;
        Ok(())
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        let c = &self.c;
        vec![
            ("states_read", c.states_read),
            ("states_skipped", c.states_skipped),
            ("lost_datagrams", c.lost_datagrams),
            ("rejected_malformed", c.rejected_malformed),
            ("rejected_truncated", c.rejected_truncated),
            ("rejected_checksum", c.rejected_checksum),
            ("rejected_nonfinite", c.rejected_nonfinite),
            ("rejected_duplicate", c.rejected_duplicate),
            ("rejected_stale", c.rejected_stale),
            ("rejected_unexpected", c.rejected_unexpected),
            ("rejected_window", c.rejected_window),
            ("rejected_auth", c.rejected_auth),
            ("robot_safe_states", c.robot_safe_states),
            ("torques_sent", c.torques_sent),
            ("safe_sent", c.safe_sent),
            ("send_dropped", c.send_dropped),
            ("hello_attempts", c.hello_attempts),
        ]
    }

    fn shutdown(&mut self) -> Result<(), DriverError> {
        let d = Datagram::new(Kind::Bye, self.n as u16, flags::NONE, self.robot_seq, 0);
        let len = d.encode_auth(&mut self.tx, self.key.as_ref(), self.session);
        match self.sock.send(&self.tx[..len]) {
            Ok(_) => Ok(()),
            // The robot is already gone: nothing to release.
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(self.io_fault("sending BYE", e)),
        }
    }
}
