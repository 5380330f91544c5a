//! The process-data layout both ends of the bus agree on: cyclic synchronous torque with a
//! load-side encoder, the layout a flexible joint needs.
//!
//! RxPDO 0x1600 (master → drive, 4 bytes): controlword 0x6040 (u16), target torque 0x6071
//! (i16). TxPDO 0x1A00 (drive → master, 16 bytes): statusword 0x6041 (u16), position actual
//! 0x6064 (i32), velocity actual 0x606C (i32), torque actual 0x6077 (i16), the load-side
//! encoder (i32; 0x60E4:01 by default, configurable). Little-endian, packed, in this order.

use crate::obj;

/// A PDO mapping entry as written to 0x1600:nn / 0x1A00:nn: index, subindex, bit length.
pub const fn entry(index: u16, sub: u8, bits: u8) -> u32 {
    (index as u32) << 16 | (sub as u32) << 8 | bits as u32
}

/// The RxPDO's entries.
pub const RX_ENTRIES: [u32; 2] = [
    entry(obj::CONTROLWORD, 0, 16),
    entry(obj::TARGET_TORQUE, 0, 16),
];

/// The TxPDO's entries, given the load-side encoder's object.
pub const fn tx_entries(link: (u16, u8)) -> [u32; 5] {
    [
        entry(obj::STATUSWORD, 0, 16),
        entry(obj::POSITION_ACTUAL, 0, 32),
        entry(obj::VELOCITY_ACTUAL, 0, 32),
        entry(obj::TORQUE_ACTUAL, 0, 16),
        entry(link.0, link.1, 32),
    ]
}

/// Bytes of the outputs.
pub const RX_LEN: usize = 4;
/// Bytes of the inputs.
pub const TX_LEN: usize = 16;

/// One drive's outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Outputs {
    /// 0x6040.
    pub controlword: u16,
    /// 0x6071 \[‰\].
    pub target_torque: i16,
}

/// One drive's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inputs {
    /// 0x6041.
    pub statusword: u16,
    /// 0x6064 \[motor counts\].
    pub position: i32,
    /// 0x606C \[motor counts/s\].
    pub velocity: i32,
    /// 0x6077 \[‰\].
    pub torque: i16,
    /// The load-side encoder \[link counts\].
    pub link_position: i32,
}

/// The process image had another length than the layout's: the drive mapped something else.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("process data of {got} bytes where the CST layout has {expected}")]
pub struct LengthError {
    /// Bytes found.
    pub got: usize,
    /// Bytes expected.
    pub expected: usize,
}

impl Outputs {
    /// Writes into the drive's output image.
    pub fn encode(&self, out: &mut [u8]) -> Result<(), LengthError> {
        let got = out.len();
        let out: &mut [u8; RX_LEN] = out.try_into().map_err(|_| LengthError {
            got,
            expected: RX_LEN,
        })?;
        out[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        out[2..4].copy_from_slice(&self.target_torque.to_le_bytes());
        Ok(())
    }

    /// Reads the drive's output image.
    pub fn decode(b: &[u8]) -> Result<Self, LengthError> {
        let b: &[u8; RX_LEN] = b.try_into().map_err(|_| LengthError {
            got: b.len(),
            expected: RX_LEN,
        })?;
        Ok(Self {
            controlword: u16::from_le_bytes([b[0], b[1]]),
            target_torque: i16::from_le_bytes([b[2], b[3]]),
        })
    }
}

impl Inputs {
    /// Reads the drive's input image.
    pub fn decode(b: &[u8]) -> Result<Self, LengthError> {
        let b: &[u8; TX_LEN] = b.try_into().map_err(|_| LengthError {
            got: b.len(),
            expected: TX_LEN,
        })?;
        let i32_at = |i: usize| i32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Ok(Self {
            statusword: u16::from_le_bytes([b[0], b[1]]),
            position: i32_at(2),
            velocity: i32_at(6),
            torque: i16::from_le_bytes([b[10], b[11]]),
            link_position: i32_at(12),
        })
    }

    /// Writes into the drive's input image.
    pub fn encode(&self, out: &mut [u8]) -> Result<(), LengthError> {
        let got = out.len();
        let out: &mut [u8; TX_LEN] = out.try_into().map_err(|_| LengthError {
            got,
            expected: TX_LEN,
        })?;
        out[0..2].copy_from_slice(&self.statusword.to_le_bytes());
        out[2..6].copy_from_slice(&self.position.to_le_bytes());
        out[6..10].copy_from_slice(&self.velocity.to_le_bytes());
        out[10..12].copy_from_slice(&self.torque.to_le_bytes());
        out[12..16].copy_from_slice(&self.link_position.to_le_bytes());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layout_is_packed_little_endian_and_its_sizes_follow_the_entries() {
        let bits = |e: &[u32]| e.iter().map(|e| (e & 0xFF) as usize).sum::<usize>() / 8;
        assert_eq!(bits(&RX_ENTRIES), RX_LEN);
        assert_eq!(bits(&tx_entries((0x60E4, 1))), TX_LEN);
        assert_eq!(tx_entries((0x60E4, 1))[4], 0x60E4_0120);
        let i = Inputs {
            statusword: 0x1637,
            position: -2,
            velocity: 0x0102_0304,
            torque: -1000,
            link_position: 7,
        };
        let mut b = [0u8; TX_LEN];
        i.encode(&mut b).expect("16 bytes");
        assert_eq!(&b[0..6], &[0x37, 0x16, 0xFE, 0xFF, 0xFF, 0xFF]);
        assert_eq!(Inputs::decode(&b), Ok(i));
        assert_eq!(
            Inputs::decode(&b[..15]),
            Err(LengthError {
                got: 15,
                expected: 16
            })
        );
        let o = Outputs {
            controlword: 0x000F,
            target_torque: -3,
        };
        let mut b = [0u8; RX_LEN];
        o.encode(&mut b).expect("4 bytes");
        assert_eq!(b, [0x0F, 0x00, 0xFD, 0xFF]);
        assert_eq!(Outputs::decode(&b), Ok(o));
    }
}
