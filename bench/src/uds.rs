//! The same three-process ring over Unix domain sockets (stream sockets, blocking reads):
//! A → B 944 bytes, B → C 1088 bytes, C → A 336 bytes (the sizes of `SensorSample`,
//! `StateEstimate`, `TorqueCommand`), paced by A like the plant. Each message starts with
//! the stamps the iceoryx2 ring carries; the rest of the buffer is copied along as payload.
//!
//! Each stage listens on `<dir>/<role>.sock`, connects to the next stage's socket and accepts
//! the previous one's connection. (Datagram sockets cannot form a ring: a connected datagram
//! socket only accepts datagrams from its own peer, and unconnected ones look the path up on
//! every send.)

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use arm_ipc::monotonic_ns;
use shared_types::{SensorSample, StateEstimate, TorqueCommand};

use crate::relay::{
    run_forward, run_head, Answer, Forward, Got, Head, HeadArgs, Inbound, SeatArgs, RING_HOPS,
};
use crate::ring::Stage;
use crate::role::write_json;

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
    #[command(flatten)]
    pub seat: SeatArgs,
    #[command(flatten)]
    pub head: HeadArgs,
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
enum Frame {
    /// A whole message is in `buf`.
    Msg,
    /// The timeout passed first.
    Timeout,
    /// The peer closed the connection.
    Eof,
}

impl Framed {
    /// Reads until a whole message is in, the timeout passes, or the peer closes.
    fn read(&mut self, timeout: Duration) -> Result<Frame> {
        if timeout.is_zero() {
            return Ok(Frame::Timeout);
        }
        self.s.set_read_timeout(Some(timeout))?;
        while self.filled < self.buf.len() {
            match self.s.read(&mut self.buf[self.filled..]) {
                Ok(0) => return Ok(Frame::Eof),
                Ok(n) => self.filled += n,
                Err(e) if is_timeout(&e) => return Ok(Frame::Timeout),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e).context("reading from the previous stage"),
            }
        }
        self.filled = 0;
        Ok(Frame::Msg)
    }
}

/// Runs one UDS stage and writes its result.
pub fn run_uds(args: &UdsArgs) -> Result<()> {
    args.seat.take()?;
    let result = match args.role {
        Stage::A => run_head(&mut UdsHead::open(args)?, &args.head, RING_HOPS)?,
        Stage::B => run_forward(
            &mut UdsStage::open(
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
            "b",
        )?,
        Stage::C => run_forward(
            &mut UdsStage::open(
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
            "c",
        )?,
        Stage::Pong => bail!("the UDS ring has roles a, b and c only"),
    };
    write_json(&args.result, &result)
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

/// The head's sockets and its outgoing message.
struct UdsHead {
    link: Link,
    out: Vec<u8>,
}

impl UdsHead {
    /// Opens the ring and sends a hello around it before the clock starts.
    fn open(args: &UdsArgs) -> Result<Self> {
        let mut link = open(&args.dir, "a", "b", size_of::<TorqueCommand>())?;
        let mut out = vec![0u8; size_of::<SensorSample>()];
        put(&mut out, word::SEQ, HELLO);
        link.tx.write_all(&out).context("UDS handshake")?;
        let t0 = Instant::now();
        loop {
            match link.rx.read(Duration::from_millis(200))? {
                Frame::Msg if get(&link.rx.buf, word::SEQ) == HELLO => break,
                Frame::Eof => bail!("UDS ring closed during the handshake"),
                _ if t0.elapsed() > Duration::from_secs(30) => {
                    bail!("UDS ring did not close within 30 s")
                }
                _ => {}
            }
        }
        Ok(Self { link, out })
    }
}

impl Head for UdsHead {
    fn publish(&mut self, k: u64) -> Result<()> {
        let t_pub = monotonic_ns();
        put(&mut self.out, word::SEQ, k);
        put(&mut self.out, word::T_SENSOR_PUB, t_pub);
        self.link.tx.write_all(&self.out).context("sending to b")
    }

    fn answer(&mut self, until: Instant) -> Result<Got<Answer>> {
        match self
            .link
            .rx
            .read(until.saturating_duration_since(Instant::now()))?
        {
            Frame::Msg => {
                let t_rx = monotonic_ns();
                let inb = &self.link.rx.buf;
                Ok(Got::Msg(Answer {
                    seq: get(inb, word::SEQ),
                    lat: [
                        get(inb, word::T_EST_RX).saturating_sub(get(inb, word::T_SENSOR_PUB)),
                        get(inb, word::T_CTL_RX).saturating_sub(get(inb, word::T_EST_PUB)),
                        t_rx.saturating_sub(get(inb, word::T_CTL_PUB)),
                        t_rx.saturating_sub(get(inb, word::T_SENSOR_PUB)),
                    ],
                    intact: true,
                }))
            }
            Frame::Timeout => Ok(Got::Timeout),
            Frame::Eof => Ok(Got::End("ring closed")),
        }
    }

    fn stop(&mut self, _done: u64) {
        put(&mut self.out, word::SEQ, STOP);
        let _ = self.link.tx.write_all(&self.out);
    }
}

/// A forwarding stage's sockets: each message is copied into `out` (as a stage copying its
/// input would), stamped by `fill` and sent on.
struct UdsStage<F> {
    link: Link,
    out: Vec<u8>,
    next: &'static str,
    fill: F,
}

impl<F: Fn(&[u8], &mut [u8], u64)> UdsStage<F> {
    fn open(
        args: &UdsArgs,
        me: &str,
        next: &'static str,
        out_len: usize,
        in_len: usize,
        fill: F,
    ) -> Result<Self> {
        Ok(Self {
            link: open(&args.dir, me, next, in_len)?,
            out: vec![0u8; out_len],
            next,
            fill,
        })
    }
}

impl<F: Fn(&[u8], &mut [u8], u64)> Forward for UdsStage<F> {
    fn recv(&mut self, timeout: Duration) -> Result<Got<Inbound>> {
        Ok(match self.link.rx.read(timeout)? {
            Frame::Msg => {
                let t_rx = monotonic_ns();
                match get(&self.link.rx.buf, word::SEQ) {
                    HELLO => Got::Msg(Inbound::Hello),
                    STOP => Got::Msg(Inbound::Stop),
                    _ => Got::Msg(Inbound::Data(t_rx)),
                }
            }
            Frame::Timeout => Got::Timeout,
            Frame::Eof => Got::End("upstream closed"),
        })
    }

    fn pass_on(&mut self) -> Result<()> {
        put(&mut self.out, word::SEQ, get(&self.link.rx.buf, word::SEQ));
        // Best effort: the next stage also ends when its upstream closes.
        let _ = self.link.tx.write_all(&self.out);
        Ok(())
    }

    fn forward(&mut self, t_rx: u64) -> Result<()> {
        let inb = &self.link.rx.buf;
        let n = inb.len().min(self.out.len());
        self.out[..n].copy_from_slice(&inb[..n]);
        (self.fill)(inb, &mut self.out, t_rx);
        let next = self.next;
        self.link
            .tx
            .write_all(&self.out)
            .with_context(|| format!("sending to {next}"))
    }
}
