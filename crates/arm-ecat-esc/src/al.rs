//! The AL state machine: requests written to AL control (0x0120) are checked like a real
//! ESC + firmware does (mailbox SMs for PreOp, process data SMs against the assigned PDO
//! mapping for SafeOp) and reflected in AL status (0x0130) and AL status code (0x0134).

use crate::registers::{self as reg, SmRegs};
use crate::sii::{SM0_CONTROL, SM1_CONTROL, SM2_CONTROL, SM3_CONTROL};
use crate::{dc, AlState, SubDevice};

/// AL status codes (ETG.1000.6 Table 11) used here.
pub(crate) mod code {
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    pub const UNKNOWN_STATE: u16 = 0x0012;
    pub const BOOTSTRAP_NOT_SUPPORTED: u16 = 0x0013;
    pub const INVALID_MAILBOX_CONFIG: u16 = 0x0016;
    pub const INVALID_OUTPUT_CONFIG: u16 = 0x001D;
    pub const INVALID_INPUT_CONFIG: u16 = 0x001E;
    pub const INVALID_OUTPUT_MAPPING: u16 = 0x0025;
    pub const INVALID_INPUT_MAPPING: u16 = 0x0024;
    pub const INVALID_DC_SYNC: u16 = 0x0030;
}

impl SubDevice {
    /// The application reports an error: the AL state drops to `to` with the error indication
    /// bit and `status_code` (e.g. 0x001B sync manager watchdog), as ESC + firmware do.
    pub fn al_error(&mut self, to: AlState, status_code: u16) {
        self.enter(to);
        self.set_status(to, true, status_code);
    }

    fn set_status(&mut self, state: AlState, error: bool, status_code: u16) {
        let status = u16::from(state.code()) | if error { 0x10 } else { 0 };
        let old = (self.get16(reg::AL_STATUS), self.get16(reg::AL_STATUS_CODE));
        let a = usize::from(reg::AL_STATUS);
        self.mem[a..a + 2].copy_from_slice(&status.to_le_bytes());
        let c = usize::from(reg::AL_STATUS_CODE);
        self.mem[c..c + 2].copy_from_slice(&status_code.to_le_bytes());
        if old != (status, status_code) {
            self.events.al_changed = true;
        }
    }

    fn enter(&mut self, to: AlState) {
        if to != self.state {
            self.events.al_changed = true;
        }
        if !matches!(to, AlState::SafeOp | AlState::Op) {
            self.last_outputs_ns = None;
        }
        if to == AlState::Init {
            self.mailbox.reset();
        }
        self.state = to;
    }

    /// Handle a write to AL control.
    pub(crate) fn al_request(&mut self) {
        let ctl = self.get16(reg::AL_CONTROL);
        let ack = ctl & 0x10 != 0;
        let error = self.get16(reg::AL_STATUS) & 0x10 != 0;
        if error && !ack {
            // An error indication must be acknowledged before any further transition.
            return;
        }
        let current = self.state;
        let Some(target) = AlState::from_code(ctl as u8) else {
            self.set_status(current, true, code::UNKNOWN_STATE);
            return;
        };
        match self.check_transition(current, target) {
            Ok(()) => {
                self.enter(target);
                self.set_status(target, false, 0);
            }
            Err(c) => self.set_status(current, true, c),
        }
    }

    fn check_transition(&mut self, from: AlState, to: AlState) -> Result<(), u16> {
        use AlState::*;
        match (from, to) {
            (a, b) if a == b => Ok(()),
            (_, Init) => Ok(()),
            (Init, PreOp) => self.check_mailbox_sms(),
            (Init, Bootstrap) => Err(code::BOOTSTRAP_NOT_SUPPORTED),
            (PreOp, SafeOp) => self.check_process_data(),
            (SafeOp, Op) | (SafeOp | Op, PreOp) | (Op, SafeOp) => Ok(()),
            _ => Err(code::INVALID_STATE_CHANGE),
        }
    }

    fn check_mailbox_sms(&self) -> Result<(), u16> {
        let l = self.layout;
        let ok = |sm: SmRegs, start: u16, control: u8| {
            sm.enabled
                && sm.start == start
                && sm.len == l.mbx_size
                && sm.control & 0x0F == control & 0x0F
        };
        let sm0 = SmRegs::read(&self.mem, 0);
        let sm1 = SmRegs::read(&self.mem, 1);
        if ok(sm0, l.mbx_out, SM0_CONTROL) && ok(sm1, l.mbx_in, SM1_CONTROL) {
            Ok(())
        } else {
            Err(code::INVALID_MAILBOX_CONFIG)
        }
    }

    /// PreOp → SafeOp: SM2/SM3 must match the assigned mapping's sizes and the SII layout;
    /// then the mapping is frozen for the cyclic path and the first inputs are latched.
    fn check_process_data(&mut self) -> Result<(), u16> {
        let rx = self
            .od
            .mapped_objects(0x1C12)
            .map_err(|_| code::INVALID_OUTPUT_MAPPING)?;
        let tx = self
            .od
            .mapped_objects(0x1C13)
            .map_err(|_| code::INVALID_INPUT_MAPPING)?;
        let out_len: usize = rx.iter().map(|m| m.len).sum();
        let in_len: usize = tx.iter().map(|m| m.len).sum();
        let ok = |sm: SmRegs, start: u16, len: usize, control: u8| {
            if len == 0 {
                return !sm.enabled || sm.len == 0;
            }
            sm.enabled
                && sm.start == start
                && usize::from(sm.len) == len
                && sm.control & 0x0F == control & 0x0F
        };
        let (l, sm2, sm3) = (
            self.layout,
            SmRegs::read(&self.mem, 2),
            SmRegs::read(&self.mem, 3),
        );
        if !ok(sm2, l.outputs, out_len, SM2_CONTROL) {
            return Err(code::INVALID_OUTPUT_CONFIG);
        }
        if !ok(sm3, l.inputs, in_len, SM3_CONTROL) {
            return Err(code::INVALID_INPUT_CONFIG);
        }
        if self.dc && dc::invalid_sync_config(&self.mem) {
            return Err(code::INVALID_DC_SYNC);
        }
        self.rx_map = rx;
        self.tx_map = tx;
        self.outputs.clear();
        self.latch_inputs();
        Ok(())
    }
}
