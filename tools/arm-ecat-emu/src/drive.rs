//! One emulated CiA 402 servo drive: its object dictionary, its power state machine, the
//! process-data watchdog's reaction, and the conversion between the arm's state and the
//! drive's integers.

use arm_cia402::obj;
use arm_cia402::scaling::Scaling;
use arm_cia402::state::{DriveMachine, State};
use arm_ecat_esc::{
    Access, AlState, DataType, DeviceSpec, Identity, ObjectDictionary, PdoDir, SubDevice,
};

/// Vendor ID of the emulated drives: not an ETG-assigned vendor (the top of the range), so
/// that no real device can be mistaken for one.
pub const VENDOR_ID: u32 = 0xFFFF_A402;
/// Product code of the emulated drive.
pub const PRODUCT_CODE: u32 = 0x0000_0402;

/// Error code (0x603F) of a process-data watchdog expiry (CiA 402: communication, "sync
/// controller": 0x8700 is "sync controller error"; drives commonly report their watchdog so).
pub const ERROR_WATCHDOG: u16 = 0x8700;
/// Error code of the injected fault: "continuous over current (device internal)".
pub const ERROR_OVERCURRENT: u16 = 0x2310;
/// AL status code of a sync manager watchdog.
pub const AL_SM_WATCHDOG: u16 = 0x001B;

/// What one drive's cycle did, for the emulator's log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveEvent {
    /// The process-data watchdog expired: torque off, FAULT, AL state SAFE-OP.
    Watchdog,
    /// The injected fault was raised.
    Fault,
}

/// One joint's drive.
pub struct Drive {
    /// The drive's CiA 402 state machine.
    pub machine: DriveMachine,
    scaling: Scaling,
    max_torque_permille: i16,
    /// The torque the drive applies now [N m, link side].
    pub applied_nm: f64,
    /// The watchdog fired in this OP session (it acts once).
    watchdog_fired: bool,
}

impl Drive {
    /// A drive with `scaling`'s encoders and rated torque, and `max_torque_permille`.
    pub fn new(scaling: Scaling, max_torque_permille: u16) -> Self {
        Self {
            machine: DriveMachine::new(),
            scaling,
            max_torque_permille: max_torque_permille.min(i16::MAX as u16) as i16,
            applied_nm: 0.0,
            watchdog_fired: false,
        }
    }

    /// The SubDevice (ESC + object dictionary) of joint `joint`.
    pub fn subdevice(&self, joint: usize, dc: bool) -> SubDevice {
        let identity = Identity {
            vendor_id: VENDOR_ID,
            product_code: PRODUCT_CODE,
            revision: 1,
            serial: joint as u32 + 1,
        };
        let name = "ARM-ECAT-EMU CST drive".to_owned();
        let mut od = ObjectDictionary::cia402_cst_default(&identity, &name);
        use Access::{ReadOnly as Ro, ReadWrite as Rw};
        let rated_mnm = (self.scaling.rated_torque_nm * 1e3).round() as u32;
        od.add(
            obj::RATED_TORQUE,
            0,
            "Motor rated torque",
            DataType::U32,
            Ro,
            PdoDir::None,
            &rated_mnm.to_le_bytes(),
        );
        od.add(
            obj::MAX_TORQUE,
            0,
            "Max torque",
            DataType::U16,
            Rw,
            PdoDir::Rx,
            &(self.max_torque_permille as u16).to_le_bytes(),
        );
        od.add(
            obj::QUICK_STOP_OPTION,
            0,
            "Quick stop option code",
            DataType::I16,
            Ro,
            PdoDir::None,
            &0i16.to_le_bytes(),
        );
        od.add(
            0x608F,
            0,
            "Position encoder resolution",
            DataType::U8,
            Ro,
            PdoDir::None,
            &[2],
        );
        od.add(
            0x608F,
            1,
            "Encoder increments",
            DataType::U32,
            Ro,
            PdoDir::None,
            &self.scaling.motor_counts_per_rev.to_le_bytes(),
        );
        od.add(
            0x608F,
            2,
            "Motor revolutions",
            DataType::U32,
            Ro,
            PdoDir::None,
            &1u32.to_le_bytes(),
        );
        SubDevice::new(DeviceSpec {
            name,
            identity,
            od,
            dc_supported: dc,
            mailbox_size: 128,
        })
    }

    /// A new session (the bus was brought up again): the drive as after power-up.
    pub fn reset(&mut self) {
        self.machine = DriveMachine::new();
        self.applied_nm = 0.0;
        self.watchdog_fired = false;
    }

    /// The drive's cycle: the controlword and target torque the master last wrote (in OP),
    /// the watchdog, the torque applied until the next cycle.
    pub fn cycle(&mut self, sd: &mut SubDevice, now_ns: u64) -> Option<DriveEvent> {
        let mut event = None;
        if sd.al_state() == AlState::Op && sd.pd_watchdog_expired(now_ns) && !self.watchdog_fired {
            // A real drive's reaction to its sync manager watchdog: torque off (fault
            // reaction), the fault latched, and the ESC's AL state back to SAFE-OP with the
            // watchdog's status code.
            self.watchdog_fired = true;
            self.machine.fault(ERROR_WATCHDOG);
            sd.al_error(AlState::SafeOp, AL_SM_WATCHDOG);
            event = Some(DriveEvent::Watchdog);
        }
        if sd.al_state() == AlState::Op {
            let od = sd.od();
            let cw = od.get_u16(obj::CONTROLWORD, 0).unwrap_or(0);
            self.machine.controlword(cw);
        } else if self.machine.state().torque_on() {
            // Leaving OP takes the drive's enable away (no valid outputs any more).
            self.machine.controlword(0);
        }
        let target = sd.od().get_i16(obj::TARGET_TORQUE, 0).unwrap_or(0);
        let permille = target.clamp(-self.max_torque_permille, self.max_torque_permille);
        self.applied_nm = if self.machine.state().torque_on() {
            self.scaling.torque_nm(permille)
        } else {
            0.0
        };
        event
    }

    /// Raises a drive fault (torque off at once).
    pub fn fault(&mut self, code: u16) -> DriveEvent {
        self.machine.fault(code);
        self.applied_nm = 0.0;
        DriveEvent::Fault
    }

    /// Writes the drive's inputs (the encoders from the arm's `q`, `θ`, `θ̇`) into its object
    /// dictionary and latches them for the next frame.
    pub fn latch(&self, sd: &mut SubDevice, q: f64, theta: f64, theta_dot: f64) {
        let s = &self.scaling;
        let pm = s.torque_permille(self.applied_nm);
        let limited = self.machine.state().torque_on()
            && sd
                .od()
                .get_i16(obj::TARGET_TORQUE, 0)
                .unwrap_or(0)
                .unsigned_abs()
                > self.max_torque_permille.unsigned_abs();
        let od = sd.od_mut();
        // The entries exist (cia402_cst_default); a failed set would be a bug of this file.
        let _ = od.set_u16(obj::STATUSWORD, 0, self.machine.statusword(limited));
        let _ = od.set_i32(obj::POSITION_ACTUAL, 0, s.motor_counts(theta));
        let _ = od.set_i32(obj::VELOCITY_ACTUAL, 0, s.motor_counts_s(theta_dot));
        let _ = od.set_i16(obj::TORQUE_ACTUAL, 0, pm);
        let _ = od.set_i32(obj::ADDITIONAL_POSITION, 1, s.link_counts(q));
        let _ = od.set_u16(obj::ERROR_CODE, 0, self.machine.error_code);
        let _ = od.set_i8(
            obj::MODES_DISPLAY,
            0,
            od.get_i8(obj::MODES_OF_OPERATION, 0).unwrap_or(0),
        );
        sd.latch_inputs();
    }

    /// Whether the drive applies torque.
    pub fn torque_on(&self) -> bool {
        self.machine.state() == State::OperationEnabled
    }
}
