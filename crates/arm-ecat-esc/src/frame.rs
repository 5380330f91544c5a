//! EtherCAT frame and datagram parsing, in place and without allocation.
//!
//! Frame = Ethernet II header (ethertype 0x88A4) + 2-byte EtherCAT header (11-bit length, type
//! 1 = PDUs) + datagrams. Datagram = cmd u8, idx u8, address (ADP u16 + ADO u16, or a 32-bit
//! logical address), len u16 (11 bits length, bit 14 circulating, bit 15 more follows), IRQ
//! u16, data, WKC u16.

/// The EtherCAT ethertype.
pub const ETHERTYPE: u16 = 0x88A4;
/// Ethernet II header length.
pub const ETH_HEADER: usize = 14;
/// Datagram header length (before the data).
pub const DG_HEADER: usize = 10;

/// Datagram commands (ETG.1000.4).
#[allow(missing_docs)]
pub mod cmd {
    pub const NOP: u8 = 0;
    pub const APRD: u8 = 1;
    pub const APWR: u8 = 2;
    pub const APRW: u8 = 3;
    pub const FPRD: u8 = 4;
    pub const FPWR: u8 = 5;
    pub const FPRW: u8 = 6;
    pub const BRD: u8 = 7;
    pub const BWR: u8 = 8;
    pub const BRW: u8 = 9;
    pub const LRD: u8 = 10;
    pub const LWR: u8 = 11;
    pub const LRW: u8 = 12;
    pub const ARMW: u8 = 13;
    pub const FRMW: u8 = 14;
}

/// Where one datagram sits in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Datagram {
    /// Offset of the datagram header in the frame.
    pub header: usize,
    /// Data length in bytes.
    pub len: usize,
}

impl Datagram {
    /// Offset of the data.
    pub fn data(&self) -> usize {
        self.header + DG_HEADER
    }

    /// Offset of the working counter.
    pub fn wkc(&self) -> usize {
        self.data() + self.len
    }

    /// The command byte.
    pub fn command(&self, frame: &[u8]) -> u8 {
        frame[self.header]
    }

    /// ADP (position or station address).
    pub fn adp(&self, frame: &[u8]) -> u16 {
        u16::from_le_bytes([frame[self.header + 2], frame[self.header + 3]])
    }

    /// Set ADP (auto-increment addressing changes it on the way through).
    pub fn set_adp(&self, frame: &mut [u8], adp: u16) {
        frame[self.header + 2..self.header + 4].copy_from_slice(&adp.to_le_bytes());
    }

    /// ADO (register offset).
    pub fn ado(&self, frame: &[u8]) -> u16 {
        u16::from_le_bytes([frame[self.header + 4], frame[self.header + 5]])
    }

    /// The 32-bit logical address of LRD/LWR/LRW.
    pub fn logical(&self, frame: &[u8]) -> u32 {
        let h = self.header;
        u32::from_le_bytes([frame[h + 2], frame[h + 3], frame[h + 4], frame[h + 5]])
    }

    /// Add to the working counter (wrapping, like the 16-bit hardware counter).
    pub fn add_wkc(&self, frame: &mut [u8], inc: u16) {
        let at = self.wkc();
        let wkc = u16::from_le_bytes([frame[at], frame[at + 1]]).wrapping_add(inc);
        frame[at..at + 2].copy_from_slice(&wkc.to_le_bytes());
    }
}

/// The byte range of the datagrams, if `frame` is an EtherCAT PDU frame we should answer:
/// right ethertype, a type-1 EtherCAT header whose length fits, at least one datagram, every
/// datagram complete, and a source MAC without the U/L bit (that is our own reply).
pub fn validate(frame: &[u8]) -> Option<(usize, usize)> {
    if frame.len() < ETH_HEADER + 2 + DG_HEADER + 2 {
        return None;
    }
    if u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE || frame[6] & 0x02 != 0 {
        return None;
    }
    let header = u16::from_le_bytes([frame[ETH_HEADER], frame[ETH_HEADER + 1]]);
    let (len, ty) = (usize::from(header & 0x07FF), header >> 12);
    let start = ETH_HEADER + 2;
    let end = start + len;
    if ty != 1 || end > frame.len() || len < DG_HEADER + 2 {
        return None;
    }
    let mut it = Datagrams {
        frame,
        pos: start,
        end,
        done: false,
    };
    for dg in it.by_ref() {
        dg?;
    }
    Some((start, end))
}

/// Iterator over the datagrams in `frame[pos..end]`; yields `None` for a malformed one and
/// stops after it.
pub struct Datagrams<'a> {
    frame: &'a [u8],
    pos: usize,
    end: usize,
    done: bool,
}

impl<'a> Datagrams<'a> {
    /// Iterate over the datagrams of an already validated range.
    pub fn new(frame: &'a [u8], start: usize, end: usize) -> Self {
        Self {
            frame,
            pos: start,
            end,
            done: false,
        }
    }
}

impl Iterator for Datagrams<'_> {
    type Item = Option<Datagram>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let h = self.pos;
        if h + DG_HEADER > self.end {
            self.done = true;
            return Some(None);
        }
        let raw = u16::from_le_bytes([self.frame[h + 6], self.frame[h + 7]]);
        let len = usize::from(raw & 0x07FF);
        if h + DG_HEADER + len + 2 > self.end {
            self.done = true;
            return Some(None);
        }
        self.pos = h + DG_HEADER + len + 2;
        self.done = raw & 0x8000 == 0;
        Some(Some(Datagram { header: h, len }))
    }
}

/// The datagrams of a validated range, as a `Copy` cursor that does not borrow the frame, so the
/// frame can be modified between steps.
#[derive(Debug, Clone, Copy)]
pub struct Cursor {
    pos: usize,
    end: usize,
    done: bool,
}

impl Cursor {
    /// Start at the first datagram of a range returned by [`validate`].
    pub fn new(start: usize, end: usize) -> Self {
        Self {
            pos: start,
            end,
            done: false,
        }
    }

    /// The next datagram; the range must have been validated.
    pub fn next(&mut self, frame: &[u8]) -> Option<Datagram> {
        let mut it = Datagrams {
            frame,
            pos: self.pos,
            end: self.end,
            done: self.done,
        };
        let dg = it.next().flatten();
        self.pos = it.pos;
        self.done = it.done || dg.is_none();
        dg
    }
}
