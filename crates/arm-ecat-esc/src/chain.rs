//! A line of emulated SubDevices: frames pass through every device in order, each device
//! processing every datagram, as on the wire.

use crate::dc::HOP_NS;
use crate::frame::{validate, Cursor};
use crate::SubDevice;

/// The SubDevices of one EtherCAT line, in wire order.
#[derive(Debug, Clone)]
pub struct Chain {
    /// The devices; index 0 is the one connected to the MainDevice.
    pub devices: Vec<SubDevice>,
}

impl Chain {
    /// Build a line; port 1 is open on every device but the last.
    pub fn new(mut devices: Vec<SubDevice>) -> Self {
        let n = devices.len();
        for (k, d) in devices.iter_mut().enumerate() {
            d.set_last(k + 1 == n);
        }
        Self { devices }
    }

    /// Process one received Ethernet frame in place; the reply is the same bytes, modified.
    /// Returns false and leaves the frame untouched if it is not an EtherCAT frame to answer
    /// (wrong ethertype, too short, malformed lengths, or our own reply seen again: source MAC
    /// with the U/L bit set). Does not allocate on the process data path.
    pub fn process_frame(&mut self, frame: &mut [u8], local_ns: u64) -> bool {
        let n = self.devices.len() as u64;
        if n == 0 {
            return false;
        }
        let Some((start, end)) = validate(frame) else {
            return false;
        };
        for (k, dev) in self.devices.iter_mut().enumerate() {
            let k = k as u64;
            let forward = local_ns.wrapping_add(k * HOP_NS);
            // The frame turns around at the last device and passes port 1 on the way back.
            let back = (k + 1 < n).then(|| local_ns.wrapping_add((2 * (n - 1) - k) * HOP_NS));
            dev.begin_frame(forward, back);
            let mut cursor = Cursor::new(start, end);
            while let Some(dg) = cursor.next(frame) {
                dev.process(frame, dg);
            }
        }
        // The first device marks the frame as processed on its way back to the MainDevice.
        frame[6] |= 0x02;
        true
    }
}
