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
//! | 28+8m..60+8m | HMAC-SHA256 tag ([`flags::AUTH`]), else zeros | 32 × u8 |
//! | 60+8m..64+8m | CRC-32 (IEEE, `crc32fast`) of bytes 0..60+8m | u32 |
//!
//! The tag is HMAC-SHA256 with the shared [`Key`] over the session's two nonces
//! ([`Session`]) and bytes 0..28+8m: with a key, a datagram no key holder made, or one of
//! another session, does not verify. The CRC catches corruption; the tag catches forgery.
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
//! assert_eq!(len, 28 + 2 * 8 + 32 + 4);
//! let back = Datagram::decode_links(&buf[..len], 2).unwrap();
//! assert_eq!(back, d);
//! // One flipped bit anywhere is caught.
//! buf[30] ^= 0x01;
//! assert!(Datagram::decode(&buf[..len]).is_err());
//! ```

use std::path::{Path, PathBuf};

use hmac::{Hmac, Mac};
use sha2::Sha256;
use shared_types::MAX_LINKS;

/// First four bytes of every datagram.
pub const MAGIC: [u8; 4] = *b"FJR1";
/// Protocol version this crate speaks. A peer of another version is refused
/// ([`DecodeError::BadVersion`]). Version 2 added the tag field (version 1 had none).
pub const VERSION: u16 = 2;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 28;
/// Bytes of the HMAC-SHA256 tag after the payload.
pub const TAG_LEN: usize = 32;
/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;
/// Most f64 values a payload holds (a STATE of [`MAX_LINKS`] links).
pub const MAX_PAYLOAD: usize = 4 * MAX_LINKS;
/// Longest datagram: a STATE of [`MAX_LINKS`] links (576 bytes).
pub const MAX_DATAGRAM: usize = HEADER_LEN + 8 * MAX_PAYLOAD + TAG_LEN + CRC_LEN;
/// Shortest datagram: a header, the tag and the CRC (a BYE).
pub const MIN_DATAGRAM: usize = HEADER_LEN + TAG_LEN + CRC_LEN;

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
    /// Any kind: the tag field holds an HMAC-SHA256 tag (the sender has a key).
    pub const AUTH: u16 = 1 << 3;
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
        HEADER_LEN + 8 * self.payload_len(n) + TAG_LEN + CRC_LEN
    }
}

/// Why a datagram was refused. Checked in this order: magic and version (as far as the
/// bytes reach), length ≥ [`MIN_DATAGRAM`], kind, n_links, exact length, CRC, tag, finite
/// payload.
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
    /// This side has a key, the datagram carries no tag ([`flags::AUTH`] clear).
    #[error("datagram without an HMAC-SHA256 tag, and this side requires one (it has a key)")]
    Unauthenticated,
    /// The tag does not verify with this side's key and session: forged, replayed from
    /// another session, or the peers have different keys.
    #[error("HMAC-SHA256 tag does not verify (forged, of another session, or another key)")]
    BadTag,
    /// The datagram carries a tag, and this side has no key.
    #[error("datagram with an HMAC-SHA256 tag (the peer has a key), and this side has none")]
    UnexpectedTag,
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

    /// Writes the datagram without a tag into `buf` and returns its length
    /// ([`Kind::datagram_len`]). Writes the payload as given (NaN included), so tests can craft
    /// invalid datagrams.
    pub fn encode(&self, buf: &mut [u8; MAX_DATAGRAM]) -> usize {
        self.encode_auth(buf, None, Session::default())
    }

    /// [`encode`](Self::encode), with an HMAC-SHA256 tag by `key` for `session` (and
    /// [`flags::AUTH`] set) when a key is given. HELLO and HELLO_ACK bind to the nonces in
    /// their own header ([`Session::of`]), whatever `session` says. Does not allocate.
    pub fn encode_auth(
        &self,
        buf: &mut [u8; MAX_DATAGRAM],
        key: Option<&Key>,
        session: Session,
    ) -> usize {
        let m = self.kind.payload_len(self.n());
        let fl = if key.is_some() {
            self.flags | flags::AUTH
        } else {
            self.flags & !flags::AUTH
        };
        buf[0..4].copy_from_slice(&MAGIC);
        buf[4..6].copy_from_slice(&VERSION.to_le_bytes());
        buf[6..8].copy_from_slice(&(self.kind as u16).to_le_bytes());
        buf[8..10].copy_from_slice(&self.n_links.to_le_bytes());
        buf[10..12].copy_from_slice(&fl.to_le_bytes());
        buf[12..20].copy_from_slice(&self.seq.to_le_bytes());
        buf[20..28].copy_from_slice(&self.time_ns.to_le_bytes());
        for (i, v) in self.payload[..m].iter().enumerate() {
            let o = HEADER_LEN + 8 * i;
            buf[o..o + 8].copy_from_slice(&v.to_le_bytes());
        }
        let body = HEADER_LEN + 8 * m;
        let end = body + TAG_LEN;
        match key {
            Some(k) => {
                let tag = k.tag(
                    Session::of(self.kind, self.seq, self.time_ns, session),
                    &buf[..body],
                );
                buf[body..end].copy_from_slice(&tag);
            }
            None => buf[body..end].fill(0),
        }
        let crc = crc32fast::hash(&buf[..end]);
        buf[end..end + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
        end + CRC_LEN
    }

    /// Decodes and validates one datagram (any n_links in `1..=MAX_LINKS`) on a link
    /// without a key: a tagged datagram is refused ([`DecodeError::UnexpectedTag`]).
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        Self::decode_auth(bytes, None, Session::default())
    }

    /// Decodes and validates one datagram; with a `key` its tag must verify for `session`
    /// (HELLO and HELLO_ACK: for the nonces in their header). The tag is compared in constant
    /// time (`hmac`'s `verify`). Does not allocate.
    pub fn decode_auth(
        bytes: &[u8],
        key: Option<&Key>,
        session: Session,
    ) -> Result<Self, DecodeError> {
        let d = Self::decode_unverified(bytes)?;
        d.verify(bytes, key, session)?;
        d.check_finite()?;
        Ok(d)
    }

    /// The checks of [`decode`](Self::decode) up to the CRC, without the tag and the
    /// finite-payload check: for a receiver that must see what a datagram claims to be (a
    /// HELLO it answers with a refusal) before it checks the tag with [`verify`](Self::verify).
    pub fn decode_unverified(bytes: &[u8]) -> Result<Self, DecodeError> {
        let len = bytes.len();
        // Magic and version first, whatever the length: a peer of another version (whose
        // layout differs) is named as such, not as a truncated datagram.
        if len >= 4 {
            let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
            if magic != MAGIC {
                return Err(DecodeError::BadMagic { found: magic });
            }
        }
        if len >= 6 {
            let version = u16_at(bytes, 4);
            if version != VERSION {
                return Err(DecodeError::BadVersion { found: version });
            }
        }
        if len < MIN_DATAGRAM {
            return Err(DecodeError::Truncated {
                len,
                expected: MIN_DATAGRAM,
            });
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

    /// Checks the tag of `bytes` (this datagram, from
    /// [`decode_unverified`](Self::decode_unverified)) against `key` and `session`.
    pub fn verify(
        &self,
        bytes: &[u8],
        key: Option<&Key>,
        session: Session,
    ) -> Result<(), DecodeError> {
        let tagged = self.has(flags::AUTH);
        match key {
            None if tagged => Err(DecodeError::UnexpectedTag),
            None => Ok(()),
            Some(_) if !tagged => Err(DecodeError::Unauthenticated),
            Some(k) => {
                let body = HEADER_LEN + 8 * self.kind.payload_len(self.n());
                let s = Session::of(self.kind, self.seq, self.time_ns, session);
                k.verify(s, &bytes[..body], &bytes[body..body + TAG_LEN])
            }
        }
    }

    /// Every payload value is finite.
    fn check_finite(&self) -> Result<(), DecodeError> {
        match self.payload().iter().position(|v| !v.is_finite()) {
            Some(index) => Err(DecodeError::NonFinite { index }),
            None => Ok(()),
        }
    }

    /// [`decode`](Self::decode), and the datagram must be for the session's `n` links.
    pub fn decode_links(bytes: &[u8], n: usize) -> Result<Self, DecodeError> {
        Self::decode_links_auth(bytes, n, None, Session::default())
    }

    /// [`decode_auth`](Self::decode_auth), and the datagram must be for the session's `n`
    /// links.
    pub fn decode_links_auth(
        bytes: &[u8],
        n: usize,
        key: Option<&Key>,
        session: Session,
    ) -> Result<Self, DecodeError> {
        let d = Self::decode_auth(bytes, key, session)?;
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

/// The two nonces a session's tags bind to: the bridge's (the seq of its HELLO) and the
/// robot's (the time_ns of its HELLO_ACK), both random. A datagram recorded in one session
/// does not verify in another.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Session {
    /// The bridge's nonce.
    pub bridge: u64,
    /// The robot's nonce.
    pub robot: u64,
}

impl Session {
    /// The session a datagram's tag binds to: a HELLO to its own seq (the robot's nonce is
    /// not known yet), a HELLO_ACK to the HELLO's seq it echoes and its own time_ns, any other
    /// kind to the session `current`.
    pub fn of(kind: Kind, seq: u64, time_ns: u64, current: Session) -> Session {
        match kind {
            Kind::Hello => Session {
                bridge: seq,
                robot: 0,
            },
            Kind::HelloAck => Session {
                bridge: seq,
                robot: time_ns,
            },
            _ => current,
        }
    }

    /// A fresh random nonce.
    pub fn nonce() -> u64 {
        rand::random()
    }
}

/// The shared HMAC-SHA256 key of bridge and robot.
#[derive(Clone)]
pub struct Key {
    mac: Hmac<Sha256>,
}

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(..)") // never the key itself
    }
}

/// Why a key was refused.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be opened or read.
    #[error("cannot read the key file {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Group or others may read or write it, or another user owns it.
    #[error(
        "the key file {path} has mode {mode:04o} and owner uid {uid}: it must be a regular \
         file of this user (uid {euid}) that only its owner can read (chmod 600 {path})"
    )]
    NotOwnerOnly {
        /// The path.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
        /// Its owner.
        uid: u32,
        /// This process's effective uid.
        euid: u32,
    },
    /// Not hex digits.
    #[error("the key file {path} must hold the key as hex digits (e.g. `openssl rand -hex 32`)")]
    NotHex {
        /// The path.
        path: PathBuf,
    },
    /// Shorter than [`Key::MIN_LEN`].
    #[error("the key in {path} has {len} bytes, at least {min} are required (e.g. `openssl rand -hex 32`)")]
    TooShort {
        /// The path (empty for a key given as bytes).
        path: PathBuf,
        /// Its length in bytes.
        len: usize,
        /// [`Key::MIN_LEN`].
        min: usize,
    },
}

impl Key {
    /// Shortest key accepted, in bytes (HMAC-SHA256's output size).
    pub const MIN_LEN: usize = 32;

    /// A key from its bytes (at least [`Key::MIN_LEN`]).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, KeyError> {
        if bytes.len() < Self::MIN_LEN {
            return Err(KeyError::TooShort {
                path: PathBuf::new(),
                len: bytes.len(),
                min: Self::MIN_LEN,
            });
        }
        let mac = <Hmac<Sha256> as Mac>::new_from_slice(bytes).map_err(|_| KeyError::TooShort {
            path: PathBuf::new(),
            len: bytes.len(),
            min: Self::MIN_LEN,
        })?;
        Ok(Self { mac })
    }

    /// Reads a key file: hex digits (whitespace around them ignored) of at least
    /// [`Key::MIN_LEN`] bytes, in a regular file owned by this user with no permission for
    /// group or others (mode 0600 or 0400); anything else is refused.
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        use std::io::Read;
        use std::os::unix::fs::MetadataExt;
        let io = |source| KeyError::Io {
            path: path.to_owned(),
            source,
        };
        let mut f = std::fs::File::open(path).map_err(io)?;
        // The descriptor's metadata, so the file checked is the file read.
        let meta = f.metadata().map_err(io)?;
        let euid = nix::unistd::geteuid().as_raw();
        let mode = meta.mode() & 0o7777;
        if !meta.is_file() || mode & 0o077 != 0 || meta.uid() != euid {
            return Err(KeyError::NotOwnerOnly {
                path: path.to_owned(),
                mode,
                uid: meta.uid(),
                euid,
            });
        }
        let mut text = String::new();
        f.read_to_string(&mut text).map_err(io)?;
        let hex = text.trim().as_bytes();
        let not_hex = || KeyError::NotHex {
            path: path.to_owned(),
        };
        if !hex.len().is_multiple_of(2) {
            return Err(not_hex());
        }
        let digit = |c: u8| (c as char).to_digit(16);
        let mut bytes = Vec::with_capacity(hex.len() / 2);
        for pair in hex.chunks(2) {
            match (digit(pair[0]), digit(pair[1])) {
                (Some(h), Some(l)) => bytes.push((h * 16 + l) as u8),
                _ => return Err(not_hex()),
            }
        }
        Self::from_bytes(&bytes).map_err(|e| match e {
            KeyError::TooShort { len, min, .. } => KeyError::TooShort {
                path: path.to_owned(),
                len,
                min,
            },
            e => e,
        })
    }

    fn keyed(&self, s: Session, body: &[u8]) -> Hmac<Sha256> {
        let mut m = self.mac.clone();
        m.update(&s.bridge.to_le_bytes());
        m.update(&s.robot.to_le_bytes());
        m.update(body);
        m
    }

    /// The tag of `body` in session `s`.
    fn tag(&self, s: Session, body: &[u8]) -> [u8; TAG_LEN] {
        self.keyed(s, body).finalize().into_bytes().into()
    }

    /// Checks `tag` in constant time.
    fn verify(&self, s: Session, body: &[u8], tag: &[u8]) -> Result<(), DecodeError> {
        self.keyed(s, body)
            .verify_slice(tag)
            .map_err(|_| DecodeError::BadTag)
    }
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
    /// [`DecodeError::Unauthenticated`], [`DecodeError::BadTag`],
    /// [`DecodeError::UnexpectedTag`].
    Auth,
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
            Self::Unauthenticated | Self::BadTag | Self::UnexpectedTag => RejectClass::Auth,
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
        assert_eq!(len, 80);
        assert_eq!(&buf[0..4], b"FJR1");
        assert_eq!(&buf[4..6], &[2, 0]);
        assert_eq!(&buf[6..8], &[4, 0]);
        assert_eq!(&buf[8..10], &[2, 0]);
        assert_eq!(&buf[10..12], &[1, 0]);
        assert_eq!(&buf[12..20], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(&buf[20..28], &[9, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&buf[28..36], &1.0f64.to_le_bytes());
        assert_eq!(&buf[36..44], &(-2.0f64).to_le_bytes());
        assert_eq!(&buf[44..76], &[0u8; 32], "no key: the tag field is zeros");
        assert_eq!(&buf[76..80], &crc32fast::hash(&buf[..76]).to_le_bytes());
    }

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    /// The examples of `docs/udp-protocol.md`, computed independently with Python's
    /// `struct`, `zlib.crc32` and `hmac`/`hashlib.sha256`.
    #[test]
    fn torque_examples_match_the_documented_bytes() {
        let plain = hex(
            "46 4a 52 31 02 00 04 00 02 00 00 00 29 00 00 00 00 00 00 00 15 cd 5b 07 \
             00 00 00 00 00 00 00 00 00 00 f8 3f 00 00 00 00 00 00 00 c0 \
             00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 \
             00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 63 36 70 59",
        );
        let mut d = Datagram::new(Kind::Torque, 2, flags::NONE, 41, 123_456_789);
        d.payload_mut().copy_from_slice(&[1.5, -2.0]);
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = d.encode(&mut buf);
        assert_eq!(&buf[..len], &plain[..]);
        // Key bytes 00 01 .. 1f, session nonces bridge 7, robot 9.
        let tagged = hex(
            "46 4a 52 31 02 00 04 00 02 00 08 00 29 00 00 00 00 00 00 00 15 cd 5b 07 \
             00 00 00 00 00 00 00 00 00 00 f8 3f 00 00 00 00 00 00 00 c0 \
             eb bb 37 06 21 fa 5a 61 33 72 20 23 b9 17 4f cb \
             3a 64 1e 9e 77 fe 79 34 69 9d 99 c3 6b 62 28 ef 30 cc 2e bf",
        );
        let key = Key::from_bytes(&(0u8..32).collect::<Vec<_>>()).unwrap();
        let s = Session {
            bridge: 7,
            robot: 9,
        };
        let len = d.encode_auth(&mut buf, Some(&key), s);
        assert_eq!(&buf[..len], &tagged[..]);
        let back = Datagram::decode_auth(&buf[..len], Some(&key), s).unwrap();
        assert_eq!(back.payload(), &[1.5, -2.0]);
    }

    #[test]
    fn the_tag_binds_key_session_and_bytes() {
        let key = Key::from_bytes(&[7u8; 32]).unwrap();
        let other = Key::from_bytes(&[8u8; 32]).unwrap();
        let s = Session {
            bridge: 1,
            robot: 2,
        };
        let d = state(2);
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = d.encode_auth(&mut buf, Some(&key), s);
        let b = &buf[..len];
        assert!(Datagram::decode_auth(b, Some(&key), s).is_ok());
        assert_eq!(
            Datagram::decode_auth(b, Some(&other), s).map(|_| ()),
            Err(DecodeError::BadTag)
        );
        let s2 = Session { robot: 3, ..s };
        assert_eq!(
            Datagram::decode_auth(b, Some(&key), s2).map(|_| ()),
            Err(DecodeError::BadTag),
            "a datagram of another session"
        );
        assert_eq!(
            Datagram::decode(b).map(|_| ()),
            Err(DecodeError::UnexpectedTag)
        );
        let len = d.encode(&mut buf);
        assert_eq!(
            Datagram::decode_auth(&buf[..len], Some(&key), s).map(|_| ()),
            Err(DecodeError::Unauthenticated)
        );
        // A forger who recomputes the CRC over a changed payload still fails the tag.
        let len = d.encode_auth(&mut buf, Some(&key), s);
        buf[30] ^= 1;
        let crc = crc32fast::hash(&buf[..len - 4]);
        buf[len - 4..len].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(
            Datagram::decode_auth(&buf[..len], Some(&key), s).map(|_| ()),
            Err(DecodeError::BadTag)
        );
        // HELLO and HELLO_ACK bind to their own nonces, not the session given.
        let h = Datagram::new(Kind::HelloAck, 2, flags::NONE, 11, 12);
        let len = h.encode_auth(&mut buf, Some(&key), Session::default());
        assert!(Datagram::decode_auth(&buf[..len], Some(&key), s).is_ok());
    }

    #[test]
    fn short_keys_are_refused() {
        assert!(matches!(
            Key::from_bytes(&[1u8; 31]),
            Err(KeyError::TooShort { len: 31, .. })
        ));
        assert!(Key::from_bytes(&[1u8; 32]).is_ok());
        assert_eq!(
            format!("{:?}", Key::from_bytes(&[1u8; 32]).unwrap()),
            "Key(..)"
        );
    }

    #[test]
    fn lengths_per_kind() {
        assert_eq!(Kind::State.datagram_len(2), 28 + 64 + 32 + 4);
        assert_eq!(Kind::Hello.datagram_len(7), 72);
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
            Err(DecodeError::Truncated { expected: 128, .. })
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
        buf[4] = 1;
        assert_eq!(dec(&buf[..len]), Err(DecodeError::BadVersion { found: 1 }));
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
