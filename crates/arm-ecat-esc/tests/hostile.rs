//! Hostile input: `Chain::process_frame` never panics, never answers a frame whose source MAC
//! already has the U/L bit set, leaves rejected frames untouched, and answers out-of-range
//! register accesses without counting them.

mod common;

use arm_ecat_esc::frame::cmd;
use arm_ecat_esc::Chain;
use proptest::prelude::*;

const MAC_DST: [u8; 6] = [0xFF; 6];
const MAC_SRC: [u8; 6] = [0x10; 6];

/// An EtherCAT frame with the given datagrams (cmd, adp, ado, data length).
fn frame(datagrams: &[(u8, u16, u16, usize)]) -> Vec<u8> {
    let mut f = Vec::new();
    f.extend_from_slice(&MAC_DST);
    f.extend_from_slice(&MAC_SRC);
    f.extend_from_slice(&[0x88, 0xA4, 0, 0]);
    for (i, &(c, adp, ado, len)) in datagrams.iter().enumerate() {
        let more = if i + 1 < datagrams.len() { 0x8000 } else { 0 };
        f.extend_from_slice(&[c, i as u8]);
        f.extend_from_slice(&adp.to_le_bytes());
        f.extend_from_slice(&ado.to_le_bytes());
        f.extend_from_slice(&(len as u16 | more).to_le_bytes());
        f.extend_from_slice(&[0, 0]);
        f.extend(std::iter::repeat_n(0xA5, len));
        f.extend_from_slice(&[0, 0]);
    }
    let len = (f.len() - 16) as u16 | 0x1000;
    f[14..16].copy_from_slice(&len.to_le_bytes());
    f
}

fn wkc(f: &[u8], data_end: usize) -> u16 {
    u16::from_le_bytes([f[data_end], f[data_end + 1]])
}

#[test]
fn out_of_range_accesses_are_answered_but_not_counted() {
    let mut ch = common::chain(false);
    // Beyond the ESC's memory, wrapping the 16-bit offset, a non-existent FMMU, DC registers
    // of a device without DC.
    for (c, ado, len) in [
        (cmd::BRD, 0x3000, 16),
        (cmd::BWR, 0xFFF8, 32),
        (cmd::BWR, 0x0680, 16),
        (cmd::BRD, 0x0910, 8),
        (cmd::BWR, 0x092C, 4),
    ] {
        let mut f = frame(&[(c, 0, ado, len)]);
        assert!(ch.process_frame(&mut f, 1));
        assert_eq!(wkc(&f, 26 + len), 0, "{c} {ado:#06x}");
        if c == cmd::BRD {
            assert!(f[26..26 + len].iter().all(|b| *b == 0xA5), "data untouched");
        }
        assert_eq!(f[6], 0x12, "U/L bit set on the reply");
    }
    let mut ok = frame(&[(cmd::BRD, 0, 0x0000, 1)]);
    assert!(ch.process_frame(&mut ok, 1));
    assert_eq!(wkc(&ok, 27), 2);
}

#[test]
fn own_reply_and_non_ethercat_frames_are_ignored() {
    let mut ch = common::chain(false);
    let mut f = frame(&[(cmd::BRD, 0, 0, 2)]);
    assert!(ch.process_frame(&mut f, 1));
    let reply = f.clone();
    assert!(!ch.process_frame(&mut f, 2));
    assert_eq!(f, reply);
    let mut ip = frame(&[(cmd::BRD, 0, 0, 2)]);
    ip[12..14].copy_from_slice(&[0x08, 0x00]);
    let before = ip.clone();
    assert!(!ch.process_frame(&mut ip, 3));
    assert_eq!(ip, before);
}

fn datagram() -> impl Strategy<Value = (u8, u16, u16, usize)> {
    let ado = prop_oneof![0u16..0x0A00, 0x1000u16..0x1400, any::<u16>()];
    (
        0u8..16,
        prop_oneof![0u16..4, 0x1000u16..0x1003, any::<u16>()],
        ado,
        0usize..80,
    )
}

fn check(ch: &mut Chain, f: &mut [u8]) {
    let before = f.to_vec();
    let answered = ch.process_frame(f, 7);
    if before.get(6).is_some_and(|b| b & 0x02 != 0) {
        assert!(!answered);
    }
    if !answered {
        assert_eq!(f, &before[..]);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let mut ch = common::chain(true);
        let mut f = bytes;
        check(&mut ch, &mut f);
        // The same bytes dressed as EtherCAT.
        if f.len() >= 16 {
            f[12] = 0x88;
            f[13] = 0xA4;
            f[6] &= !0x02;
            check(&mut ch, &mut f);
        }
    }

    #[test]
    fn random_datagrams_never_panic(
        dgs in proptest::collection::vec(datagram(), 1..6),
        cut in 0usize..40,
        header_len in any::<u16>(),
        corrupt in any::<bool>(),
        ul in any::<bool>(),
        preop in any::<bool>(),
    ) {
        // Half the runs meet devices in PreOp, with live mailbox sync managers.
        let mut ch = if preop {
            let mut bus = common::Bus::new(common::chain(true));
            bus.enter_preop(128);
            bus.chain
        } else {
            common::chain(true)
        };
        let mut f = frame(&dgs);
        if corrupt {
            f[14..16].copy_from_slice(&header_len.to_le_bytes());
        }
        if ul {
            f[6] |= 0x02;
        }
        let keep = f.len().saturating_sub(cut);
        f.truncate(keep);
        // Twice: the second pass meets whatever state the first left behind.
        check(&mut ch, &mut f.clone());
        check(&mut ch, &mut f);
    }
}
