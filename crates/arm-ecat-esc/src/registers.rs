//! The ESC register map: addresses, which registers exist and which the EtherCAT side may write,
//! sync manager and FMMU register decoding, and the bookkeeping of one datagram's accesses whose
//! side effects run when the datagram is done.

/// Total ESC memory: 4 KiB registers + 4 KiB process RAM.
pub(crate) const MEM_SIZE: usize = 0x2000;
/// Start of process RAM.
pub(crate) const RAM_START: u16 = 0x1000;
/// Number of FMMUs the ESC implements.
pub(crate) const FMMU_COUNT: usize = 8;
/// Number of sync managers the ESC implements.
pub(crate) const SM_COUNT: usize = 8;

pub(crate) const TYPE: u16 = 0x0000;
pub(crate) const FMMU_COUNT_REG: u16 = 0x0004;
pub(crate) const SM_COUNT_REG: u16 = 0x0005;
pub(crate) const RAM_SIZE_REG: u16 = 0x0006;
pub(crate) const PORT_DESC: u16 = 0x0007;
pub(crate) const FEATURES: u16 = 0x0008;
pub(crate) const STATION_ADDR: u16 = 0x0010;
pub(crate) const STATION_ALIAS: u16 = 0x0012;
pub(crate) const DL_STATUS: u16 = 0x0110;
pub(crate) const AL_CONTROL: u16 = 0x0120;
pub(crate) const AL_STATUS: u16 = 0x0130;
pub(crate) const AL_STATUS_CODE: u16 = 0x0134;
pub(crate) const PDI_CONTROL: u16 = 0x0140;
pub(crate) const WD_DIVIDER: u16 = 0x0400;
pub(crate) const WD_PDI: u16 = 0x0410;
pub(crate) const WD_PD: u16 = 0x0420;
pub(crate) const WD_STATUS: u16 = 0x0440;
pub(crate) const SII_CONFIG: u16 = 0x0500;
pub(crate) const SII_CONTROL: u16 = 0x0502;
pub(crate) const SII_ADDRESS: u16 = 0x0504;
pub(crate) const SII_DATA: u16 = 0x0508;
pub(crate) const FMMU_BASE: u16 = 0x0600;
pub(crate) const SM_BASE: u16 = 0x0800;
pub(crate) const DC_PORT_TIMES: u16 = 0x0900;
pub(crate) const DC_SYSTEM_TIME: u16 = 0x0910;
pub(crate) const DC_RECEIVE_TIME: u16 = 0x0918;
pub(crate) const DC_OFFSET: u16 = 0x0920;
pub(crate) const DC_DELAY: u16 = 0x0928;
pub(crate) const DC_DIFF: u16 = 0x092C;
pub(crate) const DC_SYNC_ACTIVE: u16 = 0x0981;
pub(crate) const DC_START_TIME: u16 = 0x0990;
pub(crate) const DC_SYNC0_CYCLE: u16 = 0x09A0;

/// Whether a byte address exists on this ESC (reads and writes elsewhere are not counted).
pub(crate) fn exists(addr: u16, dc: bool) -> bool {
    let a = usize::from(addr);
    if a >= MEM_SIZE {
        return false;
    }
    let fmmu_end = usize::from(FMMU_BASE) + 16 * FMMU_COUNT;
    let sm_end = usize::from(SM_BASE) + 8 * SM_COUNT;
    !((fmmu_end..0x0700).contains(&a)
        || (sm_end..0x0900).contains(&a)
        || (!dc && (0x0900..0x0A00).contains(&a)))
}

/// Whether the EtherCAT side may write a register byte (process RAM is handled separately).
pub(crate) fn writable(addr: u16) -> bool {
    const RANGES: &[(u16, u16)] = &[
        (0x0010, 0x0011), // configured station address
        (0x0100, 0x0103), // DL control
        (0x0108, 0x0109), // physical read/write offset
        (0x0120, 0x0121), // AL control
        (0x0200, 0x0201), // ECAT event mask
        (0x0300, 0x0313), // error counters (write clears)
        (0x0400, 0x0401), // watchdog divider
        (0x0410, 0x0411), // PDI watchdog
        (0x0420, 0x0421), // process data watchdog
        (0x0442, 0x0443), // watchdog counters
        (0x0500, 0x0500), // SII configuration
        (0x0502, 0x050F), // SII control, address, data
        (0x0600, 0x06FF), // FMMUs
        (0x0800, 0x08FF), // sync managers (status and PDI control masked below)
        (0x0900, 0x0903), // DC receive time latch trigger
        (0x0910, 0x0917), // DC system time (drift compensation)
        (0x0920, 0x092B), // DC system time offset and delay
        (0x0930, 0x0935), // DC control loop parameters
        (0x0980, 0x0981), // DC cyclic unit control, activation
        (0x0990, 0x0997), // DC start time
        (0x09A0, 0x09A7), // DC SYNC0/SYNC1 cycle times
        (0x09A8, 0x09A9), // DC latch control
    ];
    if (SM_BASE..SM_BASE + 0x80).contains(&addr) && matches!((addr - SM_BASE) % 8, 5 | 7) {
        return false;
    }
    RANGES.iter().any(|&(lo, hi)| (lo..=hi).contains(&addr))
}

/// One sync manager's registers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct SmRegs {
    pub start: u16,
    pub len: u16,
    pub control: u8,
    pub enabled: bool,
}

impl SmRegs {
    /// Decode SM `n` from ESC memory.
    pub fn read(mem: &[u8], n: usize) -> Self {
        let b = usize::from(SM_BASE) + 8 * n;
        Self {
            start: u16::from_le_bytes([mem[b], mem[b + 1]]),
            len: u16::from_le_bytes([mem[b + 2], mem[b + 3]]),
            control: mem[b + 4],
            enabled: mem[b + 6] & 0x01 != 0,
        }
    }

    /// Whether the byte address lies in this SM's area.
    pub fn contains(&self, addr: u16) -> bool {
        self.len > 0
            && addr >= self.start
            && u32::from(addr) < u32::from(self.start) + u32::from(self.len)
    }

    /// The last byte of the area (its access completes a buffer).
    pub fn last(&self) -> u16 {
        self.start.wrapping_add(self.len.wrapping_sub(1))
    }

    /// Mailbox mode (control bits 0-1 = 10b) rather than buffered.
    pub fn mailbox(&self) -> bool {
        self.control & 0x03 == 0x02
    }

    /// The EtherCAT side writes this area (control bits 2-3 = 01b).
    pub fn ecat_writes(&self) -> bool {
        (self.control >> 2) & 0x03 == 0x01
    }

    /// The process data watchdog is enabled for this SM (control bit 6).
    pub fn watchdog(&self) -> bool {
        self.control & 0x40 != 0
    }
}

/// One FMMU's registers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct FmmuRegs {
    pub logical: u32,
    pub len: u16,
    pub physical: u16,
    pub read: bool,
    pub write: bool,
}

impl FmmuRegs {
    /// Decode FMMU `n`, `None` if it is disabled or empty.
    pub fn read(mem: &[u8], n: usize) -> Option<Self> {
        let b = usize::from(FMMU_BASE) + 16 * n;
        let f = Self {
            logical: u32::from_le_bytes([mem[b], mem[b + 1], mem[b + 2], mem[b + 3]]),
            len: u16::from_le_bytes([mem[b + 4], mem[b + 5]]),
            physical: u16::from_le_bytes([mem[b + 8], mem[b + 9]]),
            read: mem[b + 11] & 0x01 != 0,
            write: mem[b + 11] & 0x02 != 0,
        };
        (mem[b + 12] & 0x01 != 0 && f.len > 0).then_some(f)
    }
}

/// What one datagram touched on one device; side effects run when the datagram is done.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct AccessLog {
    /// Sync managers whose last byte was written (bit n = SM n).
    pub sm_written_last: u8,
    /// Sync managers whose last byte was read.
    pub sm_read_last: u8,
    /// Sync managers whose configuration registers were written.
    pub sm_config: u8,
    /// SM activation bytes (0x0806+8n) before this datagram, for enable-change detection.
    pub sm_enable_before: u8,
    /// SM1's activate byte (0x080E, holding the repeat request bit) was written.
    pub repeat_written: bool,
    pub al_control: bool,
    pub sii_control: bool,
    pub dc_latch: bool,
    pub system_time: bool,
    /// Bytes written to 0x0910..0x0917, over the current system time.
    pub system_time_value: [u8; 8],
}
