//! A raw Ethernet socket (`AF_PACKET`, `SOCK_RAW`) bound to one interface and one ethertype:
//! what the EtherCAT driver sends its frames on and the emulated drives answer on.
//!
//! Written here rather than taken from a crate because the loop needs a receive timeout in
//! microseconds: `pnet_datalink` rounds its timeouts down to whole milliseconds (a 500 µs
//! frame timeout becomes a busy poll), and `nix` has no safe constructor for the link-layer
//! address `bind` needs. The `unsafe` is the socket's creation, `bind` and one `setsockopt`;
//! sending, receiving and waiting are `nix`'s safe calls.
//!
//! The socket ignores its own outgoing frames (`PACKET_IGNORE_OUTGOING`), so a receive sees
//! only what came in on the wire.

use std::io;
use std::os::fd::{AsFd, AsRawFd, BorrowedFd, FromRawFd, OwnedFd};
use std::time::Duration;

use nix::poll::{PollFd, PollFlags};
use nix::sys::socket::MsgFlags;

/// EtherCAT's ethertype.
pub const ETHERTYPE_ETHERCAT: u16 = 0x88A4;

/// `PACKET_IGNORE_OUTGOING` (linux/if_packet.h; Linux 4.20+), not in every libc version.
const PACKET_IGNORE_OUTGOING: libc::c_int = 23;

/// Why the socket could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum RawSocketError {
    /// No interface of that name.
    #[error("no network interface {0:?}")]
    NoInterface(String),
    /// The process lacks `CAP_NET_RAW` (run as root, or `setcap cap_net_raw+ep` the binary).
    #[error("opening a raw socket needs CAP_NET_RAW (run as root or `sudo setcap cap_net_raw+ep <binary>`)")]
    Permission,
    /// Anything else the kernel said.
    #[error("{what}: {source}")]
    Io {
        /// The call that failed.
        what: &'static str,
        /// The OS error.
        #[source]
        source: io::Error,
    },
}

/// A raw socket on one interface, for one ethertype.
#[derive(Debug)]
pub struct RawSocket {
    fd: OwnedFd,
    ifindex: u32,
    name: String,
}

fn os(what: &'static str) -> RawSocketError {
    RawSocketError::Io {
        what,
        source: io::Error::last_os_error(),
    }
}

impl RawSocket {
    /// Opens a socket on `interface` that sends and receives frames of `ethertype`.
    pub fn open(interface: &str, ethertype: u16) -> Result<Self, RawSocketError> {
        let ifindex = nix::net::if_::if_nametoindex(interface)
            .map_err(|_| RawSocketError::NoInterface(interface.to_owned()))?;
        let proto = ethertype.to_be();
        // SAFETY: plain socket(2) call with constant arguments; the result is checked.
        let raw = unsafe {
            libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW | libc::SOCK_CLOEXEC,
                libc::c_int::from(proto),
            )
        };
        if raw < 0 {
            let e = io::Error::last_os_error();
            return Err(match e.raw_os_error() {
                Some(libc::EPERM) | Some(libc::EACCES) => RawSocketError::Permission,
                _ => RawSocketError::Io {
                    what: "socket(AF_PACKET)",
                    source: e,
                },
            });
        }
        // SAFETY: `raw` is a fresh descriptor this function owns from here on.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        // SAFETY: sockaddr_ll is plain data; all-zero is a valid value before we fill it.
        let mut addr: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = proto;
        addr.sll_ifindex = ifindex as i32;
        // SAFETY: `addr` is a valid sockaddr_ll and the length passed is its size.
        let r = unsafe {
            libc::bind(
                fd.as_raw_fd(),
                (&addr as *const libc::sockaddr_ll).cast(),
                std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(os("bind(AF_PACKET)"));
        }
        let one: libc::c_int = 1;
        // SAFETY: the option value is a c_int that lives across the call.
        let r = unsafe {
            libc::setsockopt(
                fd.as_raw_fd(),
                libc::SOL_PACKET,
                PACKET_IGNORE_OUTGOING,
                (&one as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(os("setsockopt(PACKET_IGNORE_OUTGOING)"));
        }
        Ok(Self {
            fd,
            ifindex,
            name: interface.to_owned(),
        })
    }

    /// The interface's name.
    pub fn interface(&self) -> &str {
        &self.name
    }

    /// The interface's index.
    pub fn ifindex(&self) -> u32 {
        self.ifindex
    }

    /// Sends one whole frame (Ethernet header included).
    pub fn send(&self, frame: &[u8]) -> io::Result<()> {
        let n = nix::sys::socket::send(self.fd.as_raw_fd(), frame, MsgFlags::empty())?;
        if n != frame.len() {
            return Err(io::Error::other(format!(
                "sent {n} of {} bytes",
                frame.len()
            )));
        }
        Ok(())
    }

    /// Waits up to `timeout` for a frame and receives it into `buf`: `Ok(Some(len))`, or
    /// `Ok(None)` when the timeout passed first. A frame longer than `buf` is truncated.
    pub fn recv(&self, buf: &mut [u8], timeout: Duration) -> io::Result<Option<usize>> {
        if !self.wait_readable(timeout)? {
            return Ok(None);
        }
        match nix::sys::socket::recv(self.fd.as_raw_fd(), buf, MsgFlags::MSG_DONTWAIT) {
            Ok(n) => Ok(Some(n)),
            Err(nix::errno::Errno::EAGAIN) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// Receives a frame that is already there, without waiting.
    pub fn try_recv(&self, buf: &mut [u8]) -> io::Result<Option<usize>> {
        match nix::sys::socket::recv(self.fd.as_raw_fd(), buf, MsgFlags::MSG_DONTWAIT) {
            Ok(n) => Ok(Some(n)),
            Err(nix::errno::Errno::EAGAIN) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// Waits until a frame is there or `timeout` passed (`ppoll`, nanosecond timeout).
    pub fn wait_readable(&self, timeout: Duration) -> io::Result<bool> {
        let mut fds = [PollFd::new(self.fd.as_fd(), PollFlags::POLLIN)];
        let ts = nix::sys::time::TimeSpec::from_duration(timeout);
        loop {
            match nix::poll::ppoll(&mut fds, Some(ts), None) {
                Ok(0) => return Ok(false),
                Ok(_) => return Ok(true),
                Err(nix::errno::Errno::EINTR) => continue,
                Err(e) => return Err(e.into()),
            }
        }
    }
}

impl AsFd for RawSocket {
    fn as_fd(&self) -> BorrowedFd<'_> {
        self.fd.as_fd()
    }
}
