//! Distributed clocks: system time (local time + offset 0x0920), receive-time latches
//! (0x0900..0x090F, 0x0918), drift compensation on writes to 0x0910, and SYNC0 activation.
//!
//! A real ESC feeds the difference between a written reference time and its own system time
//! into a control loop; here the offset is simply moved so the device tracks the reference.

use crate::registers::{
    DC_DELAY, DC_DIFF, DC_OFFSET, DC_PORT_TIMES, DC_RECEIVE_TIME, DC_START_TIME, DC_SYNC0_CYCLE,
    DC_SYNC_ACTIVE, DC_SYSTEM_TIME,
};
use crate::Sync0;

/// Forwarding delay per device and direction, so MainDevices compute sane propagation delays.
pub(crate) const HOP_NS: u64 = 500;

fn get_u64(mem: &[u8], at: u16) -> u64 {
    let a = usize::from(at);
    let mut b = [0u8; 8];
    b.copy_from_slice(&mem[a..a + 8]);
    u64::from_le_bytes(b)
}

fn get_u32(mem: &[u8], at: u16) -> u32 {
    let a = usize::from(at);
    u32::from_le_bytes([mem[a], mem[a + 1], mem[a + 2], mem[a + 3]])
}

fn put(mem: &mut [u8], at: u16, bytes: &[u8]) {
    let a = usize::from(at);
    mem[a..a + bytes.len()].copy_from_slice(bytes);
}

/// The system time at a local time.
pub(crate) fn system_time(mem: &[u8], local_ns: u64) -> u64 {
    local_ns.wrapping_add(get_u64(mem, DC_OFFSET))
}

/// Make 0x0910 show the system time the frame meets.
pub(crate) fn refresh(mem: &mut [u8], local_ns: u64) {
    let t = system_time(mem, local_ns);
    put(mem, DC_SYSTEM_TIME, &t.to_le_bytes());
}

/// A write to 0x0900 latches the frame's receive times: port 0 on the way out, port 1 on the
/// way back (when open), and the processing unit's 64-bit local time.
pub(crate) fn latch(mem: &mut [u8], forward_ns: u64, return_ns: Option<u64>) {
    put(mem, DC_PORT_TIMES, &(forward_ns as u32).to_le_bytes());
    if let Some(r) = return_ns {
        put(mem, DC_PORT_TIMES + 4, &(r as u32).to_le_bytes());
    }
    put(mem, DC_RECEIVE_TIME, &forward_ns.to_le_bytes());
}

/// A write of `written` to 0x0910: compare with our own system time (plus the transmission
/// delay from the reference) and move the offset onto the reference.
pub(crate) fn compensate(mem: &mut [u8], local_ns: u64, written: u64) {
    let delay = u64::from(get_u32(mem, DC_DELAY));
    let target = written.wrapping_add(delay);
    let own = system_time(mem, local_ns);
    let diff = own.wrapping_sub(target) as i64;
    // 0x092C: bit 31 set when the local copy is smaller than the received time.
    let mag = diff.unsigned_abs().min(0x7FFF_FFFF) as u32;
    let diff_reg = if diff < 0 { mag | 0x8000_0000 } else { mag };
    put(mem, DC_DIFF, &diff_reg.to_le_bytes());
    let offset = target.wrapping_sub(local_ns);
    put(mem, DC_OFFSET, &offset.to_le_bytes());
    refresh(mem, local_ns);
}

/// The active SYNC0 configuration: cyclic operation and SYNC0 enabled, non-zero cycle.
pub(crate) fn sync0(mem: &[u8]) -> Option<Sync0> {
    let active = mem[usize::from(DC_SYNC_ACTIVE)] & 0x03 == 0x03;
    let cycle_ns = get_u32(mem, DC_SYNC0_CYCLE);
    (active && cycle_ns > 0).then(|| Sync0 {
        start_ns: get_u64(mem, DC_START_TIME),
        cycle_ns,
    })
}

/// SYNC0 requested with an unusable cycle time (AL status code 0x0035 on the way to SafeOp).
pub(crate) fn invalid_sync_config(mem: &[u8]) -> bool {
    let active = mem[usize::from(DC_SYNC_ACTIVE)] & 0x03 == 0x03;
    active && get_u32(mem, DC_SYNC0_CYCLE) == 0
}
