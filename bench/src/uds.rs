//! The same three-process ring over Unix domain sockets (stream sockets, blocking reads):
//! A → B 944 bytes, B → C 1088 bytes, C → A 336 bytes (the sizes of `SensorSample`,
//! `StateEstimate`, `TorqueCommand`), paced by A like the plant. Each message starts with
//! the stamps the iceoryx2 ring carries; the rest of the buffer is copied along as payload.
//!
//! Each stage listens on `<dir>/<role>.sock`, connects to the next stage's socket and accepts
//! the previous one's connection. (Datagram sockets cannot form a ring: a connected datagram
//! socket only accepts datagrams from its own peer, and unconnected ones look the path up on
//! every send.)

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_service::{monotonic_ns, LatencyRecorder};
use shared_types::{SensorSample, StateEstimate, TorqueCommand};

use crate::meter::Meter;
use crate::pace::Pacer;
use crate::ring::Stage;
use crate::role::{pin, write_json, RoleResult};

/// `seq` of the start-up handshake message.
const HELLO: u64 = u64::MAX - 1;
/// `seq` of the stop message.
const STOP: u64 = u64::MAX;

/// Word offsets of the stamps in a message (little-endian u64s).
mod word {
    pub const SEQ: usize = 0;
    pub const T_SENSOR_PUB: usize = 1;
    pub const T_EST_RX: usize = 2;
    pub const T_EST_PUB: usize = 3;
    pub const T_CTL_RX: usize = 4;
    pub const T_CTL_PUB: usize = 5;
}

fn get(buf: &[u8], w: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[8 * w..8 * w + 8]);
    u64::from_le_bytes(b)
}

fn put(buf: &mut [u8], w: usize, v: u64) {
    buf[8 * w..8 * w + 8].copy_from_slice(&v.to_le_bytes());
}

/// Arguments of `arm-bench uds-stage`.
#[derive(Debug, Clone, clap::Args)]
pub struct UdsArgs {
    /// Role: a (head), b or c.
    #[arg(long, value_enum)]
    pub role: Stage,
    /// Folder holding the sockets a.sock, b.sock, c.sock.
    #[arg(long)]
    pub dir: PathBuf,
    /// Pin to this core.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of the loop (0 = ordinary scheduling), as the services take it.
    #[arg(long, default_value_t = 0)]
    pub rt_priority: u8,
    /// Head: tick rate [Hz]; 0 = back to back.
    #[arg(long, default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Head: cycles to run.
    #[arg(long, default_value_t = 1000)]
    pub cycles: u64,
    /// Head: stop after this many seconds even if not all cycles ran (0 = no limit).
    #[arg(long, default_value_t = 0.0)]
    pub max_s: f64,
    /// Where to write this process's result (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

fn sock(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.sock"))
}

/// The two connections of a stage: to the next stage (`tx`) and from the previous (`rx`).
struct Link {
    tx: UnixStream,
    rx: Framed,
}

/// Listens on `me`, connects to `next` (retrying until it exists, ≤ 30 s), then accepts
/// the previous stage's connection.
fn open(dir: &Path, me: &str, next: &str, in_len: usize) -> Result<Link> {
    let path = sock(dir, me);
    let _ = std::fs::remove_file(&path);
    let listener =
        UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
    let t0 = Instant::now();
    let tx = loop {
        match UnixStream::connect(sock(dir, next)) {
            Ok(s) => break s,
            Err(_) if t0.elapsed() < Duration::from_secs(30) => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => return Err(e).context(format!("connecting to {next}.sock")),
        }
    };
    let (rx, _) = listener.accept().context("accepting the previous stage")?;
    Ok(Link {
        tx,
        rx: Framed {
            s: rx,
            buf: vec![0u8; in_len],
            filled: 0,
        },
    })
}

/// Fixed-size messages read from a stream, keeping a partial message across timeouts.
struct Framed {
    s: UnixStream,
    buf: Vec<u8>,
    filled: usize,
}

/// What a read produced.
enum Got {
    /// A whole message is in `buf`.
    Msg,
    /// The timeout passed first.
    Timeout,
    /// The peer closed the connection.
    Eof,
}

impl Framed {
    /// Reads until a whole message is in, the timeout passes, or the peer closes.
    fn read(&mut self, timeout: Duration) -> Result<Got> {
        if timeout.is_zero() {
            return Ok(Got::Timeout);
        }
        self.s.set_read_timeout(Some(timeout))?;
        while self.filled < self.buf.len() {
            match self.s.read(&mut self.buf[self.filled..]) {
                Ok(0) => return Ok(Got::Eof),
                Ok(n) => self.filled += n,
                Err(e) if is_timeout(&e) => return Ok(Got::Timeout),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e).context("reading from the previous stage"),
            }
        }
        self.filled = 0;
        Ok(Got::Msg)
    }
}

/// Runs one UDS stage and writes its result.
pub fn run_uds(args: &UdsArgs) -> Result<()> {
    pin(args.cpu)?;
    arm_service::set_realtime_priority(Some(args.rt_priority));
    let result = match args.role {
        Stage::A => head(args)?,
        Stage::B => forward(
            args,
            "b",
            "c",
            size_of::<StateEstimate>(),
            size_of::<SensorSample>(),
            |inb, out, t_rx| {
                put(out, word::T_SENSOR_PUB, get(inb, word::T_SENSOR_PUB));
                put(out, word::T_EST_RX, t_rx);
                put(out, word::T_EST_PUB, monotonic_ns());
            },
        )?,
        Stage::C => forward(
            args,
            "c",
            "a",
            size_of::<TorqueCommand>(),
            size_of::<StateEstimate>(),
            |inb, out, t_rx| {
                for w in [word::T_SENSOR_PUB, word::T_EST_RX, word::T_EST_PUB] {
                    put(out, w, get(inb, w));
                }
                put(out, word::T_CTL_RX, t_rx);
                put(out, word::T_CTL_PUB, monotonic_ns());
            },
        )?,
        Stage::Pong => bail!("the UDS ring has roles a, b and c only"),
    };
    write_json(&args.result, &result)
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

fn head(args: &UdsArgs) -> Result<RoleResult> {
    let mut link = open(&args.dir, "a", "b", size_of::<TorqueCommand>())?;
    let mut out = vec![0u8; size_of::<SensorSample>()];
    // Handshake: a hello must come back around the ring before the clock starts.
    put(&mut out, word::SEQ, HELLO);
    link.tx.write_all(&out).context("UDS handshake")?;
    let t0 = Instant::now();
    loop {
        match link.rx.read(Duration::from_millis(200))? {
            Got::Msg if get(&link.rx.buf, word::SEQ) == HELLO => break,
            Got::Eof => bail!("UDS ring closed during the handshake"),
            _ if t0.elapsed() > Duration::from_secs(30) => {
                bail!("UDS ring did not close within 30 s")
            }
            _ => {}
        }
    }
    let mut lat: Vec<LatencyRecorder> = (0..4)
        .map(|_| LatencyRecorder::new())
        .collect::<Result<_, _>>()?;
    let mut pacer = Pacer::new(args.rate_hz);
    let (mut misses, mut late, mut done, mut after) = (0u64, 0u64, 0u64, 0u64);
    let mut stop_reason = "all cycles ran".to_owned();
    let meter = Meter::start();
    let t_clock = Instant::now();
    'cycles: for k in 0..args.cycles {
        if args.max_s > 0.0 && t_clock.elapsed().as_secs_f64() > args.max_s {
            stop_reason = format!("time limit {} s", args.max_s);
            break;
        }
        let t_pub = monotonic_ns();
        put(&mut out, word::SEQ, k);
        put(&mut out, word::T_SENSOR_PUB, t_pub);
        link.tx.write_all(&out).context("sending to b")?;
        let until = pacer
            .deadline(k)
            .unwrap_or_else(|| Instant::now() + Duration::from_secs(5));
        let mut answered = false;
        loop {
            let now = Instant::now();
            if now >= until {
                break;
            }
            match link.rx.read(until - now)? {
                Got::Msg => {
                    let t_rx = monotonic_ns();
                    let inb = &link.rx.buf;
                    let seq = get(inb, word::SEQ);
                    if seq == k {
                        let l = [
                            get(inb, word::T_EST_RX).saturating_sub(get(inb, word::T_SENSOR_PUB)),
                            get(inb, word::T_CTL_RX).saturating_sub(get(inb, word::T_EST_PUB)),
                            t_rx.saturating_sub(get(inb, word::T_CTL_PUB)),
                            t_rx.saturating_sub(get(inb, word::T_SENSOR_PUB)),
                        ];
                        for (r, v) in lat.iter_mut().zip(l) {
                            r.record(v);
                        }
                        answered = true;
                        if pacer.deadline(k).is_some_and(|d| Instant::now() > d) {
                            after += 1;
                        }
                        break;
                    } else if seq < k {
                        late += 1;
                    }
                }
                Got::Timeout => {}
                Got::Eof => {
                    stop_reason = "ring closed".into();
                    break 'cycles;
                }
            }
        }
        if !answered {
            if pacer.deadline(k).is_some() {
                misses += 1;
            } else {
                stop_reason = format!("no answer to message {k} within 5 s");
                break;
            }
        }
        done = k + 1;
        pacer.end_cycle(k);
    }
    let cost = meter.finish(done);
    put(&mut out, word::SEQ, STOP);
    let _ = link.tx.write_all(&out);
    let mut hops = BTreeMap::new();
    for (i, name) in [
        "plant_to_estimator",
        "estimator_to_controller",
        "controller_to_plant",
    ]
    .into_iter()
    .enumerate()
    {
        hops.insert(name.to_owned(), lat[i].summary().into());
    }
    Ok(RoleResult {
        role: "a".into(),
        cycles: done,
        loop_ns: Some(lat[3].summary().into()),
        hops,
        deadline_misses: misses,
        overruns: pacer.overruns,
        late,
        after_deadline: after,
        corrupt: 0,
        cost,
        stop_reason,
    })
}

fn forward(
    args: &UdsArgs,
    me: &str,
    next: &str,
    out_len: usize,
    in_len: usize,
    fill: impl Fn(&[u8], &mut [u8], u64),
) -> Result<RoleResult> {
    let mut link = open(&args.dir, me, next, in_len)?;
    let mut out = vec![0u8; out_len];
    let t_start = Instant::now();
    let mut last = Instant::now();
    let mut meter: Option<Meter> = None;
    let mut cycles = 0u64;
    let stop_reason;
    loop {
        match link.rx.read(Duration::from_millis(100))? {
            Got::Msg => {
                let t_rx = monotonic_ns();
                last = Instant::now();
                let inb = &link.rx.buf;
                let seq = get(inb, word::SEQ);
                if seq == HELLO || seq == STOP {
                    put(&mut out, word::SEQ, seq);
                    let _ = link.tx.write_all(&out);
                    if seq == STOP {
                        stop_reason = "head finished".to_owned();
                        break;
                    }
                    continue;
                }
                if meter.is_none() {
                    meter = Some(Meter::start());
                }
                // Forward the payload bytes (as a stage copying its input would), then stamp.
                let n = inb.len().min(out.len());
                out[..n].copy_from_slice(&inb[..n]);
                fill(inb, &mut out, t_rx);
                link.tx
                    .write_all(&out)
                    .with_context(|| format!("sending to {next}"))?;
                cycles += 1;
            }
            Got::Timeout => {
                if meter.is_some() && last.elapsed() > Duration::from_secs(3) {
                    stop_reason = "upstream silent for 3 s".to_owned();
                    break;
                }
                if meter.is_none() && t_start.elapsed() > Duration::from_secs(60) {
                    bail!("no message within 60 s");
                }
            }
            Got::Eof => {
                stop_reason = "upstream closed".to_owned();
                break;
            }
        }
    }
    let cost = meter.unwrap_or_else(Meter::start).finish(cycles);
    Ok(RoleResult {
        role: me.to_owned(),
        cycles,
        cost,
        stop_reason,
        ..RoleResult::default()
    })
}
