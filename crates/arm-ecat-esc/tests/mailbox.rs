//! The mailbox and AL state machine at register level: segmented SDO upload and download
//! through a small mailbox, SDO aborts, the repeat request, and refused AL transitions.

mod common;

use arm_ecat_esc::{Access, Chain, DataType, PdoDir, SubDevice};
use common::{sdo_request, spec, Bus};

const MBX: u16 = 32;
const LONG: &[u8] = b"a name long enough to need segmented SDO transfers";

fn bus() -> Bus {
    let mut s = spec("ARM-J1", 1, false);
    s.mailbox_size = MBX;
    s.od.add(
        0x2000,
        0,
        "Long string",
        DataType::VisibleString,
        Access::ReadWrite,
        PdoDir::None,
        LONG,
    );
    let mut bus = Bus::new(Chain::new(vec![SubDevice::new(s)]));
    bus.enter_preop(MBX);
    bus
}

/// Upload 0x2000 with the normal initiate + upload segment protocol (ETG.1000.6 5.6.2).
fn upload(bus: &mut Bus, index: u16) -> Vec<u8> {
    let r = bus.mailbox(0x1000, MBX, &sdo_request(1, 0x40, index, 0, &[]));
    assert_eq!(r[8], 0x41, "normal upload response with size indicated");
    let total = u32::from_le_bytes([r[12], r[13], r[14], r[15]]) as usize;
    let first = usize::from(u16::from_le_bytes([r[0], r[1]])) - 10;
    let mut data = r[16..16 + first].to_vec();
    let mut toggle = 0u8;
    while data.len() < total {
        let r = bus.mailbox(0x1000, MBX, &sdo_request(2, 0x60 | toggle, 0, 0, &[]));
        assert_eq!(r[8] & 0xE0, 0x00, "upload segment response");
        assert_eq!(r[8] & 0x10, toggle);
        let len = usize::from(u16::from_le_bytes([r[0], r[1]])) - 3;
        let len = if len == 7 {
            7 - usize::from((r[8] >> 1) & 0x07)
        } else {
            len
        };
        data.extend_from_slice(&r[9..9 + len]);
        assert_eq!(r[8] & 0x01 != 0, data.len() == total, "last segment flag");
        toggle ^= 0x10;
    }
    data
}

#[test]
fn segmented_upload_through_a_small_mailbox() {
    let mut bus = bus();
    assert_eq!(upload(&mut bus, 0x2000), LONG);
}

#[test]
fn segmented_download_then_upload() {
    let mut bus = bus();
    let new = b"written by a segmented download, longer than one mailbox!";
    let mut init = (new.len() as u32).to_le_bytes().to_vec();
    init.extend_from_slice(&new[..16]);
    let r = bus.mailbox(0x1000, MBX, &sdo_request(1, 0x21, 0x2000, 0, &init));
    assert_eq!(r[8], 0x60);
    let mut pos = 16;
    let mut toggle = 0u8;
    while pos < new.len() {
        let seg = (new.len() - pos).min(usize::from(MBX) - 9);
        let last = u8::from(pos + seg == new.len());
        let unused = 7usize.saturating_sub(seg) as u8;
        let mut req = ((3 + seg.max(7)) as u16).to_le_bytes().to_vec();
        req.extend_from_slice(&[0, 0, 0, 0x23, 0x00, 0x20, toggle | (unused << 1) | last]);
        req.extend_from_slice(&new[pos..pos + seg]);
        let r = bus.mailbox(0x1000, MBX, &req);
        assert_eq!(r[8], 0x20 | toggle, "download segment response");
        pos += seg;
        toggle ^= 0x10;
    }
    assert_eq!(bus.chain.devices[0].od().read(0x2000, 0), Some(&new[..]));
    assert!(bus.chain.devices[0].take_events().sdo_written);
    assert_eq!(upload(&mut bus, 0x2000), new);
}

#[test]
fn aborts_and_repeat_request() {
    let mut bus = bus();
    let r = bus.mailbox(0x1000, MBX, &sdo_request(1, 0x40, 0x5555, 0, &[]));
    assert_eq!(r[8], 0x80);
    assert_eq!(&r[12..16], &0x0602_0000u32.to_le_bytes());
    // Expedited download of a u16 to a read-only object.
    let r = bus.mailbox(0x1000, MBX, &sdo_request(2, 0x2B, 0x6041, 0, &[1, 0, 0, 0]));
    assert_eq!(&r[12..16], &0x0601_0002u32.to_le_bytes());
    // Complete access is not supported (the SII says so).
    let r = bus.mailbox(0x1000, MBX, &sdo_request(3, 0x50, 0x1018, 1, &[]));
    assert_eq!(&r[12..16], &0x0601_0000u32.to_le_bytes());
    // Repeat: toggle SM1's repeat request bit, the same reply comes back and is acknowledged.
    assert_eq!(bus.fprd(0x1000, 0x080D, 1).0[0] & 0x08, 0);
    assert_eq!(bus.fpwr(0x1000, 0x080E, &[0x03]), 1);
    assert_eq!(bus.fprd(0x1000, 0x080D, 1).0[0] & 0x08, 0x08);
    assert_eq!(bus.fprd(0x1000, 0x080F, 1).0[0] & 0x02, 0x02);
    let (again, wkc) = bus.fprd(0x1000, 0x1000 + MBX, usize::from(MBX));
    assert_eq!(wkc, 1);
    assert_eq!(again[..16], r[..16]);
    // An empty SM1 is not readable: no working counter.
    assert_eq!(bus.fprd(0x1000, 0x1000 + MBX, usize::from(MBX)).1, 0);
}

#[test]
fn refused_transitions_set_error_and_code() {
    let mut bus = bus();
    // SafeOp without SM2/SM3 configured: invalid output configuration.
    assert_eq!(bus.fpwr(0x1000, 0x0120, &[0x04, 0]), 1);
    assert_eq!(bus.fprd(0x1000, 0x0130, 2).0, vec![0x12, 0]);
    assert_eq!(bus.fprd(0x1000, 0x0134, 2).0, vec![0x1D, 0]);
    // Without acknowledge nothing happens; with it the error clears.
    assert_eq!(bus.fpwr(0x1000, 0x0120, &[0x01, 0]), 1);
    assert_eq!(bus.fprd(0x1000, 0x0130, 2).0, vec![0x12, 0]);
    assert_eq!(bus.fpwr(0x1000, 0x0120, &[0x12, 0]), 1);
    assert_eq!(bus.fprd(0x1000, 0x0130, 2).0, vec![0x02, 0]);
    // PreOp → Op directly is not a valid transition; an unknown state is refused too.
    assert_eq!(bus.fpwr(0x1000, 0x0120, &[0x08, 0]), 1);
    assert_eq!(bus.fprd(0x1000, 0x0134, 2).0, vec![0x11, 0]);
    assert_eq!(bus.fpwr(0x1000, 0x0120, &[0x17, 0]), 1);
    assert_eq!(bus.fprd(0x1000, 0x0134, 2).0, vec![0x12, 0]);
    assert_eq!(
        bus.chain.devices[0].al_state(),
        arm_ecat_esc::AlState::PreOp
    );
    // SafeOp with SM2 of the wrong length: still refused.
    assert_eq!(bus.fpwr(0x1000, 0x0120, &[0x12, 0]), 1);
    assert_eq!(
        bus.fpwr(0x1000, 0x0810, &[0x00, 0x11, 2, 0, 0x64, 0, 1, 0]),
        1
    );
    assert_eq!(bus.fpwr(0x1000, 0x0120, &[0x04, 0]), 1);
    assert_eq!(bus.fprd(0x1000, 0x0134, 2).0, vec![0x1D, 0]);
}
