//! The SII EEPROM: generated from a [`DeviceSpec`](crate::DeviceSpec) (ETG.2010 layout) and
//! served through registers 0x0500..0x050F the way an ESC's EEPROM interface does.

use crate::od::{ObjectDictionary, MAX_PDO_BYTES};
use crate::registers::{SII_ADDRESS, SII_CONFIG, SII_CONTROL, SII_DATA};
use crate::DeviceSpec;

/// Where the sync manager areas sit in ESC memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Layout {
    pub mbx_out: u16,
    pub mbx_in: u16,
    pub mbx_size: u16,
    pub outputs: u16,
    pub inputs: u16,
}

impl Layout {
    /// SM0 at 0x1000, SM1 right after, SM2/SM3 on the next 256-byte boundaries.
    pub fn new(mailbox_size: u16) -> Self {
        let mbx_size = mailbox_size.clamp(32, 1024);
        let outputs = (0x1000 + 2 * mbx_size).div_ceil(0x100) * 0x100;
        Self {
            mbx_out: 0x1000,
            mbx_in: 0x1000 + mbx_size,
            mbx_size,
            outputs,
            inputs: outputs + MAX_PDO_BYTES as u16,
        }
    }
}

/// SM control bytes as declared in the SII (and expected back from the MainDevice).
pub(crate) const SM0_CONTROL: u8 = 0x26;
pub(crate) const SM1_CONTROL: u8 = 0x22;
pub(crate) const SM2_CONTROL: u8 = 0x64;
pub(crate) const SM3_CONTROL: u8 = 0x20;

/// ETG.1000.4 CRC-8 (poly 0x07, init 0xFF) of the first 14 header bytes.
fn crc8(bytes: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            };
        }
    }
    crc
}

fn push_u16(v: &mut Vec<u8>, x: u16) {
    v.extend_from_slice(&x.to_le_bytes());
}

fn push_category(eeprom: &mut Vec<u8>, ty: u16, mut data: Vec<u8>) {
    if data.len() % 2 == 1 {
        data.push(0);
    }
    push_u16(eeprom, ty);
    push_u16(eeprom, (data.len() / 2) as u16);
    eeprom.extend_from_slice(&data);
}

/// Build the EEPROM image for a device.
pub(crate) fn build(spec: &DeviceSpec, layout: &Layout) -> Vec<u8> {
    let mut e = vec![0u8; 0x80];
    // PDI control / configuration: SPI-like PDI, nothing the MainDevice relies on.
    e[0..2].copy_from_slice(&0x0005u16.to_le_bytes());
    let id = &spec.identity;
    for (i, v) in [id.vendor_id, id.product_code, id.revision, id.serial]
        .iter()
        .enumerate()
    {
        e[0x10 + 4 * i..0x14 + 4 * i].copy_from_slice(&v.to_le_bytes());
    }
    let mbx = [
        layout.mbx_out,
        layout.mbx_size,
        layout.mbx_in,
        layout.mbx_size,
        0x0004,
    ];
    for (i, v) in mbx.iter().enumerate() {
        e[0x30 + 2 * i..0x32 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    e[0x7E..0x80].copy_from_slice(&1u16.to_le_bytes());
    e[14] = crc8(&e[..14]);
    push_category(&mut e, 10, strings(&spec.name));
    push_category(&mut e, 30, general());
    push_category(&mut e, 40, vec![0x01, 0x02, 0x03, 0x00]);
    push_category(&mut e, 41, sync_managers(&spec.od, layout));
    push_category(&mut e, 50, pdos(&spec.od, 0x1C13, 3));
    push_category(&mut e, 51, pdos(&spec.od, 0x1C12, 2));
    if spec.dc_supported {
        push_category(&mut e, 60, dc());
    }
    push_u16(&mut e, 0xFFFF);
    push_u16(&mut e, 0);
    // Size word: EEPROM size in KiBit minus one, the image rounded up to whole KiBit.
    let kbit = e.len().div_ceil(128).max(1);
    e[0x7C..0x7E].copy_from_slice(&((kbit - 1) as u16).to_le_bytes());
    e.resize(kbit * 128, 0xFF);
    e
}

fn strings(name: &str) -> Vec<u8> {
    let name: Vec<u8> = name.bytes().filter(u8::is_ascii).take(255).collect();
    let group = b"Drives";
    let mut v = vec![2u8, name.len() as u8];
    v.extend_from_slice(&name);
    v.push(group.len() as u8);
    v.extend_from_slice(group);
    v
}

/// General category: group string 2, order and name string 1; CoE with SDO, PDO assign and
/// PDO configuration, but neither SDO information nor complete access (not implemented).
fn general() -> Vec<u8> {
    let mut v = vec![0u8; 32];
    v[0] = 2;
    v[2] = 1;
    v[3] = 1;
    v[5] = 0x01 | 0x04 | 0x08;
    // Ports 0 and 1 MII.
    v[14] = 0x11;
    v
}

fn sync_managers(od: &ObjectDictionary, l: &Layout) -> Vec<u8> {
    let out_len: u16 = pdo_bytes(od, 0x1C12);
    let in_len: u16 = pdo_bytes(od, 0x1C13);
    let sms = [
        (l.mbx_out, l.mbx_size, SM0_CONTROL, 1u8),
        (l.mbx_in, l.mbx_size, SM1_CONTROL, 2),
        (l.outputs, out_len, SM2_CONTROL, 3),
        (l.inputs, in_len, SM3_CONTROL, 4),
    ];
    let mut v = Vec::new();
    for (start, len, control, ty) in sms {
        push_u16(&mut v, start);
        push_u16(&mut v, len);
        v.extend_from_slice(&[control, 0, 0x01, ty]);
    }
    v
}

fn pdo_bytes(od: &ObjectDictionary, assign: u16) -> u16 {
    od.mapped_objects(assign)
        .map(|m| m.iter().map(|o| o.len as u16).sum())
        .unwrap_or(0)
}

fn pdos(od: &ObjectDictionary, assign: u16, sm: u8) -> Vec<u8> {
    let mut v = Vec::new();
    for (pdo, entries) in od.assigned_pdos(assign) {
        push_u16(&mut v, pdo);
        // Entries, sync manager, DC sync, name string, flags (mandatory | default).
        v.extend_from_slice(&[entries.len() as u8, sm, 0, 0]);
        push_u16(&mut v, 0x0003);
        for raw in entries {
            let (index, sub, bits) = ((raw >> 16) as u16, (raw >> 8) as u8, raw as u8);
            let ty = od.data_type(index, sub).map(|t| t.code()).unwrap_or(0);
            push_u16(&mut v, index);
            v.extend_from_slice(&[sub, 0, ty, bits]);
            push_u16(&mut v, 0);
        }
    }
    v
}

/// One DC operation mode: SYNC0 (assign activate 0x0300).
fn dc() -> Vec<u8> {
    let mut v = vec![0u8; 24];
    v[14..16].copy_from_slice(&0x0300u16.to_le_bytes());
    v
}

/// Execute an SII command written to 0x0502 (read loads 8 bytes into 0x0508; write stores the
/// word at 0x0508 if write access is enabled). Commands complete at once (never busy).
pub(crate) fn command(mem: &mut [u8], eeprom: &mut [u8]) {
    let ctl = u16::from_le_bytes([
        mem[usize::from(SII_CONTROL)],
        mem[usize::from(SII_CONTROL) + 1],
    ]);
    let a = usize::from(SII_ADDRESS);
    let word = u32::from_le_bytes([mem[a], mem[a + 1], mem[a + 2], mem[a + 3]]) as usize;
    let owner_pdi = mem[usize::from(SII_CONFIG)] & 0x01 != 0;
    let mut status = 0x0040u16 | (ctl & 0x0001);
    if !owner_pdi {
        match ctl & 0x0700 {
            0x0100 => {
                let d = usize::from(SII_DATA);
                for i in 0..8 {
                    mem[d + i] = eeprom.get(word * 2 + i).copied().unwrap_or(0xFF);
                }
            }
            0x0200 if ctl & 0x0001 != 0 && word * 2 + 1 < eeprom.len() => {
                let d = usize::from(SII_DATA);
                eeprom[word * 2] = mem[d];
                eeprom[word * 2 + 1] = mem[d + 1];
            }
            0x0000 | 0x0400 => {}
            // Write without write enable, out of range, or several commands at once.
            _ => status |= 0x2000,
        }
    }
    mem[usize::from(SII_CONTROL)..usize::from(SII_CONTROL) + 2]
        .copy_from_slice(&status.to_le_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_a_real_eeprom_header() {
        // The first 14 bytes of a Beckhoff EK1100's EEPROM and its checksum byte.
        let header = [0x00, 0x0d, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        assert_eq!(crc8(&header), 0x46);
    }
}
