//! The wire: ethercrab's MainDevice, driven on the calling thread over our raw socket.
//!
//! ethercrab's futures only queue frames and wait for their replies; something else must put
//! the frames on the wire and hand the replies back (its own `tx_rx_task` does that on an
//! executor's thread). Here the driver's loop thread does it itself ([`Bus::run`]): it polls
//! the future, sends every frame the future queued, waits on the socket for the reply with
//! the caller's deadline, hands it to ethercrab and polls again. A process-data exchange is
//! then one `send` and one `ppoll` + `recv` on the loop's own thread: no second thread to
//! wake, no executor.

use std::future::Future;
use std::io;
use std::pin::pin;
use std::task::{Context, Poll, Waker};
use std::time::{Duration, Instant};

use arm_rawsock::{RawSocket, ETHERTYPE_ETHERCAT};
use ethercrab::{MainDevice, MainDeviceConfig, PduRx, PduStorage, PduTx, Timeouts};

/// Frames in flight at once (ethercrab's PDU storage; a power of two).
const MAX_FRAMES: usize = 16;
/// Largest PDU payload (a full Ethernet frame's worth).
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

/// ethercrab's frame storage lives for the process (its MainDevice borrows it for `'static`).
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// Why an exchange on the bus failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The interface is down (no carrier, or taken down): frames cannot leave.
    #[error("the network interface {interface} is down: {source}")]
    LinkDown {
        /// The interface.
        interface: String,
        /// What `send` said.
        source: io::Error,
    },
    /// The frame (or a reply to it) did not come back in time.
    #[error("no reply within {waited:?}")]
    Timeout {
        /// How long the exchange waited.
        waited: Duration,
    },
    /// The socket failed otherwise.
    #[error("raw socket on {interface}: {source}")]
    Io {
        /// The interface.
        interface: String,
        /// The OS error.
        source: io::Error,
    },
}

/// The MainDevice and its wire.
pub struct Bus {
    sock: RawSocket,
    tx: PduTx<'static>,
    rx: PduRx<'static>,
    /// The MainDevice (leaked once per process: ethercrab's groups borrow it for `'static`).
    pub md: &'static MainDevice<'static>,
    buf: Vec<u8>,
    /// Longest single wait on the socket, so ethercrab's own timers (state-change polls)
    /// are looked at while nothing comes back.
    max_wait: Duration,
    /// Frames sent.
    pub frames_sent: u64,
    /// Frames received (replies and anything else of EtherCAT's ethertype).
    pub frames_received: u64,
    /// Received frames ethercrab did not take (late replies of abandoned exchanges, others').
    pub frames_stray: u64,
}

impl Bus {
    /// Opens the raw socket on `interface` and creates the MainDevice.
    pub fn open(interface: &str, timeouts: Timeouts) -> anyhow::Result<Self> {
        let sock = RawSocket::open(interface, ETHERTYPE_ETHERCAT)?;
        let (tx, rx, pdu_loop) = PDU_STORAGE.try_split().map_err(|()| {
            anyhow::anyhow!("the EtherCAT frame storage is split once per process")
        })?;
        let md: &'static MainDevice<'static> = Box::leak(Box::new(MainDevice::new(
            pdu_loop,
            timeouts,
            MainDeviceConfig::default(),
        )));
        Ok(Self {
            sock,
            tx,
            rx,
            md,
            buf: vec![0u8; 2048],
            max_wait: Duration::from_millis(1),
            frames_sent: 0,
            frames_received: 0,
            frames_stray: 0,
        })
    }

    /// The interface's name.
    pub fn interface(&self) -> &str {
        self.sock.interface()
    }

    /// Drives `fut` to completion within `limit`: sends what it queues, hands it what comes
    /// back. Dropping the future on a timeout releases its frames (ethercrab's own rule).
    pub fn run<F: Future>(&mut self, fut: F, limit: Duration) -> Result<F::Output, BusError> {
        let mut fut = pin!(fut);
        let mut cx = Context::from_waker(Waker::noop());
        let start = Instant::now();
        let deadline = start + limit;
        loop {
            if let Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
                return Ok(v);
            }
            self.flush()?;
            let now = Instant::now();
            if now >= deadline {
                return Err(BusError::Timeout {
                    waited: now - start,
                });
            }
            let wait = (deadline - now).min(self.max_wait);
            match self.sock.recv(&mut self.buf, wait) {
                Ok(Some(len)) => self.hand_over(len),
                Ok(None) => {}
                Err(source) => {
                    return Err(BusError::Io {
                        interface: self.sock.interface().to_owned(),
                        source,
                    })
                }
            }
        }
    }

    fn hand_over(&mut self, len: usize) {
        self.frames_received += 1;
        if self.rx.receive_frame(&self.buf[..len]).is_err() {
            self.frames_stray += 1;
        }
    }

    /// Sends every frame ethercrab has queued.
    fn flush(&mut self) -> Result<(), BusError> {
        let Self {
            sock,
            tx,
            frames_sent,
            ..
        } = self;
        while let Some(frame) = tx.next_sendable_frame() {
            let mut failed = None;
            let sent = frame.send_blocking(|bytes| match sock.send(bytes) {
                Ok(()) => Ok(bytes.len()),
                Err(e) => {
                    failed = Some(e);
                    Err(ethercrab::error::Error::SendFrame)
                }
            });
            if let Some(source) = failed {
                let interface = sock.interface().to_owned();
                return Err(match source.raw_os_error() {
                    Some(errno) if is_link_down(errno) => BusError::LinkDown { interface, source },
                    _ => BusError::Io { interface, source },
                });
            }
            if sent.is_ok() {
                *frames_sent += 1;
            }
        }
        Ok(())
    }
}

/// ENETDOWN (100) and ENXIO (6): what `send` on a packet socket says when its interface is
/// down or gone.
fn is_link_down(errno: i32) -> bool {
    errno == 100 || errno == 6
}
