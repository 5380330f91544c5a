//! The FJR1 datagram protocol between the bridge (`arm-driver-udp`) and a robot controller
//! (`arm-robot-emu`, or real hardware speaking it). The byte table is in
//! `docs/udp-protocol.md`; this module is its only implementation.
//!
//! Every datagram is one fixed little-endian layout:
//!
//! | bytes | field | type |
//! |---|---|---|
//! | 0..4 | magic `b"FJR1"` | 4 × u8 |
//! | 4..6 | protocol version ([`VERSION`]) | u16 |
//! | 6..8 | kind ([`Kind`]) | u16 |
//! | 8..10 | n_links | u16 |
//! | 10..12 | flags ([`flags`]) | u16 |
//! | 12..20 | seq | u64 |
//! | 20..28 | time \[ns\] | u64 |
//! | 28..28+8m | payload, m = [`Kind::payload_len`] | m × f64 |
//! | 28+8m..32+8m | CRC-32 (IEEE, `crc32fast`) of bytes 0..28+8m | u32 |
//!
//! Encoding writes into a caller's fixed buffer of [`MAX_DATAGRAM`] bytes and decoding reads a
//! byte slice into a [`Datagram`] on the stack: nothing allocates, and [`Datagram::decode`]
//! returns a typed [`DecodeError`] for any input, never panics.
//!
//! ```
//! use arm_udp::protocol::{flags, Datagram, Kind, MAX_DATAGRAM};
//!
//! let mut d = Datagram::new(Kind::Torque, 2, flags::NONE, 41, 0);
//! d.payload_mut().copy_from_slice(&[1.5, -2.0]);
//! let mut buf = [0u8; MAX_DATAGRAM];
//! let len = d.encode(&mut buf);
//! assert_eq!(len, 28 + 2 * 8 + 4);
//! let back = Datagram::decode_links(&buf[..len], 2).unwrap();
//! assert_eq!(back, d);
//! // One flipped bit anywhere is caught.
//! buf[30] ^= 0x01;
//! assert!(Datagram::decode(&buf[..len]).is_err());
//! ```

use shared_types::MAX_LINKS;

/// First four bytes of every datagram.
pub const MAGIC: [u8; 4] = *b"FJR1";
/// Protocol version this crate speaks. A peer of another version is refused
/// ([`DecodeError::BadVersion`]).
pub const VERSION: u16 = 1;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 28;
/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;
/// Most f64 values a payload holds (a STATE of [`MAX_LINKS`] links).
pub const MAX_PAYLOAD: usize = 4 * MAX_LINKS;
/// Longest datagram: a STATE of [`MAX_LINKS`] links (544 bytes).
pub const MAX_DATAGRAM: usize = HEADER_LEN + 8 * MAX_PAYLOAD + CRC_LEN;
/// Shortest datagram: a header and the CRC (a BYE).
pub const MIN_DATAGRAM: usize = HEADER_LEN + CRC_LEN;

/// Bits of the header's `flags` field. Unknown bits are ignored by receivers.
pub mod flags {
    /// No flag.
    pub const NONE: u16 = 0;
    /// TORQUE: apply zero torque now (the bridge's safe state), whatever its seq.
    /// STATE: the robot applied zero torque over the last period (its watchdog, or a SAFE
    /// command).
    pub const SAFE: u16 = 1 << 0;
    /// HELLO: the bridge runs in lockstep. HELLO_ACK: the robot runs in lockstep.
    pub const LOCKSTEP: u16 = 1 << 1;
    /// HELLO_ACK: the robot refuses the session (its n_links differs from the HELLO's).
    pub const REFUSED: u16 = 1 << 2;
}

/// What a datagram is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Kind {
    /// Bridge → robot: open a session. Payload: the bridge's loop rate \[Hz\].
    Hello = 1,
    /// Robot → bridge: session accepted (or [`flags::REFUSED`]). Payload: the robot's rate
    /// \[Hz\]; n_links is the robot's; seq echoes the HELLO's.
    HelloAck = 2,
    /// Robot → bridge, once per robot tick r (seq = r, time = the robot's clock):
    /// link pos, motor pos \[rad\], link vel, motor vel \[rad/s\], n each.
    State = 3,
    /// Bridge → robot: the torque [N m] (n) answering STATE seq (same seq).
    Torque = 4,
    /// Either way: the session is over. No payload.
    Bye = 5,
}

impl Kind {
    /// The kind of a wire value, if any.
    pub const fn from_u16(v: u16) -> Option<Self> {
        match v {
            1 => Some(Self::Hello),
            2 => Some(Self::HelloAck),
            3 => Some(Self::State),
            4 => Some(Self::Torque),
            5 => Some(Self::Bye),
            _ => None,
        }
    }

    /// Number of f64 payload values for `n` links.
    pub const fn payload_len(self, n: usize) -> usize {
        match self {
            Self::Hello | Self::HelloAck => 1,
            Self::State => 4 * n,
            Self::Torque => n,
            Self::Bye => 0,
        }
    }

    /// Total datagram length in bytes for `n` links.
    pub const fn datagram_len(self, n: usize) -> usize {
        HEADER_LEN + 8 * self.payload_len(n) + CRC_LEN
    }
}

/// Why a datagram was refused. Checked in this order: length ≥ [`MIN_DATAGRAM`], magic,
/// version, kind, n_links, exact length, CRC, finite payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Shorter than the header and CRC, or than its kind and n_links require.
    #[error("truncated datagram: {len} bytes, {expected} expected")]
    Truncated {
        /// Bytes received.
        len: usize,
        /// Bytes the layout requires (at least).
        expected: usize,
    },
    /// Longer than its kind and n_links allow.
    #[error("datagram of {len} bytes, {expected} expected")]
    BadLength {
        /// Bytes received.
        len: usize,
        /// Bytes the layout requires.
        expected: usize,
    },
    /// The first four bytes are not `FJR1`.
    #[error("bad magic {found:02x?}")]
    BadMagic {
        /// The first four bytes.
        found: [u8; 4],
    },
    /// Another protocol version.
    #[error("protocol version {found}, this side speaks {VERSION}")]
    BadVersion {
        /// The datagram's version.
        found: u16,
    },
    /// A kind this version does not define.
    #[error("unknown datagram kind {kind}")]
    UnknownKind {
        /// The wire value.
        kind: u16,
    },
    /// n_links outside `1..=MAX_LINKS`, or not the session's.
    #[error("datagram for {n_links} links, expected {expected}")]
    WrongLinks {
        /// The datagram's n_links.
        n_links: u16,
        /// The session's n_links (or [`MAX_LINKS`] when out of range).
        expected: u16,
    },
    /// The CRC-32 does not match the bytes.
    #[error("bad checksum: datagram says {found:#010x}, bytes give {computed:#010x}")]
    BadChecksum {
        /// CRC carried by the datagram.
        found: u32,
        /// CRC of the bytes received.
        computed: u32,
    },
    /// A payload value is NaN or infinite.
    #[error("payload value {index} is not finite")]
    NonFinite {
        /// Index into the payload.
        index: usize,
    },
}

/// One decoded datagram (on the stack, [`MAX_PAYLOAD`] values of room).
#[derive(Debug, Clone, Copy)]
pub struct Datagram {
    /// What it is.
    pub kind: Kind,
    /// Number of links n (1..=[`MAX_LINKS`]).
    pub n_links: u16,
    /// [`flags`] bits.
    pub flags: u16,
    /// Sequence number: the robot tick r for STATE and TORQUE.
    pub seq: u64,
    /// Sender's clock \[ns\]: robot time for STATE (r / rate), the bridge's monotonic clock
    /// for TORQUE.
    pub time_ns: u64,
    payload: [f64; MAX_PAYLOAD],
}

impl PartialEq for Datagram {
    /// Header fields and the used payload (bitwise, so NaN equals the same NaN).
    fn eq(&self, o: &Self) -> bool {
        self.kind == o.kind
            && self.n_links == o.n_links
            && self.flags == o.flags
            && self.seq == o.seq
            && self.time_ns == o.time_ns
            && self
                .payload()
                .iter()
                .zip(o.payload())
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

impl Datagram {
    /// A datagram with a zero payload.
    ///
    /// # Panics
    /// If `n_links` is 0 or above [`MAX_LINKS`].
    #[track_caller]
    pub fn new(kind: Kind, n_links: u16, flags: u16, seq: u64, time_ns: u64) -> Self {
        assert!(
            (1..=MAX_LINKS).contains(&(n_links as usize)),
            "n_links {n_links} outside 1..={MAX_LINKS}"
        );
        Self {
            kind,
            n_links,
            flags,
            seq,
            time_ns,
            payload: [0.0; MAX_PAYLOAD],
        }
    }

    /// Number of links as usize.
    pub fn n(&self) -> usize {
        self.n_links as usize
    }

    /// True when `flag` is set.
    pub fn has(&self, flag: u16) -> bool {
        self.flags & flag != 0
    }

    /// The payload ([`Kind::payload_len`] values).
    pub fn payload(&self) -> &[f64] {
        &self.payload[..self.kind.payload_len(self.n())]
    }

    /// The payload, writable.
    pub fn payload_mut(&mut self) -> &mut [f64] {
        let m = self.kind.payload_len(self.n());
        &mut self.payload[..m]
    }

    /// STATE block `i` (0 link pos, 1 motor pos, 2 link vel, 3 motor vel), n values.
    ///
    /// # Panics
    /// If this is not a STATE or `i > 3`.
    #[track_caller]
    pub fn state_block(&self, i: usize) -> &[f64] {
        assert!(
            self.kind == Kind::State && i < 4,
            "state_block({i}) of {:?}",
            self.kind
        );
        let n = self.n();
        &self.payload[i * n..(i + 1) * n]
    }

    /// Writes the datagram into `buf` and returns its length ([`Kind::datagram_len`]).
    /// Writes the payload as given (NaN included), so tests can craft invalid datagrams.
    pub fn encode(&self, buf: &mut [u8; MAX_DATAGRAM]) -> usize {
        let m = self.kind.payload_len(self.n());
        buf[0..4].copy_from_slice(&MAGIC);
        buf[4..6].copy_from_slice(&VERSION.to_le_bytes());
        buf[6..8].copy_from_slice(&(self.kind as u16).to_le_bytes());
        buf[8..10].copy_from_slice(&self.n_links.to_le_bytes());
        buf[10..12].copy_from_slice(&self.flags.to_le_bytes());
        buf[12..20].copy_from_slice(&self.seq.to_le_bytes());
        buf[20..28].copy_from_slice(&self.time_ns.to_le_bytes());
        for (i, v) in self.payload[..m].iter().enumerate() {
            let o = HEADER_LEN + 8 * i;
            buf[o..o + 8].copy_from_slice(&v.to_le_bytes());
        }
        let end = HEADER_LEN + 8 * m;
        let crc = crc32fast::hash(&buf[..end]);
        buf[end..end + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
        end + CRC_LEN
    }

    /// Decodes and validates one datagram (any n_links in `1..=MAX_LINKS`).
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let len = bytes.len();
        if len < MIN_DATAGRAM {
            return Err(DecodeError::Truncated {
                len,
                expected: MIN_DATAGRAM,
            });
        }
        let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(DecodeError::BadMagic { found: magic });
        }
        let version = u16_at(bytes, 4);
        if version != VERSION {
            return Err(DecodeError::BadVersion { found: version });
        }
        let raw_kind = u16_at(bytes, 6);
        let kind = Kind::from_u16(raw_kind).ok_or(DecodeError::UnknownKind { kind: raw_kind })?;
        let n_links = u16_at(bytes, 8);
        if n_links == 0 || n_links as usize > MAX_LINKS {
            return Err(DecodeError::WrongLinks {
                n_links,
                expected: MAX_LINKS as u16,
            });
        }
        let n = n_links as usize;
        let expected = kind.datagram_len(n);
        if len < expected {
            return Err(DecodeError::Truncated { len, expected });
        }
        if len > expected {
            return Err(DecodeError::BadLength { len, expected });
        }
        let end = expected - CRC_LEN;
        let found =
            u32::from_le_bytes([bytes[end], bytes[end + 1], bytes[end + 2], bytes[end + 3]]);
        let computed = crc32fast::hash(&bytes[..end]);
        if found != computed {
            return Err(DecodeError::BadChecksum { found, computed });
        }
        let mut payload = [0.0; MAX_PAYLOAD];
        for (i, v) in payload[..kind.payload_len(n)].iter_mut().enumerate() {
            let o = HEADER_LEN + 8 * i;
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[o..o + 8]);
            *v = f64::from_le_bytes(b);
            if !v.is_finite() {
                return Err(DecodeError::NonFinite { index: i });
            }
        }
        Ok(Self {
            kind,
            n_links,
            flags: u16_at(bytes, 10),
            seq: u64_at(bytes, 12),
            time_ns: u64_at(bytes, 20),
            payload,
        })
    }

    /// [`decode`](Self::decode), and the datagram must be for the session's `n` links.
    pub fn decode_links(bytes: &[u8], n: usize) -> Result<Self, DecodeError> {
        let d = Self::decode(bytes)?;
        if d.n() != n {
            return Err(DecodeError::WrongLinks {
                n_links: d.n_links,
                expected: n as u16,
            });
        }
        Ok(d)
    }
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    u64::from_le_bytes(a)
}

/// How a receiver files a refused datagram in its counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejectClass {
    /// [`DecodeError::Truncated`].
    Truncated,
    /// [`DecodeError::BadChecksum`].
    Checksum,
    /// [`DecodeError::NonFinite`].
    NonFinite,
    /// Everything else: bad magic, version, kind, length, n_links.
    Malformed,
}

impl DecodeError {
    /// The counter this error goes to.
    pub fn class(&self) -> RejectClass {
        match self {
            Self::Truncated { .. } => RejectClass::Truncated,
            Self::BadChecksum { .. } => RejectClass::Checksum,
            Self::NonFinite { .. } => RejectClass::NonFinite,
            _ => RejectClass::Malformed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(n: u16) -> Datagram {
        let mut d = Datagram::new(Kind::State, n, flags::SAFE, 7, 7_000_000);
        for (i, v) in d.payload_mut().iter_mut().enumerate() {
            *v = i as f64 * 0.25 - 1.0;
        }
        d
    }

    #[test]
    fn layout_matches_the_byte_table() {
        let mut d = Datagram::new(Kind::Torque, 2, flags::SAFE, 0x0102_0304_0506_0708, 9);
        d.payload_mut().copy_from_slice(&[1.0, -2.0]);
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = d.encode(&mut buf);
        assert_eq!(len, 48);
        assert_eq!(&buf[0..4], b"FJR1");
        assert_eq!(&buf[4..6], &[1, 0]);
        assert_eq!(&buf[6..8], &[4, 0]);
        assert_eq!(&buf[8..10], &[2, 0]);
        assert_eq!(&buf[10..12], &[1, 0]);
        assert_eq!(&buf[12..20], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(&buf[20..28], &[9, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&buf[28..36], &1.0f64.to_le_bytes());
        assert_eq!(&buf[36..44], &(-2.0f64).to_le_bytes());
        assert_eq!(&buf[44..48], &crc32fast::hash(&buf[..44]).to_le_bytes());
    }

    /// The example of `docs/udp-protocol.md`, computed independently with Python's
    /// `struct` and `zlib.crc32`.
    #[test]
    fn torque_example_matches_the_documented_bytes() {
        let hex = "46 4a 52 31 01 00 04 00 02 00 00 00 29 00 00 00 00 00 00 00 15 cd 5b 07 \
                   00 00 00 00 00 00 00 00 00 00 f8 3f 00 00 00 00 00 00 00 c0 15 8f ca e6";
        let want: Vec<u8> = hex
            .split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect();
        let mut d = Datagram::new(Kind::Torque, 2, flags::NONE, 41, 123_456_789);
        d.payload_mut().copy_from_slice(&[1.5, -2.0]);
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = d.encode(&mut buf);
        assert_eq!(&buf[..len], &want[..]);
    }

    #[test]
    fn lengths_per_kind() {
        assert_eq!(Kind::State.datagram_len(2), 28 + 64 + 4);
        assert_eq!(Kind::Hello.datagram_len(7), 40);
        assert_eq!(Kind::Bye.datagram_len(3), MIN_DATAGRAM);
        assert_eq!(Kind::State.datagram_len(MAX_LINKS), MAX_DATAGRAM);
    }

    #[test]
    fn every_kind_round_trips() {
        for kind in [
            Kind::Hello,
            Kind::HelloAck,
            Kind::State,
            Kind::Torque,
            Kind::Bye,
        ] {
            let mut d = Datagram::new(kind, 3, flags::LOCKSTEP, 12, 34);
            for v in d.payload_mut() {
                *v = 1000.0;
            }
            let mut buf = [0u8; MAX_DATAGRAM];
            let len = d.encode(&mut buf);
            assert_eq!(Datagram::decode_links(&buf[..len], 3), Ok(d), "{kind:?}");
        }
    }

    #[test]
    fn each_fault_gets_its_error() {
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = state(2).encode(&mut buf);
        let ok = buf;
        let dec = |b: &[u8]| Datagram::decode(b).map(|_| ());

        assert!(matches!(
            dec(&buf[..10]),
            Err(DecodeError::Truncated { len: 10, .. })
        ));
        assert!(matches!(
            dec(&buf[..len - 1]),
            Err(DecodeError::Truncated { expected: 96, .. })
        ));
        let mut long = [0u8; MAX_DATAGRAM];
        long[..len].copy_from_slice(&buf[..len]);
        assert!(matches!(
            dec(&long[..len + 8]),
            Err(DecodeError::BadLength { .. })
        ));

        buf[0] = b'X';
        assert!(matches!(
            dec(&buf[..len]),
            Err(DecodeError::BadMagic { .. })
        ));
        buf = ok;
        buf[4] = 2;
        assert_eq!(dec(&buf[..len]), Err(DecodeError::BadVersion { found: 2 }));
        buf = ok;
        buf[6] = 9;
        assert_eq!(dec(&buf[..len]), Err(DecodeError::UnknownKind { kind: 9 }));
        buf = ok;
        buf[8] = 0;
        assert!(matches!(
            dec(&buf[..len]),
            Err(DecodeError::WrongLinks { n_links: 0, .. })
        ));
        buf = ok;
        buf[8] = 17;
        assert!(matches!(
            dec(&buf[..len]),
            Err(DecodeError::WrongLinks { n_links: 17, .. })
        ));
        buf = ok;
        buf[40] ^= 0x80;
        assert!(matches!(
            dec(&buf[..len]),
            Err(DecodeError::BadChecksum { .. })
        ));
        buf = ok;
        assert!(matches!(
            Datagram::decode_links(&buf[..len], 3),
            Err(DecodeError::WrongLinks {
                n_links: 2,
                expected: 3
            })
        ));

        let mut nan = state(2);
        nan.payload_mut()[5] = f64::NAN;
        let len = nan.encode(&mut buf);
        assert_eq!(dec(&buf[..len]), Err(DecodeError::NonFinite { index: 5 }));
        nan.payload_mut()[5] = f64::NEG_INFINITY;
        let len = nan.encode(&mut buf);
        assert_eq!(dec(&buf[..len]), Err(DecodeError::NonFinite { index: 5 }));
    }

    #[test]
    fn classes_map_to_counters() {
        assert_eq!(
            DecodeError::Truncated {
                len: 0,
                expected: 32
            }
            .class(),
            RejectClass::Truncated
        );
        assert_eq!(
            DecodeError::BadChecksum {
                found: 0,
                computed: 1
            }
            .class(),
            RejectClass::Checksum
        );
        assert_eq!(
            DecodeError::NonFinite { index: 0 }.class(),
            RejectClass::NonFinite
        );
        assert_eq!(
            DecodeError::BadVersion { found: 3 }.class(),
            RejectClass::Malformed
        );
    }

    #[test]
    #[should_panic(expected = "n_links 0")]
    fn zero_links_is_a_programming_error() {
        let _ = Datagram::new(Kind::Bye, 0, 0, 0, 0);
    }
}
