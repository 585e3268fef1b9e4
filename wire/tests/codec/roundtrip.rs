//! Round trips of random messages, then every prefix, a trailing byte and header
//! corruptions of each; random and mutated bytes decode to an error, never a panic.

use proptest::prelude::*;
use wire::{SetpointKindMsg, StateBatchMsg, WireMsg, YawMsg, WIRE_VERSION};

use crate::common::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn state_batch_codec(msg in batch()) {
        check_codec(&msg)?;
        prop_assert_eq!(msg.to_bytes().len(), 36 + 117 * msg.states.len());
    }

    #[test]
    fn scan_codec(msg in scan()) {
        check_codec(&msg)?;
        prop_assert_eq!(msg.to_bytes().len(), 24 + 8 * msg.rays_m.len());
    }

    #[test]
    fn view_codec(msg in view()) {
        check_codec(&msg)?;
        prop_assert_eq!(
            msg.to_bytes().len(),
            44 + 117 * msg.states.len() + 8 * msg.rays_m.len()
        );
    }

    #[test]
    fn setpoint_codec(msg in setpoint()) {
        check_codec(&msg)?;
        let len = match msg.setpoint {
            SetpointKindMsg::Velocity { yaw: YawMsg::FollowVelocity, .. } => 46,
            SetpointKindMsg::Velocity { .. } => 54,
            SetpointKindMsg::Attitude { .. } => 61,
        };
        prop_assert_eq!(msg.to_bytes().len(), len);
    }

    #[test]
    fn event_codec(msg in event()) {
        check_codec(&msg)?;
        prop_assert_eq!(msg.to_bytes().len(), 50);
    }

    #[test]
    fn mission_codec(msg in mission()) {
        check_codec(&msg)?;
        prop_assert_eq!(
            msg.to_bytes().len(),
            33 + msg.scenario_toml.len() + msg.airframe_toml.len()
        );
    }

    #[test]
    fn clock_codec(msg in clock()) {
        check_codec(&msg)?;
        prop_assert_eq!(msg.to_bytes().len(), 25);
    }

    #[test]
    fn command_codec(msg in command()) {
        check_codec(&msg)?;
        prop_assert_eq!(msg.to_bytes().len(), 10);
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        decode_all(&bytes);
    }

    #[test]
    fn random_bodies_after_a_valid_header_never_panic(
        kind in 1u8..=7,
        body in prop::collection::vec(any::<u8>(), 0..400),
    ) {
        let mut bytes = vec![b'S', b'T', WIRE_VERSION, kind];
        bytes.extend_from_slice(&body);
        decode_all(&bytes);
    }

    #[test]
    fn mutated_valid_payloads_never_panic(
        msg in batch(),
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
    ) {
        let mut bytes = msg.to_bytes();
        for (i, v) in flips {
            let i = i.index(bytes.len());
            bytes[i] = v;
        }
        decode_all(&bytes);
        if let Ok(decoded) = StateBatchMsg::decode(&bytes) {
            // Whatever decodes is valid and re-encodes to the same bytes.
            prop_assert_eq!(decoded.to_bytes(), bytes);
        }
    }
}
