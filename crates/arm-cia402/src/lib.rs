//! `arm-cia402`: the CiA 402 drive profile (IEC 61800-7-201) as data and pure functions, for
//! both ends of the bus: the EtherCAT driver (`arm-driver-ethercat`, the master side) and the
//! emulated drive (`arm-ecat-emu`, the drive side). No I/O, no clocks.
//!
//! - [`obj`]: the object indices the stack uses, and the cyclic synchronous torque mode.
//! - [`state`]: the power state machine: decoding the statusword, the controlword commands,
//!   the master's walk to OPERATION ENABLED ([`state::Enabler`]) and the drive's own
//!   transitions ([`state::DriveMachine`]).
//! - [`scaling`]: encoder counts and per-mille torques to and from the model's radians and
//!   newton metres ([`scaling::Scaling`]).
//! - [`pdo`]: the process-data layout both ends agree on (cyclic synchronous torque with a
//!   load-side encoder), and its byte codec.

pub mod pdo;
pub mod scaling;
pub mod state;

/// Object dictionary indices (CiA 301 / CiA 402) the stack reads, writes or maps.
pub mod obj {
    /// Device type (u32): profile 402 in the low word.
    pub const DEVICE_TYPE: u16 = 0x1000;
    /// Identity object (vendor, product, revision, serial).
    pub const IDENTITY: u16 = 0x1018;
    /// First RxPDO mapping (master → drive).
    pub const RX_PDO_MAPPING: u16 = 0x1600;
    /// First TxPDO mapping (drive → master).
    pub const TX_PDO_MAPPING: u16 = 0x1A00;
    /// Sync manager 2 (outputs) PDO assignment.
    pub const SM2_ASSIGN: u16 = 0x1C12;
    /// Sync manager 3 (inputs) PDO assignment.
    pub const SM3_ASSIGN: u16 = 0x1C13;
    /// Error code (u16): the last fault's CiA 402 / EMCY code.
    pub const ERROR_CODE: u16 = 0x603F;
    /// Controlword (u16).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (u16).
    pub const STATUSWORD: u16 = 0x6041;
    /// Quick stop option code (i16).
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Modes of operation (i8).
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display (i8).
    pub const MODES_DISPLAY: u16 = 0x6061;
    /// Position actual value (i32, motor encoder counts).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Velocity actual value (i32, motor encoder counts per second).
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Target torque (i16, per mille of the rated torque).
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Max torque (u16, per mille of the rated torque).
    pub const MAX_TORQUE: u16 = 0x6072;
    /// Motor rated torque (u32, mN m).
    pub const RATED_TORQUE: u16 = 0x6076;
    /// Torque actual value (i16, per mille of the rated torque).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Additional position actual value (array of i32; sub 1 = the second encoder).
    pub const ADDITIONAL_POSITION: u16 = 0x60E4;
    /// Supported drive modes (u32 bit field).
    pub const SUPPORTED_MODES: u16 = 0x6502;

    /// Modes of operation: cyclic synchronous torque.
    pub const MODE_CST: i8 = 10;
    /// 0x6502 bit of cyclic synchronous torque.
    pub const SUPPORTS_CST: u32 = 1 << 9;
    /// 0x1000's low word for a CiA 402 drive.
    pub const PROFILE_402: u32 = 402;
}
