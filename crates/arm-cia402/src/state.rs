//! The CiA 402 power state machine, from both sides.
//!
//! The drive reports its state in the statusword ([`State::from_statusword`]); the master
//! moves it with controlword commands ([`Command`]). [`Enabler`] is the master's walk: from
//! any state to OPERATION ENABLED (resetting a fault on a rising edge of bit 7), or to
//! QUICK STOP / SWITCH ON DISABLED for a stop. [`DriveMachine`] is the drive's side: the
//! transitions the standard allows for each controlword, faults, and when torque is on.

/// A drive's power state (CiA 402, figure "state machine").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Not ready to switch on (self-test after power-up).
    NotReadyToSwitchOn,
    /// Switch on disabled: no high voltage, no torque.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on: high voltage, no torque.
    SwitchedOn,
    /// Operation enabled: the drive applies the target torque.
    OperationEnabled,
    /// Quick stop active: the drive executes its quick stop function.
    QuickStopActive,
    /// Fault reaction active: the drive reacts to a fault.
    FaultReactionActive,
    /// Fault: no torque until a fault reset.
    Fault,
}

/// Statusword bits.
pub mod sw {
    /// Ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Fault.
    pub const FAULT: u16 = 1 << 3;
    /// Voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Quick stop (active low: 0 = a quick stop is active).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Warning.
    pub const WARNING: u16 = 1 << 7;
    /// Remote: the drive follows the controlword.
    pub const REMOTE: u16 = 1 << 9;
    /// Internal limit active (e.g. the torque was clamped to the max torque).
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
}

impl State {
    /// Decodes the state bits of a statusword (the masks of CiA 402's table).
    pub fn from_statusword(word: u16) -> State {
        match (word & 0x4F, word & 0x6F) {
            (0x00, _) => State::NotReadyToSwitchOn,
            (0x40, _) => State::SwitchOnDisabled,
            (0x0F, _) => State::FaultReactionActive,
            (0x08, _) => State::Fault,
            (_, 0x21) => State::ReadyToSwitchOn,
            (_, 0x23) => State::SwitchedOn,
            (_, 0x27) => State::OperationEnabled,
            (_, 0x07) => State::QuickStopActive,
            // Any other pattern is not a state of the standard; a drive in transition may
            // show one for a cycle. Treat it as not ready (no torque).
            _ => State::NotReadyToSwitchOn,
        }
    }

    /// The state bits of the statusword (the other bits are the drive's).
    pub fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021,
            State::SwitchedOn => 0x0023,
            State::OperationEnabled => 0x0027,
            State::QuickStopActive => 0x0007,
            State::FaultReactionActive => 0x000F,
            State::Fault => 0x0008,
        }
    }

    /// Whether the drive applies torque in this state.
    pub fn torque_on(self) -> bool {
        matches!(self, State::OperationEnabled)
    }
}

impl std::fmt::Display for State {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            State::NotReadyToSwitchOn => "NOT READY TO SWITCH ON",
            State::SwitchOnDisabled => "SWITCH ON DISABLED",
            State::ReadyToSwitchOn => "READY TO SWITCH ON",
            State::SwitchedOn => "SWITCHED ON",
            State::OperationEnabled => "OPERATION ENABLED",
            State::QuickStopActive => "QUICK STOP ACTIVE",
            State::FaultReactionActive => "FAULT REACTION ACTIVE",
            State::Fault => "FAULT",
        })
    }
}

/// Controlword commands (CiA 402, table "device control commands").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Shutdown: to READY TO SWITCH ON.
    Shutdown,
    /// Switch on: to SWITCHED ON.
    SwitchOn,
    /// Switch on and enable operation: to OPERATION ENABLED.
    EnableOperation,
    /// Disable operation: OPERATION ENABLED to SWITCHED ON (torque off).
    DisableOperation,
    /// Disable voltage: to SWITCH ON DISABLED.
    DisableVoltage,
    /// Quick stop: to QUICK STOP ACTIVE (from OPERATION ENABLED), else SWITCH ON DISABLED.
    QuickStop,
    /// Fault reset (acts on the rising edge of bit 7).
    FaultReset,
}

impl Command {
    /// The controlword for the command.
    pub fn controlword(self) -> u16 {
        match self {
            Command::Shutdown => 0x0006,
            Command::SwitchOn => 0x0007,
            Command::EnableOperation => 0x000F,
            Command::DisableOperation => 0x0007,
            Command::DisableVoltage => 0x0000,
            Command::QuickStop => 0x0002,
            Command::FaultReset => 0x0080,
        }
    }
}

/// The master's walk: what to write to reach `goal` from the drive's reported state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Goal {
    /// OPERATION ENABLED (resetting a fault on the way).
    Enabled,
    /// SWITCHED ON: ready, high voltage, no torque (a drive waiting for the loop to start).
    SwitchedOn,
    /// A stop through QUICK STOP ACTIVE (the drive's quick stop function removes torque),
    /// ending in SWITCH ON DISABLED; a faulted drive stays faulted.
    QuickStop,
}

/// The master side of the power state machine for one drive.
///
/// A fault reset is a rising edge of controlword bit 7, so a faulted drive sees the reset
/// command only after a cycle without it; [`Enabler::controlword`] alternates accordingly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Enabler {
    last: u16,
}

impl Enabler {
    /// The controlword to write this cycle, given the drive's statusword and the goal.
    pub fn controlword(&mut self, statusword: u16, goal: Goal) -> u16 {
        let state = State::from_statusword(statusword);
        let cmd = match goal {
            Goal::Enabled => match state {
                State::Fault if self.last & 0x80 != 0 => Command::DisableVoltage,
                State::Fault => Command::FaultReset,
                State::FaultReactionActive | State::NotReadyToSwitchOn => Command::DisableVoltage,
                State::SwitchOnDisabled => Command::Shutdown,
                State::ReadyToSwitchOn => Command::SwitchOn,
                State::SwitchedOn | State::OperationEnabled => Command::EnableOperation,
                // Leaving a quick stop goes through SWITCH ON DISABLED (transition 12).
                State::QuickStopActive => Command::DisableVoltage,
            },
            Goal::SwitchedOn => match state {
                State::Fault if self.last & 0x80 != 0 => Command::DisableVoltage,
                State::Fault => Command::FaultReset,
                State::SwitchOnDisabled => Command::Shutdown,
                State::ReadyToSwitchOn | State::SwitchedOn => Command::SwitchOn,
                State::OperationEnabled => Command::DisableOperation,
                _ => Command::DisableVoltage,
            },
            Goal::QuickStop => match state {
                State::OperationEnabled | State::QuickStopActive => Command::QuickStop,
                _ => Command::DisableVoltage,
            },
        };
        self.last = cmd.controlword();
        self.last
    }
}

/// The drive side: its state, driven by controlwords and faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveMachine {
    state: State,
    last_controlword: u16,
    /// The code of the last fault (0x603F), 0 after a reset.
    pub error_code: u16,
}

impl Default for DriveMachine {
    fn default() -> Self {
        Self::new()
    }
}

impl DriveMachine {
    /// A drive after its power-up self-test (SWITCH ON DISABLED; transition 1).
    pub fn new() -> Self {
        Self {
            state: State::SwitchOnDisabled,
            last_controlword: 0,
            error_code: 0,
        }
    }

    /// The state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Applies a controlword (transitions 2-16). The quick stop option is "disable drive
    /// function" (0x605A = 0): QUICK STOP ACTIVE removes torque at once and goes on to
    /// SWITCH ON DISABLED at the next controlword that does not hold the quick stop.
    pub fn controlword(&mut self, cw: u16) {
        let rising_reset = cw & 0x80 != 0 && self.last_controlword & 0x80 == 0;
        self.last_controlword = cw;
        if self.state == State::Fault {
            if rising_reset {
                self.state = State::SwitchOnDisabled; // transition 15
                self.error_code = 0;
            }
            return;
        }
        if self.state == State::FaultReactionActive {
            return;
        }
        if cw & 0x80 != 0 {
            return; // a reset held high outside FAULT is no command
        }
        let enable_voltage = cw & 0x02 != 0;
        let quick_stop = cw & 0x04 == 0; // active low
        let switch_on = cw & 0x01 != 0;
        let enable_op = cw & 0x08 != 0;
        use State::*;
        self.state = match self.state {
            NotReadyToSwitchOn => NotReadyToSwitchOn,
            _ if !enable_voltage => SwitchOnDisabled, // 7, 9, 10, 12
            QuickStopActive if quick_stop => QuickStopActive,
            QuickStopActive => SwitchOnDisabled, // 12 (quick stop option 0)
            OperationEnabled if quick_stop => QuickStopActive, // 11
            _ if quick_stop => SwitchOnDisabled, // 7, 10
            SwitchOnDisabled => ReadyToSwitchOn, // 2 (shutdown: 0b0110)
            ReadyToSwitchOn if switch_on && enable_op => OperationEnabled, // 3 + 4
            ReadyToSwitchOn if switch_on => SwitchedOn, // 3
            ReadyToSwitchOn => ReadyToSwitchOn,
            SwitchedOn if !switch_on => ReadyToSwitchOn, // 6
            SwitchedOn if enable_op => OperationEnabled, // 4
            SwitchedOn => SwitchedOn,
            OperationEnabled if !switch_on => ReadyToSwitchOn, // 8
            OperationEnabled if !enable_op => SwitchedOn,      // 5
            OperationEnabled => OperationEnabled,
            s @ (FaultReactionActive | Fault) => s,
        };
    }

    /// A fault (transition 13, then 14 once the reaction is done: here at once, the
    /// reaction being "torque off").
    pub fn fault(&mut self, code: u16) {
        self.state = State::Fault;
        self.error_code = code;
    }

    /// The statusword: the state bits, voltage enabled when switched on, remote, and the
    /// internal-limit bit when the torque was clamped.
    pub fn statusword(&self, limited: bool) -> u16 {
        let mut w = self.state.statusword_bits() | sw::REMOTE;
        if matches!(
            self.state,
            State::SwitchedOn | State::OperationEnabled | State::QuickStopActive
        ) {
            w |= sw::VOLTAGE_ENABLED;
        }
        if limited && self.state.torque_on() {
            w |= sw::INTERNAL_LIMIT;
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    #[test]
    fn every_state_round_trips_through_its_statusword_with_any_other_bits() {
        for s in ALL {
            for extra in [0u16, 0x0010, 0x0080, 0x0200, 0x0400, 0x0800, 0xFF00] {
                let w = s.statusword_bits() | (extra & !0x006F);
                assert_eq!(State::from_statusword(w), s, "{s} with {extra:#06x}");
            }
        }
        // The statusword of a real drive in OPERATION ENABLED (voltage, remote, target reached).
        assert_eq!(State::from_statusword(0x1637), State::OperationEnabled);
        assert_eq!(State::from_statusword(0x0250), State::SwitchOnDisabled);
        assert_eq!(State::from_statusword(0x0218), State::Fault);
    }

    /// The master's walk drives the drive's machine to OPERATION ENABLED from every state
    /// it can be left in, within a few cycles, a fault included.
    #[test]
    fn the_enabler_reaches_operation_enabled_from_fault_and_from_a_quick_stop() {
        for start in ["fresh", "fault", "quick stop", "enabled"] {
            let mut d = DriveMachine::new();
            let mut m = Enabler::default();
            match start {
                "fault" => d.fault(0x2310),
                "quick stop" | "enabled" => {
                    for _ in 0..4 {
                        d.controlword(m.controlword(d.statusword(false), Goal::Enabled));
                    }
                    assert_eq!(d.state(), State::OperationEnabled);
                    if start == "quick stop" {
                        d.controlword(Command::QuickStop.controlword());
                        assert_eq!(d.state(), State::QuickStopActive);
                    }
                }
                _ => {}
            }
            let mut cycles = 0;
            while d.state() != State::OperationEnabled {
                d.controlword(m.controlword(d.statusword(false), Goal::Enabled));
                cycles += 1;
                assert!(cycles <= 6, "{start}: stuck in {}", d.state());
            }
            assert_eq!(d.error_code, 0, "{start}");
        }
    }

    #[test]
    fn the_enabler_parks_a_drive_switched_on_and_enables_it_in_one_step() {
        let mut d = DriveMachine::new();
        let mut m = Enabler::default();
        d.fault(0x2310);
        for _ in 0..6 {
            d.controlword(m.controlword(d.statusword(false), Goal::SwitchedOn));
        }
        assert_eq!(d.state(), State::SwitchedOn);
        assert!(!d.state().torque_on());
        d.controlword(m.controlword(d.statusword(false), Goal::Enabled));
        assert_eq!(
            d.state(),
            State::OperationEnabled,
            "one controlword from SWITCHED ON"
        );
        d.controlword(m.controlword(d.statusword(false), Goal::SwitchedOn));
        assert_eq!(d.state(), State::SwitchedOn, "disable operation");
    }

    #[test]
    fn a_quick_stop_removes_torque_at_once_and_ends_switch_on_disabled() {
        let mut d = DriveMachine::new();
        let mut m = Enabler::default();
        for _ in 0..4 {
            d.controlword(m.controlword(d.statusword(false), Goal::Enabled));
        }
        assert!(d.state().torque_on());
        d.controlword(m.controlword(d.statusword(false), Goal::QuickStop));
        assert_eq!(d.state(), State::QuickStopActive);
        assert!(!d.state().torque_on());
        assert_eq!(
            d.statusword(false) & sw::QUICK_STOP,
            0,
            "quick stop bit is active low"
        );
        d.controlword(Command::DisableVoltage.controlword());
        assert_eq!(d.state(), State::SwitchOnDisabled);
    }

    #[test]
    fn a_held_reset_resets_once_and_a_fault_ignores_other_commands() {
        let mut d = DriveMachine::new();
        d.fault(0x7500);
        d.controlword(Command::EnableOperation.controlword());
        assert_eq!(d.state(), State::Fault);
        d.controlword(0x0080);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        d.fault(0x7500);
        d.controlword(0x0080); // still high: no rising edge
        assert_eq!(d.state(), State::Fault);
    }
}
