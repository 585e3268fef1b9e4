//! Strategies, the generic round-trip and corruption checks, and fixed sample messages.

use proptest::prelude::*;
use wire::{
    peek_kind, ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, DecodeError, DroneStateMsg,
    EventKindMsg, EventMsg, MissionMsg, ScanMsg, SetpointKindMsg, SetpointMsg, StateBatchMsg,
    ViewMsg, WireMsg, YawMsg, WIRE_VERSION,
};

// ---------------------------------------------------------------------------------------------
// Strategies

pub fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -1e4f64..1e4,
        1 => prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
    ]
}

pub fn vec3() -> impl Strategy<Value = [f64; 3]> {
    [finite(), finite(), finite()]
}

pub fn unit_quaternion() -> impl Strategy<Value = [f64; 4]> {
    [-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0]
        .prop_filter("not near zero", |q| {
            q.iter().map(|c| c * c).sum::<f64>() > 0.01
        })
        .prop_map(|q| {
            let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
        })
}

pub fn drone() -> impl Strategy<Value = DroneStateMsg> {
    (
        any::<u32>(),
        any::<bool>(),
        vec3(),
        vec3(),
        unit_quaternion(),
        vec3(),
        finite(),
    )
        .prop_map(|(id, flying, p, v, q, w, t)| DroneStateMsg {
            id,
            flying,
            position_enu_m: p,
            velocity_enu_m_s: v,
            attitude_wxyz: q,
            angular_velocity_flu_rad_s: w,
            stamp_s: t,
        })
}

pub fn batch() -> impl Strategy<Value = StateBatchMsg> {
    (
        any::<u32>(),
        any::<u64>(),
        finite(),
        any::<(i32, i32)>(),
        prop::collection::vec(drone(), 0..6),
    )
        .prop_map(|(episode, tick, time_s, cell, states)| StateBatchMsg {
            episode,
            tick,
            time_s,
            cell,
            states,
        })
}

pub fn scan() -> impl Strategy<Value = ScanMsg> {
    (
        any::<u32>(),
        any::<u64>(),
        any::<u32>(),
        prop::collection::vec(finite(), 0..40),
    )
        .prop_map(|(episode, tick, id, rays_m)| ScanMsg {
            episode,
            tick,
            id,
            rays_m,
        })
}

pub fn view() -> impl Strategy<Value = ViewMsg> {
    (
        (any::<u32>(), any::<u64>(), finite(), any::<u32>()),
        any::<(i32, i32)>(),
        prop::collection::vec(drone(), 0..6),
        prop::collection::vec(finite(), 0..40),
    )
        .prop_map(
            |((episode, tick, time_s, id), cell, states, rays_m)| ViewMsg {
                episode,
                tick,
                time_s,
                id,
                cell,
                states,
                rays_m,
            },
        )
}

pub fn yaw() -> impl Strategy<Value = YawMsg> {
    prop_oneof![
        Just(YawMsg::FollowVelocity),
        finite().prop_map(YawMsg::Angle),
        finite().prop_map(YawMsg::Rate),
    ]
}

pub fn setpoint() -> impl Strategy<Value = SetpointMsg> {
    let kind = prop_oneof![
        (vec3(), yaw()).prop_map(|(velocity_enu_m_s, yaw)| SetpointKindMsg::Velocity {
            velocity_enu_m_s,
            yaw
        }),
        (unit_quaternion(), finite()).prop_map(|(attitude_wxyz, thrust_normalised)| {
            SetpointKindMsg::Attitude {
                attitude_wxyz,
                thrust_normalised,
            }
        }),
    ];
    (any::<u32>(), any::<u64>(), any::<u32>(), kind).prop_map(|(episode, tick, id, setpoint)| {
        SetpointMsg {
            episode,
            tick,
            id,
            setpoint,
        }
    })
}

pub fn event() -> impl Strategy<Value = EventMsg> {
    (
        any::<u32>(),
        any::<u64>(),
        any::<u32>(),
        prop::sample::select(EventKindMsg::ALL),
        any::<Option<u32>>(),
        vec3(),
    )
        .prop_map(
            |(episode, tick, id, kind, other, position_enu_m)| EventMsg {
                episode,
                tick,
                id,
                kind,
                other,
                position_enu_m,
            },
        )
}

pub fn mission() -> impl Strategy<Value = MissionMsg> {
    (
        any::<u32>(),
        any::<u64>(),
        any::<u32>(),
        any::<u32>(),
        any::<bool>(),
        ".{0,60}",
        "\\PC{0,30}",
    )
        .prop_map(
            |(
                episode,
                episode_seed,
                agents,
                control_hz,
                lockstep,
                scenario_toml,
                airframe_toml,
            )| {
                MissionMsg {
                    episode,
                    episode_seed,
                    agents,
                    control_hz,
                    lockstep,
                    scenario_toml,
                    airframe_toml,
                }
            },
        )
}

pub fn clock() -> impl Strategy<Value = ClockMsg> {
    (
        any::<u32>(),
        any::<u64>(),
        finite(),
        prop::sample::select(ClockPhase::ALL),
    )
        .prop_map(|(episode, tick, time_s, phase)| ClockMsg {
            episode,
            tick,
            time_s,
            phase,
        })
}

pub fn command() -> impl Strategy<Value = CommandMsg> {
    (
        any::<Option<u32>>(),
        prop::sample::select(CommandKindMsg::ALL),
    )
        .prop_map(|(target, command)| CommandMsg { target, command })
}

// ---------------------------------------------------------------------------------------------
// Generic checks

/// Round trip, then every strict prefix, a trailing byte, and header corruptions.
pub fn check_codec<M: WireMsg + PartialEq + std::fmt::Debug>(msg: &M) -> Result<(), TestCaseError> {
    let bytes = msg.to_bytes();
    prop_assert_eq!(&bytes[..4], &[b'S', b'T', WIRE_VERSION, M::KIND][..]);
    prop_assert_eq!(&M::decode(&bytes).unwrap(), msg);
    prop_assert_eq!(peek_kind(&bytes).unwrap(), M::KIND);
    // `encode` appends.
    let mut out = vec![0xAA];
    msg.encode(&mut out);
    prop_assert_eq!(&out[1..], &bytes[..]);

    for len in 0..bytes.len() {
        match M::decode(&bytes[..len]) {
            Err(DecodeError::Truncated {
                message,
                needed,
                available,
                ..
            }) => {
                prop_assert_eq!(message, M::NAME);
                prop_assert!(
                    needed > available,
                    "prefix {}: {} <= {}",
                    len,
                    needed,
                    available
                );
            }
            other => prop_assert!(false, "prefix of {} bytes gave {:?}", len, other),
        }
    }

    let mut longer = bytes.clone();
    longer.push(0);
    prop_assert_eq!(
        M::decode(&longer),
        Err(DecodeError::TrailingBytes {
            message: M::NAME,
            extra: 1
        })
    );

    let mut v = bytes.clone();
    v[2] = WIRE_VERSION + 1;
    prop_assert_eq!(
        M::decode(&v),
        Err(DecodeError::WrongVersion {
            message: M::NAME,
            got: WIRE_VERSION + 1,
            expected: WIRE_VERSION
        })
    );

    let mut k = bytes.clone();
    k[3] = M::KIND.wrapping_add(100);
    prop_assert_eq!(
        M::decode(&k),
        Err(DecodeError::WrongKind {
            message: M::NAME,
            got: M::KIND.wrapping_add(100),
            expected: M::KIND
        })
    );

    let mut m = bytes;
    m[0] = b'X';
    prop_assert_eq!(
        M::decode(&m),
        Err(DecodeError::BadMagic {
            message: M::NAME,
            got: [b'X', b'T']
        })
    );
    Ok(())
}

/// Decoding `bytes` as every message type returns (Ok or Err) without panicking.
pub fn decode_all(bytes: &[u8]) {
    let _ = StateBatchMsg::decode(bytes);
    let _ = ScanMsg::decode(bytes);
    let _ = ViewMsg::decode(bytes);
    let _ = SetpointMsg::decode(bytes);
    let _ = EventMsg::decode(bytes);
    let _ = MissionMsg::decode(bytes);
    let _ = ClockMsg::decode(bytes);
    let _ = CommandMsg::decode(bytes);
    let _ = peek_kind(bytes);
}

// ---------------------------------------------------------------------------------------------
// Fixed examples

pub fn sample_drone(id: u32) -> DroneStateMsg {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    DroneStateMsg {
        id,
        flying: id % 2 == 0,
        position_enu_m: [1.5, -2.25, 10.0 + f64::from(id)],
        velocity_enu_m_s: [0.5, 0.0, -0.125],
        attitude_wxyz: [h, 0.0, 0.0, h],
        angular_velocity_flu_rad_s: [0.01, -0.02, 0.03],
        stamp_s: 1_767_225_600.125 + f64::from(id),
    }
}

pub fn sample_batch() -> StateBatchMsg {
    StateBatchMsg {
        episode: 7,
        tick: 0x0102_0304_0506_0708,
        time_s: 12.34,
        cell: (-1, 2),
        states: vec![sample_drone(4), sample_drone(9)],
    }
}

pub fn put_f64_at(bytes: &mut [u8], offset: usize, v: f64) {
    bytes[offset..offset + 8].copy_from_slice(&v.to_le_bytes());
}
