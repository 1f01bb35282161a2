//! Fuzzing of the UDP wire format's decoder (`wire::decode`, what both the host and the board
//! simulator run on every datagram): arbitrary datagrams, and valid packets with bits flipped,
//! bytes rewritten (CRC fixed up, so the checks after it are reached), cut or padded. Nothing may
//! panic; a damaged packet is rejected, an intact one decodes to what was sent.
//! `GAZEGATE_FUZZ_CASES=10000` for the long run (docs/hardening.md, "Hardening: parsers").

use gazegate_controller::wire::{self, CRC_LEN, HEADER_LEN, MAX_LEN, Packet, Reject};
use gazegate_controller::{Command, EStop, Sensors};
use gazegate_fuzz::noise;
use proptest::prelude::*;

/// f32-representable finite values: they survive the wire unchanged.
fn value() -> impl Strategy<Value = f64> {
    prop::num::f32::NORMAL.prop_map(f64::from)
}

fn packet() -> impl Strategy<Value = Packet> {
    let command = prop_oneof![
        Just(Command::Disable),
        value().prop_map(|tau_nm| Command::Torque { tau_nm }),
        (value(), value()).prop_map(|(theta_rad, omega_rad_s)| Command::Position {
            theta_rad,
            omega_rad_s
        }),
    ];
    let sensors = (value(), value(), value(), any::<bool>()).prop_map(
        |(theta_rad, omega_rad_s, current_a, pressed)| Sensors {
            theta_rad,
            omega_rad_s,
            current_a,
            estop: if pressed {
                EStop::Pressed
            } else {
                EStop::Released
            },
        },
    );
    prop_oneof![
        (any::<u32>(), command).prop_map(|(seq, command)| Packet::Command { seq, command }),
        any::<u32>().prop_map(|seq| Packet::Heartbeat { seq }),
        (any::<u32>(), any::<u32>(), sensors, any::<bool>()).prop_map(
            |(seq, echo, sensors, expired)| Packet::State {
                seq,
                echo,
                sensors,
                expired
            }
        ),
    ]
}

fn encoded(p: &Packet) -> Vec<u8> {
    let mut buf = [0u8; MAX_LEN];
    let n = wire::encode(p, &mut buf);
    buf[..n].to_vec()
}

/// Recompute the CRC of a packet of `len` bytes in place.
fn fix_crc(bytes: &mut [u8]) {
    let end = bytes.len() - CRC_LEN;
    let crc = crc32fast::hash(&bytes[..end]);
    bytes[end..].copy_from_slice(&crc.to_le_bytes());
}

proptest! {
    #![proptest_config(gazegate_fuzz::config())]

    #[test]
    fn arbitrary_datagrams_are_rejected_by_kind(bytes in noise(80)) {
        match wire::decode(&bytes) {
            Err(Reject::Length) | Err(Reject::Header) | Err(Reject::Kind) | Err(Reject::Crc) => {}
            // A random CRC matches once in 2^32: a decode must then at least be well-formed.
            Ok(p) => prop_assert_eq!(encoded(&p).len(), bytes.len()),
        }
        if bytes.len() < HEADER_LEN + CRC_LEN {
            prop_assert_eq!(wire::decode(&bytes), Err(Reject::Length));
        }
    }

    #[test]
    fn intact_packets_decode_to_what_was_sent(p in packet()) {
        prop_assert_eq!(wire::decode(&encoded(&p)), Ok(p));
    }

    #[test]
    fn a_flipped_bit_is_always_rejected(p in packet(), bit in any::<usize>()) {
        let mut bytes = encoded(&p);
        let bit = bit % (bytes.len() * 8);
        bytes[bit / 8] ^= 1 << (bit % 8);
        prop_assert!(wire::decode(&bytes).is_err(), "bit {bit} of {p:?}");
    }

    #[test]
    fn rewritten_bytes_with_a_good_crc_are_decoded_or_rejected(p in packet(), at in any::<usize>(), value in any::<u8>()) {
        let mut bytes = encoded(&p);
        let at = at % (bytes.len() - CRC_LEN);
        bytes[at] = value;
        fix_crc(&mut bytes);
        match wire::decode(&bytes) {
            Ok(q) => prop_assert!(matches!(bytes[3], 1..=3) && encoded(&q).len() == bytes.len(), "{q:?}"),
            Err(r) => prop_assert!(matches!(r, Reject::Header | Reject::Kind | Reject::Length), "{r:?}"),
        }
    }

    #[test]
    fn cut_or_padded_packets_are_rejected_by_length(p in packet(), len in 0usize..80) {
        let mut bytes = encoded(&p);
        prop_assume!(len != bytes.len());
        bytes.resize(len, 0);
        prop_assert_eq!(wire::decode(&bytes), Err(Reject::Length));
    }
}
