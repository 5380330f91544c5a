//! Waiting on sockets with a precise timeout.
//!
//! `UdpSocket::set_read_timeout` is `SO_RCVTIMEO`, which the kernel rounds to its timer tick
//! (1-4 ms): too coarse to hold a 1 kHz deadline. Both binaries therefore keep their sockets
//! non-blocking and wait in `ppoll(2)` (hrtimer precision) for readiness or the deadline.

use std::io;
use std::os::fd::BorrowedFd;
use std::time::{Duration, Instant};

use nix::errno::Errno;
use nix::poll::{ppoll, PollFd, PollFlags};
use nix::sys::time::TimeSpec;

/// Which of the polled descriptors became readable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Ready {
    /// The first descriptor (the socket).
    pub first: bool,
    /// The second descriptor, if one was given (e.g. a signalfd).
    pub second: bool,
}

/// Waits until `first` (or `second`) is readable, `until` passes (`None`: no limit), or a
/// signal interrupts the wait (then nothing is ready). Does not allocate.
pub fn wait_readable(
    first: BorrowedFd<'_>,
    second: Option<BorrowedFd<'_>>,
    until: Option<Instant>,
) -> io::Result<Ready> {
    let timeout =
        until.map(|u| TimeSpec::from_duration(u.saturating_duration_since(Instant::now())));
    let ev = PollFlags::POLLIN;
    let mut fds = [
        PollFd::new(first, ev),
        PollFd::new(second.unwrap_or(first), ev),
    ];
    let count = if second.is_some() { 2 } else { 1 };
    match ppoll(&mut fds[..count], timeout, None) {
        Ok(0) | Err(Errno::EINTR) => Ok(Ready::default()),
        Ok(_) => {
            let hit = |f: &PollFd<'_>| {
                f.revents()
                    .is_some_and(|r| r.intersects(PollFlags::POLLIN | PollFlags::POLLERR))
            };
            Ok(Ready {
                first: hit(&fds[0]),
                second: count == 2 && hit(&fds[1]),
            })
        }
        Err(e) => Err(io::Error::from(e)),
    }
}

/// `wait_readable` on one descriptor for at most `timeout`.
pub fn wait_for(fd: BorrowedFd<'_>, timeout: Duration) -> io::Result<bool> {
    Ok(wait_readable(fd, None, Some(Instant::now() + timeout))?.first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::UdpSocket;
    use std::os::fd::AsFd;

    #[test]
    fn times_out_without_data_and_wakes_on_a_datagram() {
        let a = UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = UdpSocket::bind("127.0.0.1:0").unwrap();
        let t = Instant::now();
        assert!(!wait_for(a.as_fd(), Duration::from_millis(5)).unwrap());
        assert!(t.elapsed() >= Duration::from_millis(5));
        b.send_to(b"x", a.local_addr().unwrap()).unwrap();
        assert!(wait_for(a.as_fd(), Duration::from_secs(5)).unwrap());
        let r = wait_readable(b.as_fd(), Some(a.as_fd()), Some(Instant::now())).unwrap();
        assert_eq!(
            r,
            Ready {
                first: false,
                second: true
            }
        );
    }
}
