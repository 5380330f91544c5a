//! An emulated EtherCAT SubDevice controller (ESC) chain.
//!
//! Pure: no I/O, no threads, no clock of its own. A caller hands each received Ethernet frame
//! to [`Chain::process_frame`] together with its own monotonic time; the frame is processed in
//! place through every [`SubDevice`] in order (registers, SII EEPROM, AL state machine, sync
//! managers, FMMUs, CoE mailbox, distributed clocks) and the same bytes are the reply.
//!
//! The behaviour follows ETG.1000 and what a MainDevice (ethercrab 0.7.1 in particular) reads
//! back from real ESCs, so that the MainDevice cannot tell the emulation from real drives.
//!
//! Modules: [`frame`] parses frames and datagrams, `registers` holds the register map and the
//! per-access bookkeeping, `sii` generates and serves the EEPROM, `coe` is the mailbox and SDO
//! server, [`od`] the object dictionary, `dc` the distributed clock, `al` the AL state machine,
//! `subdevice` one ESC, and `chain` the line of ESCs.

mod al;
mod chain;
mod coe;
mod dc;
pub mod frame;
pub mod od;
mod registers;
mod sii;
mod subdevice;

pub use chain::Chain;
pub use od::{Access, DataType, ObjectDictionary, PdoDir, SdoAbort};
pub use subdevice::SubDevice;

/// The identity object (SII words 0x08..0x0F, CoE 0x1018).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Identity {
    /// Vendor ID assigned by the EtherCAT Technology Group.
    pub vendor_id: u32,
    /// Product code.
    pub product_code: u32,
    /// Revision number.
    pub revision: u32,
    /// Serial number.
    pub serial: u32,
}

/// Everything needed to build one emulated SubDevice.
#[derive(Debug, Clone)]
pub struct DeviceSpec {
    /// The SII general category's name string: what a MainDevice shows as the device name.
    pub name: String,
    /// Identity written to the SII header.
    pub identity: Identity,
    /// The object dictionary. Must contain the PDO mapping objects (0x1600.., 0x1A00..) and the
    /// assign objects 0x1C12 / 0x1C13 holding the default mapping.
    pub od: ObjectDictionary,
    /// Whether the ESC has distributed clocks (64 bit, SYNC0 capable).
    pub dc_supported: bool,
    /// SM0 / SM1 mailbox size in bytes (clamped to 32..=1024).
    pub mailbox_size: u16,
}

/// EtherCAT application-layer states (register 0x0130 values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlState {
    /// INIT (1).
    Init,
    /// PRE-OPERATIONAL (2).
    PreOp,
    /// BOOTSTRAP (3).
    Bootstrap,
    /// SAFE-OPERATIONAL (4).
    SafeOp,
    /// OPERATIONAL (8).
    Op,
}

impl AlState {
    /// The register encoding.
    pub fn code(self) -> u8 {
        match self {
            AlState::Init => 1,
            AlState::PreOp => 2,
            AlState::Bootstrap => 3,
            AlState::SafeOp => 4,
            AlState::Op => 8,
        }
    }

    /// Decode a register value (low nibble), `None` for unknown states.
    pub fn from_code(code: u8) -> Option<Self> {
        match code & 0x0F {
            1 => Some(AlState::Init),
            2 => Some(AlState::PreOp),
            3 => Some(AlState::Bootstrap),
            4 => Some(AlState::SafeOp),
            8 => Some(AlState::Op),
            _ => None,
        }
    }
}

/// What happened in a SubDevice since the last [`SubDevice::take_events`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Events {
    /// An SM2 (process data outputs) buffer write completed.
    pub outputs_written: bool,
    /// The AL state or its error indication changed.
    pub al_changed: bool,
    /// The MainDevice downloaded an SDO successfully.
    pub sdo_written: bool,
}

/// The active SYNC0 configuration of a SubDevice's distributed clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sync0 {
    /// The first SYNC0 pulse, in the device's system time (register 0x0990).
    pub start_ns: u64,
    /// SYNC0 cycle time (register 0x09A0).
    pub cycle_ns: u32,
}
