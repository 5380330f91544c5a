//! Properties of the FJR1 codec: every valid datagram round-trips bit-exactly; no input makes
//! the decoder panic; any corruption or truncation of a valid datagram is refused.

use arm_udp::protocol::{
    flags, Datagram, DecodeError, Key, Kind, Session, MAX_DATAGRAM, MAX_PAYLOAD, MIN_DATAGRAM,
};
use proptest::prelude::*;

fn kind() -> impl Strategy<Value = Kind> {
    prop_oneof![
        Just(Kind::Hello),
        Just(Kind::HelloAck),
        Just(Kind::State),
        Just(Kind::Torque),
        Just(Kind::Bye),
    ]
}

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e6..1e6f64,
        prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
    ]
}

prop_compose! {
    fn datagram()(
        kind in kind(),
        n in 1u16..=16,
        // AUTH is the codec's to set: with a key, and only then.
        fl in any::<u16>().prop_map(|f| f & !flags::AUTH),
        seq in any::<u64>(),
        time_ns in any::<u64>(),
        values in prop::collection::vec(finite(), MAX_PAYLOAD),
    ) -> Datagram {
        let mut d = Datagram::new(kind, n, fl, seq, time_ns);
        let m = d.payload().len();
        d.payload_mut().copy_from_slice(&values[..m]);
        d
    }
}

fn encoded(d: &Datagram) -> ([u8; MAX_DATAGRAM], usize) {
    let mut buf = [0u8; MAX_DATAGRAM];
    let len = d.encode(&mut buf);
    (buf, len)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn valid_datagrams_round_trip_bit_exactly(d in datagram()) {
        let (buf, len) = encoded(&d);
        prop_assert_eq!(len, d.kind.datagram_len(d.n()));
        let back = Datagram::decode_links(&buf[..len], d.n()).unwrap();
        prop_assert_eq!(back, d);
        for (a, b) in back.payload().iter().zip(d.payload()) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
        // With a key: the same datagram, AUTH set; without the key it is refused.
        let key = Key::from_bytes(&[0x42; 32]).unwrap();
        let s = Session { bridge: d.seq ^ 1, robot: d.time_ns ^ 2 };
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = d.encode_auth(&mut buf, Some(&key), s);
        let back = Datagram::decode_links_auth(&buf[..len], d.n(), Some(&key), s).unwrap();
        prop_assert!(back.has(flags::AUTH));
        let mut plain = back;
        plain.flags &= !flags::AUTH;
        prop_assert_eq!(plain, d);
        prop_assert_eq!(Datagram::decode(&buf[..len]).map(|_| ()), Err(DecodeError::UnexpectedTag));
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..700)) {
        // Random bytes essentially never carry the magic and a matching CRC.
        let r = Datagram::decode(&bytes);
        prop_assert!(r.is_err() || bytes.len() >= MIN_DATAGRAM);
    }

    #[test]
    fn arbitrary_bytes_behind_a_valid_header_never_panic(
        kind in 0u16..8,
        n in any::<u16>(),
        tail in prop::collection::vec(any::<u8>(), 0..600),
    ) {
        let mut bytes = b"FJR1\x01\x00".to_vec();
        bytes.extend_from_slice(&kind.to_le_bytes());
        bytes.extend_from_slice(&n.to_le_bytes());
        bytes.extend_from_slice(&tail);
        let _ = Datagram::decode(&bytes);
        let _ = Datagram::decode_links(&bytes, 2);
    }

    #[test]
    fn any_corrupted_byte_is_refused(d in datagram(), pos in any::<prop::sample::Index>(), x in 1u8..=255) {
        let (mut buf, len) = encoded(&d);
        buf[pos.index(len)] ^= x;
        prop_assert!(Datagram::decode(&buf[..len]).is_err());
    }

    #[test]
    fn any_truncation_is_refused_as_truncated(d in datagram(), cut in any::<prop::sample::Index>()) {
        let (buf, len) = encoded(&d);
        let keep = cut.index(len);
        prop_assert!(
            matches!(Datagram::decode(&buf[..keep]), Err(DecodeError::Truncated { .. })),
            "{:?}",
            Datagram::decode(&buf[..keep])
        );
    }

    #[test]
    fn a_non_finite_value_is_refused_even_with_a_valid_crc(
        d in datagram().prop_filter("has a payload", |d| !d.payload().is_empty()),
        at in any::<prop::sample::Index>(),
        bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
    ) {
        let mut d = d;
        let i = at.index(d.payload().len());
        d.payload_mut()[i] = bad;
        let (buf, len) = encoded(&d);
        prop_assert_eq!(Datagram::decode(&buf[..len]), Err(DecodeError::NonFinite { index: i }));
    }
}

#[test]
fn safe_flag_survives_the_wire() {
    let d = Datagram::new(Kind::Torque, 2, flags::SAFE, 3, 4);
    let (buf, len) = encoded(&d);
    assert!(Datagram::decode(&buf[..len]).unwrap().has(flags::SAFE));
}
