//! One emulated ESC: its memory (registers + process RAM), how datagrams address and access
//! it, sync manager protection of the mailbox and process data areas, FMMU mapping of logical
//! datagrams, and the public application-side interface.

use crate::coe::Mailbox;
use crate::frame::{cmd, Datagram};
use crate::od::{MappedObject, ObjectDictionary, MAX_PDO_BYTES};
use crate::registers::{self as reg, AccessLog, FmmuRegs, SmRegs, FMMU_COUNT, SM_COUNT};
use crate::sii::{self, Layout};
use crate::{dc, AlState, DeviceSpec, Events, Identity, Sync0};

/// One emulated EtherCAT SubDevice (ESC + the firmware parts a MainDevice can observe).
#[derive(Debug, Clone)]
pub struct SubDevice {
    pub(crate) name: String,
    pub(crate) identity: Identity,
    pub(crate) od: ObjectDictionary,
    pub(crate) dc: bool,
    pub(crate) layout: Layout,
    pub(crate) mem: Vec<u8>,
    pub(crate) eeprom: Vec<u8>,
    pub(crate) state: AlState,
    pub(crate) mailbox: Mailbox,
    pub(crate) rx_map: Vec<MappedObject>,
    pub(crate) tx_map: Vec<MappedObject>,
    /// The last completed SM2 buffer.
    pub(crate) outputs: Vec<u8>,
    pub(crate) last_outputs_ns: Option<u64>,
    pub(crate) events: Events,
    /// Local time the current frame reaches this device (forward direction).
    pub(crate) now: u64,
    /// Local time the current frame comes back through port 1, if port 1 is open.
    pub(crate) return_ns: Option<u64>,
}

impl SubDevice {
    /// Power up a SubDevice: registers at their reset values, EEPROM generated from `spec`,
    /// AL state Init. A lone device is the last one of its line until put into a [`crate::Chain`].
    pub fn new(spec: DeviceSpec) -> Self {
        let layout = Layout::new(spec.mailbox_size);
        let eeprom = sii::build(&spec, &layout);
        let mut dev = Self {
            name: spec.name,
            identity: spec.identity,
            od: spec.od,
            dc: spec.dc_supported,
            layout,
            mem: vec![0; reg::MEM_SIZE],
            eeprom,
            state: AlState::Init,
            mailbox: Mailbox::default(),
            rx_map: Vec::new(),
            tx_map: Vec::new(),
            outputs: Vec::with_capacity(MAX_PDO_BYTES),
            last_outputs_ns: None,
            events: Events::default(),
            now: 0,
            return_ns: None,
        };
        dev.reset_registers();
        dev.set_last(true);
        dev
    }

    fn put16(&mut self, at: u16, v: u16) {
        let a = usize::from(at);
        self.mem[a..a + 2].copy_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn get16(&self, at: u16) -> u16 {
        let a = usize::from(at);
        u16::from_le_bytes([self.mem[a], self.mem[a + 1]])
    }

    fn reset_registers(&mut self) {
        self.mem[usize::from(reg::TYPE)] = 0x11;
        self.mem[1] = 0x02;
        self.put16(0x0002, 0x0001);
        self.mem[usize::from(reg::FMMU_COUNT_REG)] = FMMU_COUNT as u8;
        self.mem[usize::from(reg::SM_COUNT_REG)] = SM_COUNT as u8;
        self.mem[usize::from(reg::RAM_SIZE_REG)] = 4;
        // Ports 0 and 1 MII, 2 and 3 not implemented.
        self.mem[usize::from(reg::PORT_DESC)] = 0x0F;
        // FMMU bit operations; DC: supported, 64 bit, enhanced DC SYNC.
        let features = if self.dc {
            0x0001 | 0x0004 | 0x0008 | 0x0100
        } else {
            0x0001
        };
        self.put16(reg::FEATURES, features);
        let alias = u16::from_le_bytes([self.eeprom[8], self.eeprom[9]]);
        self.put16(reg::STATION_ALIAS, alias);
        self.put16(reg::AL_STATUS, u16::from(AlState::Init.code()));
        self.mem[usize::from(reg::PDI_CONTROL)] = 0x05;
        self.put16(reg::WD_DIVIDER, 0x09C2);
        self.put16(reg::WD_PDI, 0x03E8);
        self.put16(reg::WD_PD, 0x03E8);
        self.put16(reg::WD_STATUS, 0x0001);
        self.put16(reg::SII_CONTROL, 0x0040);
    }

    /// DL status for a line: port 0 open with link and communication; port 1 likewise unless
    /// this is the last device (then its loop is closed); ports 2 and 3 closed.
    pub(crate) fn set_last(&mut self, last: bool) {
        let mut v: u16 = 0x0003 | 0x0010 | (1 << 9) | (1 << 12) | (1 << 14);
        v |= if last { 1 << 10 } else { 0x0020 | (1 << 11) };
        self.put16(reg::DL_STATUS, v);
    }

    /// The object dictionary.
    pub fn od(&self) -> &ObjectDictionary {
        &self.od
    }

    /// The object dictionary, for the application.
    pub fn od_mut(&mut self) -> &mut ObjectDictionary {
        &mut self.od
    }

    /// The SII name string.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The identity in the SII header.
    pub fn identity(&self) -> Identity {
        self.identity
    }

    /// The current AL state.
    pub fn al_state(&self) -> AlState {
        self.state
    }

    /// The AL status code register (0x0134).
    pub fn al_status_code(&self) -> u16 {
        self.get16(reg::AL_STATUS_CODE)
    }

    /// The configured station address (register 0x0010).
    pub fn configured_address(&self) -> u16 {
        self.get16(reg::STATION_ADDR)
    }

    /// The generated SII EEPROM image.
    pub fn eeprom(&self) -> &[u8] {
        &self.eeprom
    }

    /// Read ESC memory (registers and process RAM) as the firmware sees it; `None` if out of range.
    pub fn memory(&self, addr: u16, len: usize) -> Option<&[u8]> {
        self.mem.get(usize::from(addr)..usize::from(addr) + len)
    }

    /// Take (and clear) what happened since the last call.
    pub fn take_events(&mut self) -> Events {
        std::mem::take(&mut self.events)
    }

    /// Copy the TxPDO-mapped objects from the dictionary into the SM3 buffer the next read
    /// returns (mapping as assigned when the device entered SafeOp; the assigned default
    /// mapping before that).
    pub fn latch_inputs(&mut self) {
        if !matches!(self.state, AlState::SafeOp | AlState::Op) {
            self.tx_map = self.od.mapped_objects(0x1C13).unwrap_or_default();
        }
        let base = usize::from(self.layout.inputs);
        for m in &self.tx_map {
            if let Some(src) = self.od.read(m.index, m.sub) {
                let n = src.len().min(m.len);
                self.mem[base + m.offset..base + m.offset + n].copy_from_slice(&src[..n]);
            }
        }
    }

    /// The process data watchdog time in ns: 0x0420 × (divider 0x0400 + 2) × 40 ns; 0 when the
    /// SM2 watchdog is disabled.
    pub fn pd_watchdog_ns(&self) -> u64 {
        let sm2 = SmRegs::read(&self.mem, 2);
        if !sm2.watchdog() {
            return 0;
        }
        let div = u64::from(self.get16(reg::WD_DIVIDER)) + 2;
        u64::from(self.get16(reg::WD_PD)) * div * 40
    }

    /// Whether the process data watchdog has expired at local time `now_ns`: in SafeOp/Op,
    /// after a first SM2 write, no SM2 write for at least the watchdog time.
    pub fn pd_watchdog_expired(&self, now_ns: u64) -> bool {
        let wd = self.pd_watchdog_ns();
        let pd_state = matches!(self.state, AlState::SafeOp | AlState::Op);
        match self.last_outputs_ns {
            Some(last) if pd_state && wd > 0 => now_ns.saturating_sub(last) >= wd,
            _ => false,
        }
    }

    /// Local time of the last completed SM2 write.
    pub fn last_outputs_ns(&self) -> Option<u64> {
        self.last_outputs_ns
    }

    /// The last outputs the MainDevice wrote (the SM2 buffer), whatever the AL state.
    pub fn outputs(&self) -> &[u8] {
        &self.outputs
    }

    /// The active SYNC0 configuration, `None` if SYNC0 is not active (or DC not supported).
    pub fn sync0(&self) -> Option<Sync0> {
        if !self.dc {
            return None;
        }
        dc::sync0(&self.mem)
    }

    /// The device's system time at local time `local_ns` (local + offset 0x0920).
    pub fn system_time_ns(&self, local_ns: u64) -> u64 {
        dc::system_time(&self.mem, local_ns)
    }

    /// Called by the chain before the datagrams of a frame: this device's receive times, and
    /// registers computed from time (system time, watchdog status).
    pub(crate) fn begin_frame(&mut self, forward_ns: u64, return_ns: Option<u64>) {
        self.now = forward_ns;
        self.return_ns = return_ns;
        if self.dc {
            dc::refresh(&mut self.mem, forward_ns);
        }
        let ok = u16::from(!self.pd_watchdog_expired(forward_ns));
        self.put16(reg::WD_STATUS, ok);
    }

    /// Execute one datagram on this device.
    pub(crate) fn process(&mut self, frame: &mut [u8], dg: Datagram) {
        let c = dg.command(frame);
        let adp = dg.adp(frame);
        let inc = match c {
            cmd::APRD | cmd::APWR | cmd::APRW | cmd::ARMW => {
                dg.set_adp(frame, adp.wrapping_add(1));
                self.addressed(frame, dg, c, adp == 0)
            }
            cmd::FPRD | cmd::FPWR | cmd::FPRW | cmd::FRMW => {
                self.addressed(frame, dg, c, adp == self.configured_address())
            }
            cmd::BRD | cmd::BWR | cmd::BRW => {
                dg.set_adp(frame, adp.wrapping_add(1));
                let (r, w) = (c != cmd::BWR, c != cmd::BRD);
                self.physical(frame, dg, r, w, true)
            }
            cmd::LRD | cmd::LWR | cmd::LRW => self.logical(frame, dg, c),
            _ => 0,
        };
        if inc > 0 {
            dg.add_wkc(frame, inc);
        }
    }

    fn addressed(&mut self, frame: &mut [u8], dg: Datagram, c: u8, hit: bool) -> u16 {
        match (c, hit) {
            (cmd::APRD | cmd::FPRD, true) => self.physical(frame, dg, true, false, false),
            (cmd::APWR | cmd::FPWR, true) => self.physical(frame, dg, false, true, false),
            (cmd::APRW | cmd::FPRW, true) => self.physical(frame, dg, true, true, false),
            // Read-multiple-write: the addressed device reads, every other one writes.
            (cmd::ARMW | cmd::FRMW, true) => self.physical(frame, dg, true, false, false),
            (cmd::ARMW | cmd::FRMW, false) => self.physical(frame, dg, false, true, false).min(1),
            _ => 0,
        }
    }

    /// A physical (register/RAM) access; returns the WKC increment.
    fn physical(
        &mut self,
        frame: &mut [u8],
        dg: Datagram,
        read: bool,
        write: bool,
        or: bool,
    ) -> u16 {
        let mut log = self.begin_access();
        let (ado, data) = (u32::from(dg.ado(frame)), dg.data());
        let (mut r_ok, mut w_ok) = (false, false);
        for i in 0..dg.len {
            let Ok(addr) = u16::try_from(ado + i as u32) else {
                break;
            };
            let orig = frame[data + i];
            if read {
                if let Some(v) = self.read_byte(addr, &mut log) {
                    frame[data + i] = if or { orig | v } else { v };
                    r_ok = true;
                }
            }
            if write && self.write_byte(addr, orig, &mut log) {
                w_ok = true;
            }
        }
        self.finish_access(&log);
        match (read, write) {
            (true, true) => u16::from(r_ok) + 2 * u16::from(w_ok),
            (true, false) => u16::from(r_ok),
            _ => u16::from(w_ok),
        }
    }

    /// A logical access through the FMMUs: writes (from the data as received) first, then reads.
    fn logical(&mut self, frame: &mut [u8], dg: Datagram, c: u8) -> u16 {
        let mut log = self.begin_access();
        let start = u64::from(dg.logical(frame));
        let end = start + dg.len as u64;
        let (mut r_ok, mut w_ok) = (false, false);
        for pass_write in [true, false] {
            if (pass_write && c == cmd::LRD) || (!pass_write && c == cmd::LWR) {
                continue;
            }
            for n in 0..FMMU_COUNT {
                let Some(f) = FmmuRegs::read(&self.mem, n) else {
                    continue;
                };
                if (pass_write && !f.write) || (!pass_write && !f.read) {
                    continue;
                }
                let (fs, fe) = (
                    u64::from(f.logical),
                    u64::from(f.logical) + u64::from(f.len),
                );
                for l in start.max(fs)..end.min(fe) {
                    let Ok(phys) = u16::try_from(u64::from(f.physical) + (l - fs)) else {
                        break;
                    };
                    let at = dg.data() + (l - start) as usize;
                    if pass_write {
                        w_ok |= self.write_byte(phys, frame[at], &mut log);
                    } else if let Some(v) = self.read_byte(phys, &mut log) {
                        frame[at] = v;
                        r_ok = true;
                    }
                }
            }
        }
        self.finish_access(&log);
        let write_inc = if c == cmd::LRW { 2 } else { 1 };
        u16::from(r_ok) + write_inc * u16::from(w_ok)
    }

    fn begin_access(&mut self) -> AccessLog {
        if self.dc {
            dc::refresh(&mut self.mem, self.now);
        }
        let mut log = AccessLog::default();
        let t = usize::from(reg::DC_SYSTEM_TIME);
        log.system_time_value.copy_from_slice(&self.mem[t..t + 8]);
        for n in 0..SM_COUNT {
            if SmRegs::read(&self.mem, n).enabled {
                log.sm_enable_before |= 1 << n;
            }
        }
        log
    }

    /// The enabled sync manager whose area holds `addr`.
    fn sm_at(&self, addr: u16) -> Option<(usize, SmRegs)> {
        (0..SM_COUNT)
            .map(|n| (n, SmRegs::read(&self.mem, n)))
            .find(|(_, sm)| sm.enabled && sm.contains(addr))
    }

    /// Whether the firmware has the SM's PDI side active (mailbox from PreOp, process data from
    /// SafeOp); the ESC ignores EtherCAT accesses to deactivated SMs.
    fn sm_active(&self, sm: &SmRegs) -> bool {
        match self.state {
            AlState::Init | AlState::Bootstrap => false,
            AlState::PreOp => sm.mailbox(),
            AlState::SafeOp | AlState::Op => true,
        }
    }

    fn read_byte(&mut self, addr: u16, log: &mut AccessLog) -> Option<u8> {
        if !reg::exists(addr, self.dc) {
            return None;
        }
        if addr >= reg::RAM_START {
            if let Some((n, sm)) = self.sm_at(addr) {
                let readable = !sm.ecat_writes() && (!sm.mailbox() || self.mailbox.in_full);
                if !readable || !self.sm_active(&sm) {
                    return None;
                }
                if addr == sm.last() {
                    log.sm_read_last |= 1 << n;
                }
            }
        }
        Some(self.mem[usize::from(addr)])
    }

    fn write_byte(&mut self, addr: u16, v: u8, log: &mut AccessLog) -> bool {
        if !reg::exists(addr, self.dc) {
            return false;
        }
        if addr >= reg::RAM_START {
            return self.ram_write(addr, v, log);
        }
        if !reg::writable(addr) {
            return false;
        }
        self.register_write(addr, v, log)
    }

    fn ram_write(&mut self, addr: u16, v: u8, log: &mut AccessLog) -> bool {
        if let Some((n, sm)) = self.sm_at(addr) {
            let writable = sm.ecat_writes() && (!sm.mailbox() || !self.mailbox.out_full);
            if !writable || !self.sm_active(&sm) {
                return false;
            }
            if addr == sm.last() {
                log.sm_written_last |= 1 << n;
            }
        }
        self.mem[usize::from(addr)] = v;
        true
    }

    fn register_write(&mut self, addr: u16, v: u8, log: &mut AccessLog) -> bool {
        match addr {
            0x0120..=0x0121 => log.al_control = true,
            0x0300..=0x0313 => {
                // Error counters: any write clears.
                self.mem[usize::from(addr)] = 0;
                return true;
            }
            0x0502..=0x0503 => log.sii_control = true,
            0x0800..=0x08FF => {
                let (n, off) = (
                    usize::from(addr - reg::SM_BASE) / 8,
                    (addr - reg::SM_BASE) % 8,
                );
                // Start, length and control are locked while the SM is enabled.
                if off < 6 && SmRegs::read(&self.mem, n).enabled {
                    return true;
                }
                log.sm_config |= 1 << n;
                if n == 1 && off == 6 {
                    log.repeat_written = true;
                }
            }
            0x0900..=0x0903 => {
                log.dc_latch = true;
                return true;
            }
            0x0910..=0x0917 => {
                log.system_time = true;
                log.system_time_value[usize::from(addr - reg::DC_SYSTEM_TIME)] = v;
                return true;
            }
            _ => {}
        }
        self.mem[usize::from(addr)] = v;
        true
    }

    /// Side effects of a finished datagram, in the order an ESC + firmware would show them.
    fn finish_access(&mut self, log: &AccessLog) {
        if log.system_time {
            dc::compensate(
                &mut self.mem,
                self.now,
                u64::from_le_bytes(log.system_time_value),
            );
        }
        if log.dc_latch {
            dc::latch(&mut self.mem, self.now, self.return_ns);
        }
        if log.sm_config != 0 {
            self.sm_reconfigured(log);
        }
        if log.repeat_written {
            self.repeat_request();
        }
        for n in 0..SM_COUNT {
            let sm = SmRegs::read(&self.mem, n);
            if log.sm_written_last & (1 << n) != 0 {
                if sm.mailbox() {
                    self.mailbox.out_full = true;
                    self.service_mailbox();
                } else {
                    self.outputs_done(&sm);
                }
            }
            if log.sm_read_last & (1 << n) != 0 && sm.mailbox() {
                self.mailbox.in_full = false;
                self.service_mailbox();
            }
        }
        if log.al_control {
            self.al_request();
        }
        if log.sii_control {
            sii::command(&mut self.mem, &mut self.eeprom);
        }
        self.update_sm_status();
    }

    fn sm_reconfigured(&mut self, log: &AccessLog) {
        for n in 0..SM_COUNT {
            let sm = SmRegs::read(&self.mem, n);
            let was = log.sm_enable_before & (1 << n) != 0;
            if log.sm_config & (1 << n) != 0 && sm.mailbox() && was != sm.enabled {
                self.mailbox.reset();
            }
        }
    }

    /// SM1's repeat request bit toggled: put the last reply in SM1 again and acknowledge.
    fn repeat_request(&mut self) {
        let act = usize::from(reg::SM_BASE) + 8 + 6;
        let (req, ack) = (self.mem[act] & 0x02, self.mem[act + 1] & 0x02);
        if req == ack {
            return;
        }
        let sm1 = SmRegs::read(&self.mem, 1);
        let (s, e) = (
            usize::from(sm1.start),
            usize::from(sm1.start) + usize::from(sm1.len),
        );
        if e <= self.mem.len() && self.mailbox.repeat(&mut self.mem[s..e]) {
            self.mem[act + 1] = (self.mem[act + 1] & !0x02) | req;
        }
    }

    /// Handle a pending SM0 request if SM1 is free to take the reply.
    fn service_mailbox(&mut self) {
        if !self.mailbox.out_full || self.mailbox.in_full {
            return;
        }
        self.mailbox.out_full = false;
        let (sm0, sm1) = (SmRegs::read(&self.mem, 0), SmRegs::read(&self.mem, 1));
        let fits = |sm: &SmRegs| {
            sm.len >= 32 && usize::from(sm.start) + usize::from(sm.len) <= self.mem.len()
        };
        if !fits(&sm0) || !fits(&sm1) {
            return;
        }
        let s0 = usize::from(sm0.start);
        let req = self.mem[s0..s0 + usize::from(sm0.len)].to_vec();
        let s1 = usize::from(sm1.start);
        let out = &mut self.mem[s1..s1 + usize::from(sm1.len)];
        let outcome = self.mailbox.handle(&req, &mut self.od, self.state, out);
        self.events.sdo_written |= outcome.sdo_written;
    }

    /// An SM2 buffer write completed: keep the buffer, restart the watchdog, and in Op hand the
    /// mapped objects to the dictionary (SafeOp outputs are ignored, as the spec says).
    fn outputs_done(&mut self, sm: &SmRegs) {
        let s = usize::from(sm.start);
        let len = usize::from(sm.len).min(MAX_PDO_BYTES);
        self.outputs.clear();
        self.outputs.extend_from_slice(&self.mem[s..s + len]);
        self.last_outputs_ns = Some(self.now);
        self.events.outputs_written = true;
        if self.state == AlState::Op {
            for m in &self.rx_map {
                if let Some(bytes) = self.outputs.get(m.offset..m.offset + m.len) {
                    self.od.write_in_place(m.index, m.sub, bytes);
                }
            }
        }
    }

    /// SM status bytes (0x0805 + 8n): mailbox full for SM0/SM1; PDI control (0x0807 + 8n)
    /// shows SMs the firmware has not activated as deactivated.
    fn update_sm_status(&mut self) {
        for n in 0..SM_COUNT {
            let sm = SmRegs::read(&self.mem, n);
            let b = usize::from(reg::SM_BASE) + 8 * n;
            let full = match n {
                0 => self.mailbox.out_full,
                1 => self.mailbox.in_full,
                _ => false,
            };
            let mut status = self.mem[b + 5] & !0x08;
            if sm.mailbox() && full {
                status |= 0x08;
            }
            self.mem[b + 5] = status;
            // Bit 1 is the repeat acknowledge; keep it.
            let deactivated = u8::from(sm.enabled && !self.sm_active(&sm));
            self.mem[b + 7] = (self.mem[b + 7] & !0x01) | deactivated;
        }
    }
}
