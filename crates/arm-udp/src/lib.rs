//! `arm-udp`: the library part of the UDP link to a robot controller. The driver
//! `arm-driver-udp` (services/) bridges the arm's wire contract (iceoryx2, `shared-types`)
//! to a robot controller over UDP, speaking the small FJR1 datagram protocol of
//! [`protocol`] (positions out, torques in, sequence numbers in a window, a CRC-32, an
//! optional HMAC-SHA256 tag; byte table in `docs/udp-protocol.md`). `arm-robot-emu`
//! (tools/) emulates such a robot controller on loopback for tests, simulating the
//! scenario's actual arm.
//!
//! - [`protocol`]: encode/decode into fixed stack buffers, typed [`protocol::DecodeError`]s;
//! - [`emulator::RobotEmulator`]: the robot side (its own clock, watchdog, SAFE, faults);
//! - [`link`]: the `[driver.udp]` section (shared key, sequence window);
//! - [`net`]: precise waits on sockets (`ppoll`).
//!
//! Estimator and controller do not change: the launcher runs `arm-driver-udp` in place of
//! `arm-driver-sim`. Its bridge (`UdpArm`, the driver SDK's `Driver`) lives in that binary.
//!
//! ```
//! use arm_udp::protocol::{flags, Datagram, DecodeError, Kind, MAX_DATAGRAM};
//!
//! # fn main() -> Result<(), DecodeError> {
//! // A robot's STATE for 2 links: q_L, q_a, dq_L, dq_a.
//! let mut s = Datagram::new(Kind::State, 2, flags::NONE, 7, 7_000_000);
//! s.payload_mut().copy_from_slice(&[0.1, 0.2, 0.3, 0.6, 0.0, 0.0, 0.0, 0.0]);
//! let mut buf = [0u8; MAX_DATAGRAM];
//! let len = s.encode(&mut buf);
//! let got = Datagram::decode_links(&buf[..len], 2)?;
//! assert_eq!(got.state_block(1), &[0.3, 0.6]); // motor positions
//! // A truncated copy is refused with a typed error.
//! assert!(matches!(
//!     Datagram::decode(&buf[..len - 3]),
//!     Err(DecodeError::Truncated { .. })
//! ));
//! # Ok(())
//! # }
//! ```

#![forbid(unsafe_code)]

pub mod emulator;
pub mod link;
pub mod net;
pub mod protocol;
