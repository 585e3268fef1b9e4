//! Codec tests through the public API: round trips, the documented byte layout built by hand,
//! and rejection of every kind of malformed payload (never a panic).
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use wire::{
    encoding, peek_kind, ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, DecodeError,
    DroneStateMsg, EventKindMsg, EventMsg, MissionMsg, ScanMsg, SetpointKindMsg, SetpointMsg,
    StateBatchMsg, WireMsg, YawMsg, ENCODING, WIRE_VERSION,
};

// ---------------------------------------------------------------------------------------------
// Strategies

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -1e4f64..1e4,
        1 => prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
    ]
}

fn vec3() -> impl Strategy<Value = [f64; 3]> {
    [finite(), finite(), finite()]
}

fn unit_quaternion() -> impl Strategy<Value = [f64; 4]> {
    [-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0]
        .prop_filter("not near zero", |q| {
            q.iter().map(|c| c * c).sum::<f64>() > 0.01
        })
        .prop_map(|q| {
            let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
        })
}

fn drone() -> impl Strategy<Value = DroneStateMsg> {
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

fn batch() -> impl Strategy<Value = StateBatchMsg> {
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

fn scan() -> impl Strategy<Value = ScanMsg> {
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

fn yaw() -> impl Strategy<Value = YawMsg> {
    prop_oneof![
        Just(YawMsg::FollowVelocity),
        finite().prop_map(YawMsg::Angle),
        finite().prop_map(YawMsg::Rate),
    ]
}

fn setpoint() -> impl Strategy<Value = SetpointMsg> {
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

fn event() -> impl Strategy<Value = EventMsg> {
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

fn mission() -> impl Strategy<Value = MissionMsg> {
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

fn clock() -> impl Strategy<Value = ClockMsg> {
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

fn command() -> impl Strategy<Value = CommandMsg> {
    (
        any::<Option<u32>>(),
        prop::sample::select(CommandKindMsg::ALL),
    )
        .prop_map(|(target, command)| CommandMsg { target, command })
}

// ---------------------------------------------------------------------------------------------
// Generic checks

/// Round trip, then every strict prefix, a trailing byte, and header corruptions.
fn check_codec<M: WireMsg + PartialEq + std::fmt::Debug>(msg: &M) -> Result<(), TestCaseError> {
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
fn decode_all(bytes: &[u8]) {
    let _ = StateBatchMsg::decode(bytes);
    let _ = ScanMsg::decode(bytes);
    let _ = SetpointMsg::decode(bytes);
    let _ = EventMsg::decode(bytes);
    let _ = MissionMsg::decode(bytes);
    let _ = ClockMsg::decode(bytes);
    let _ = CommandMsg::decode(bytes);
    let _ = peek_kind(bytes);
}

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

// ---------------------------------------------------------------------------------------------
// Fixed examples

fn sample_drone(id: u32) -> DroneStateMsg {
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

fn sample_batch() -> StateBatchMsg {
    StateBatchMsg {
        episode: 7,
        tick: 0x0102_0304_0506_0708,
        time_s: 12.34,
        cell: (-1, 2),
        states: vec![sample_drone(4), sample_drone(9)],
    }
}

/// The documented layout, built field by field with `to_le_bytes` (independent of the encoder).
#[test]
fn state_batch_layout_by_hand() {
    let msg = sample_batch();
    let mut want: Vec<u8> = vec![0x53, 0x54, 0x02, 0x01];
    want.extend_from_slice(&7u32.to_le_bytes());
    want.extend_from_slice(&[8, 7, 6, 5, 4, 3, 2, 1]);
    want.extend_from_slice(&12.34f64.to_le_bytes());
    want.extend_from_slice(&(-1i32).to_le_bytes());
    want.extend_from_slice(&[2, 0, 0, 0]);
    want.extend_from_slice(&2u32.to_le_bytes());
    assert_eq!(want.len(), 36);
    for d in &msg.states {
        let start = want.len();
        want.extend_from_slice(&d.id.to_le_bytes());
        want.push(u8::from(d.flying));
        for v in d
            .position_enu_m
            .iter()
            .chain(&d.velocity_enu_m_s)
            .chain(&d.attitude_wxyz)
            .chain(&d.angular_velocity_flu_rad_s)
            .chain(std::iter::once(&d.stamp_s))
        {
            want.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(want.len() - start, 117);
    }
    let got = msg.to_bytes();
    assert_eq!(got, want);
    // Spot-check documented offsets: second drone's id at 36 + 117, its flying byte after it,
    // its attitude w at 36 + 117 + 53 and its stamp at 36 + 117 + 109.
    assert_eq!(&got[153..157], &9u32.to_le_bytes());
    assert_eq!(got[157], 0);
    assert_eq!(
        &got[153 + 53..153 + 61],
        &std::f64::consts::FRAC_1_SQRT_2.to_le_bytes()
    );
    assert_eq!(
        &got[153 + 109..153 + 117],
        &1_767_225_609.125f64.to_le_bytes()
    );
    assert_eq!(got.len(), 36 + 2 * 117);
    assert_eq!(StateBatchMsg::decode(&want).unwrap(), msg);
}

#[test]
fn small_messages_layout_by_hand() {
    // CommandMsg: "<2sBBBIB".
    let cmd = CommandMsg {
        target: Some(0x0A0B_0C0D),
        command: CommandKindMsg::Land,
    };
    assert_eq!(
        cmd.to_bytes(),
        [0x53, 0x54, 2, 7, 1, 0x0D, 0x0C, 0x0B, 0x0A, 4]
    );
    let all = CommandMsg {
        target: None,
        command: CommandKindMsg::Arm,
    };
    assert_eq!(all.to_bytes(), [0x53, 0x54, 2, 7, 0, 0, 0, 0, 0, 0]);

    // ClockMsg: "<2sBBIQdB".
    let clock = ClockMsg {
        episode: 1,
        tick: 2,
        time_s: 0.5,
        phase: ClockPhase::Shutdown,
    };
    let mut want = vec![0x53, 0x54, 2, 6, 1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0];
    want.extend_from_slice(&0.5f64.to_le_bytes());
    want.push(2);
    assert_eq!(clock.to_bytes(), want);

    // SetpointMsg, velocity with a yaw rate: "<2sBBIQIB" + "<3dB" + "<d".
    let sp = SetpointMsg {
        episode: 3,
        tick: 4,
        id: 5,
        setpoint: SetpointKindMsg::Velocity {
            velocity_enu_m_s: [1.0, 2.0, 3.0],
            yaw: YawMsg::Rate(-0.25),
        },
    };
    let mut want = vec![
        0x53, 0x54, 2, 3, 3, 0, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 5, 0, 0, 0, 0,
    ];
    for v in [1.0f64, 2.0, 3.0] {
        want.extend_from_slice(&v.to_le_bytes());
    }
    want.push(2);
    want.extend_from_slice(&(-0.25f64).to_le_bytes());
    assert_eq!(sp.to_bytes(), want);

    // EventMsg: "<2sBBIQIBBI3d".
    let ev = EventMsg {
        episode: 0,
        tick: 9,
        id: 1,
        kind: EventKindMsg::CollisionDrone,
        other: Some(2),
        position_enu_m: [0.0, 0.0, 1.0],
    };
    let mut want = vec![
        0x53, 0x54, 2, 4, 0, 0, 0, 0, 9, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0,
    ];
    want.extend_from_slice(&[2, 1, 2, 0, 0, 0]);
    for v in [0.0f64, 0.0, 1.0] {
        want.extend_from_slice(&v.to_le_bytes());
    }
    assert_eq!(ev.to_bytes(), want);

    // MissionMsg: "<2sBBIQIIBI" + string + "<I" + string.
    let mission = MissionMsg {
        episode: 1,
        episode_seed: 2,
        agents: 3,
        control_hz: 50,
        lockstep: true,
        scenario_toml: "a=1".into(),
        airframe_toml: "é".into(),
    };
    let mut want = vec![0x53, 0x54, 2, 5, 1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0];
    want.extend_from_slice(&[3, 0, 0, 0, 50, 0, 0, 0, 1]);
    want.extend_from_slice(&[3, 0, 0, 0, b'a', b'=', b'1']);
    want.extend_from_slice(&[2, 0, 0, 0, 0xC3, 0xA9]);
    assert_eq!(mission.to_bytes(), want);

    // ScanMsg: "<2sBBIQII" + "<2d".
    let scan = ScanMsg {
        episode: 0,
        tick: 1,
        id: 2,
        rays_m: vec![4.0, 8.5],
    };
    let mut want = vec![0x53, 0x54, 2, 2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0];
    want.extend_from_slice(&[2, 0, 0, 0, 2, 0, 0, 0]);
    want.extend_from_slice(&4.0f64.to_le_bytes());
    want.extend_from_slice(&8.5f64.to_le_bytes());
    assert_eq!(scan.to_bytes(), want);
}

fn put_f64_at(bytes: &mut [u8], offset: usize, v: f64) {
    bytes[offset..offset + 8].copy_from_slice(&v.to_le_bytes());
}

#[test]
fn non_finite_is_rejected_naming_the_field() {
    let batch = sample_batch().to_bytes();
    let mut cases: Vec<(usize, &str)> = vec![(16, "time_s")];
    for base in [36, 36 + 117] {
        for k in 0..3 {
            cases.push((base + 5 + 8 * k, "states.position_enu_m"));
            cases.push((base + 29 + 8 * k, "states.velocity_enu_m_s"));
            cases.push((base + 85 + 8 * k, "states.angular_velocity_flu_rad_s"));
        }
        for k in 0..4 {
            cases.push((base + 53 + 8 * k, "states.attitude_wxyz"));
        }
        cases.push((base + 109, "states.stamp_s"));
    }
    assert_eq!(cases.len(), 1 + 2 * 14);
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for &(offset, field) in &cases {
            let mut b = batch.clone();
            put_f64_at(&mut b, offset, bad);
            match StateBatchMsg::decode(&b) {
                Err(DecodeError::NonFinite {
                    message: "StateBatchMsg",
                    field: f,
                    ..
                }) => assert_eq!(f, field, "offset {offset}"),
                other => panic!("offset {offset}: {other:?}"),
            }
        }
    }

    let scan = ScanMsg {
        episode: 0,
        tick: 0,
        id: 0,
        rays_m: vec![1.0, 2.0, 3.0],
    }
    .to_bytes();
    let mut b = scan.clone();
    put_f64_at(&mut b, 24 + 16, f64::NAN);
    assert!(matches!(
        ScanMsg::decode(&b),
        Err(DecodeError::NonFinite {
            field: "rays_m",
            ..
        })
    ));

    let clock = ClockMsg {
        episode: 0,
        tick: 0,
        time_s: 1.0,
        phase: ClockPhase::Running,
    }
    .to_bytes();
    let mut b = clock.clone();
    put_f64_at(&mut b, 16, f64::NAN);
    assert!(matches!(
        ClockMsg::decode(&b),
        Err(DecodeError::NonFinite {
            field: "time_s",
            ..
        })
    ));

    let event = EventMsg {
        episode: 0,
        tick: 0,
        id: 0,
        kind: EventKindMsg::Arrival,
        other: None,
        position_enu_m: [0.0; 3],
    }
    .to_bytes();
    let mut b = event.clone();
    put_f64_at(&mut b, 26 + 8, f64::INFINITY);
    assert!(matches!(
        EventMsg::decode(&b),
        Err(DecodeError::NonFinite {
            field: "position_enu_m",
            ..
        })
    ));

    for (sp, offset, field) in [
        (
            SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::Angle(0.0),
            },
            21,
            "setpoint.velocity_enu_m_s",
        ),
        (
            SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::Angle(0.0),
            },
            46,
            "setpoint.yaw.angle",
        ),
        (
            SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::Rate(0.0),
            },
            46,
            "setpoint.yaw.rate",
        ),
        (
            SetpointKindMsg::Attitude {
                attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
                thrust_normalised: 0.5,
            },
            29,
            "setpoint.attitude_wxyz",
        ),
        (
            SetpointKindMsg::Attitude {
                attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
                thrust_normalised: 0.5,
            },
            53,
            "setpoint.thrust_normalised",
        ),
    ] {
        let mut b = SetpointMsg {
            episode: 0,
            tick: 0,
            id: 0,
            setpoint: sp,
        }
        .to_bytes();
        put_f64_at(&mut b, offset, f64::NAN);
        match SetpointMsg::decode(&b) {
            Err(DecodeError::NonFinite { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn huge_counts_are_rejected_before_allocating() {
    // A 36-byte StateBatchMsg header announcing u32::MAX drones: rejected from the count alone
    // (the error carries the bytes that count would need; nothing of that size is allocated).
    let mut b = StateBatchMsg {
        episode: 0,
        tick: 0,
        time_s: 0.0,
        cell: (0, 0),
        states: vec![],
    }
    .to_bytes();
    b[32..36].copy_from_slice(&u32::MAX.to_le_bytes());
    assert_eq!(
        StateBatchMsg::decode(&b),
        Err(DecodeError::Truncated {
            message: "StateBatchMsg",
            field: "states",
            needed: u32::MAX as usize * 117,
            available: 0,
        })
    );
    // One drone short of the announced count.
    let mut b = sample_batch().to_bytes();
    b[32..36].copy_from_slice(&3u32.to_le_bytes());
    assert_eq!(
        StateBatchMsg::decode(&b),
        Err(DecodeError::Truncated {
            message: "StateBatchMsg",
            field: "states",
            needed: 351,
            available: 234,
        })
    );

    let mut b = ScanMsg {
        episode: 0,
        tick: 0,
        id: 0,
        rays_m: vec![1.0],
    }
    .to_bytes();
    b[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        ScanMsg::decode(&b),
        Err(DecodeError::Truncated {
            field: "rays_m",
            available: 8,
            ..
        })
    ));

    let mut b = MissionMsg {
        episode: 0,
        episode_seed: 0,
        agents: 0,
        control_hz: 0,
        lockstep: false,
        scenario_toml: "x".into(),
        airframe_toml: String::new(),
    }
    .to_bytes();
    b[25..29].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        MissionMsg::decode(&b),
        Err(DecodeError::Truncated {
            field: "scenario_toml",
            ..
        })
    ));
}

#[test]
fn invalid_bools_tags_and_utf8() {
    let batch = sample_batch().to_bytes();
    let mut b = batch.clone();
    b[36 + 4] = 2;
    assert_eq!(
        StateBatchMsg::decode(&b),
        Err(DecodeError::InvalidBool {
            message: "StateBatchMsg",
            field: "states.flying",
            value: 2
        })
    );

    let ev = EventMsg {
        episode: 0,
        tick: 0,
        id: 0,
        kind: EventKindMsg::ModeChanged,
        other: None,
        position_enu_m: [0.0; 3],
    }
    .to_bytes();
    assert_eq!(ev[20], 13);
    let mut b = ev.clone();
    b[20] = 16;
    assert_eq!(
        EventMsg::decode(&b),
        Err(DecodeError::UnknownTag {
            message: "EventMsg",
            field: "kind",
            tag: 16
        })
    );
    let mut b = ev.clone();
    b[21] = 2;
    assert!(matches!(
        EventMsg::decode(&b),
        Err(DecodeError::UnknownTag {
            field: "other",
            tag: 2,
            ..
        })
    ));

    let sp = SetpointMsg {
        episode: 0,
        tick: 0,
        id: 0,
        setpoint: SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0; 3],
            yaw: YawMsg::FollowVelocity,
        },
    }
    .to_bytes();
    let mut b = sp.clone();
    b[20] = 2;
    assert!(matches!(
        SetpointMsg::decode(&b),
        Err(DecodeError::UnknownTag {
            field: "setpoint",
            tag: 2,
            ..
        })
    ));
    let mut b = sp.clone();
    b[45] = 3;
    assert!(matches!(
        SetpointMsg::decode(&b),
        Err(DecodeError::UnknownTag {
            field: "setpoint.yaw",
            tag: 3,
            ..
        })
    ));

    let mut b = ClockMsg {
        episode: 0,
        tick: 0,
        time_s: 0.0,
        phase: ClockPhase::Running,
    }
    .to_bytes();
    b[24] = 3;
    assert!(matches!(
        ClockMsg::decode(&b),
        Err(DecodeError::UnknownTag { field: "phase", .. })
    ));

    let mut b = CommandMsg {
        target: None,
        command: CommandKindMsg::Hold,
    }
    .to_bytes();
    b[9] = 5;
    assert!(matches!(
        CommandMsg::decode(&b),
        Err(DecodeError::UnknownTag {
            field: "command",
            ..
        })
    ));

    let mission = MissionMsg {
        episode: 0,
        episode_seed: 0,
        agents: 0,
        control_hz: 0,
        lockstep: false,
        scenario_toml: "ab".into(),
        airframe_toml: String::new(),
    }
    .to_bytes();
    let mut b = mission.clone();
    b[24] = 7;
    assert!(matches!(
        MissionMsg::decode(&b),
        Err(DecodeError::InvalidBool {
            field: "lockstep",
            value: 7,
            ..
        })
    ));
    let mut b = mission;
    b[29] = 0xFF;
    assert_eq!(
        MissionMsg::decode(&b),
        Err(DecodeError::InvalidUtf8 {
            message: "MissionMsg",
            field: "scenario_toml"
        })
    );
}

#[test]
fn quaternions_must_be_unit() {
    let mut msg = sample_batch();
    msg.states[1].attitude_wxyz = [1.0, 0.0, 0.0, 0.1];
    match StateBatchMsg::decode(&msg.to_bytes()) {
        Err(DecodeError::NotUnitQuaternion {
            message: "StateBatchMsg",
            field: "states.attitude_wxyz",
            norm,
        }) => assert!((norm - 1.01f64.sqrt()).abs() < 1e-12),
        other => panic!("{other:?}"),
    }
    msg.states[1].attitude_wxyz = [0.0; 4];
    assert!(StateBatchMsg::decode(&msg.to_bytes()).is_err());
    // Within the tolerance.
    msg.states[1].attitude_wxyz = [1.0 + 5e-7, 0.0, 0.0, 0.0];
    assert!(StateBatchMsg::decode(&msg.to_bytes()).is_ok());
    msg.states[1].attitude_wxyz = [1.0 + 2e-6, 0.0, 0.0, 0.0];
    assert!(StateBatchMsg::decode(&msg.to_bytes()).is_err());

    let sp = SetpointMsg {
        episode: 0,
        tick: 0,
        id: 0,
        setpoint: SetpointKindMsg::Attitude {
            attitude_wxyz: [0.5, 0.5, 0.5, 0.6],
            thrust_normalised: 0.4,
        },
    };
    assert!(matches!(
        SetpointMsg::decode(&sp.to_bytes()),
        Err(DecodeError::NotUnitQuaternion {
            field: "setpoint.attitude_wxyz",
            ..
        })
    ));
}

#[test]
fn wrong_message_type_and_peek() {
    let clock = ClockMsg {
        episode: 0,
        tick: 0,
        time_s: 0.0,
        phase: ClockPhase::EpisodeEnd,
    }
    .to_bytes();
    assert_eq!(peek_kind(&clock), Ok(ClockMsg::KIND));
    assert_eq!(
        CommandMsg::decode(&clock),
        Err(DecodeError::WrongKind {
            message: "CommandMsg",
            got: 6,
            expected: 7
        })
    );
    assert!(matches!(
        peek_kind(b"ST"),
        Err(DecodeError::Truncated {
            field: "version",
            ..
        })
    ));
    assert!(matches!(
        peek_kind(b"ST\x03\x01"),
        Err(DecodeError::WrongVersion { got: 3, .. })
    ));
    // A version-1 payload (before `stamp_s`) is refused, not misread.
    assert!(matches!(
        peek_kind(b"ST\x01\x01"),
        Err(DecodeError::WrongVersion {
            got: 1,
            expected: 2,
            ..
        })
    ));
    assert_eq!(peek_kind(b"ST\x02\x01"), Ok(1));
    let kinds = [
        StateBatchMsg::KIND,
        ScanMsg::KIND,
        SetpointMsg::KIND,
        EventMsg::KIND,
        MissionMsg::KIND,
        ClockMsg::KIND,
        CommandMsg::KIND,
    ];
    assert_eq!(kinds, [1, 2, 3, 4, 5, 6, 7]);
}

#[test]
fn error_messages_name_message_and_field() {
    let mut b = sample_batch().to_bytes();
    put_f64_at(&mut b, 36 + 29, f64::NAN);
    let msg = StateBatchMsg::decode(&b).unwrap_err().to_string();
    assert!(
        msg.contains("StateBatchMsg") && msg.contains("states.velocity_enu_m_s"),
        "{msg}"
    );
    let msg = StateBatchMsg::decode(&b[..10]).unwrap_err().to_string();
    assert!(
        msg.contains("StateBatchMsg")
            && msg.contains("`tick`")
            && msg.contains("needs 8")
            && msg.contains("2 left"),
        "{msg}"
    );
    let mut b = sample_batch().to_bytes();
    b[2] = 9;
    let msg = StateBatchMsg::decode(&b).unwrap_err().to_string();
    assert!(
        msg.contains("version 9") && msg.contains("version 2"),
        "{msg}"
    );
}

#[test]
fn event_and_enum_codes_are_stable() {
    let codes: Vec<u8> = EventKindMsg::ALL.iter().map(|k| k.code()).collect();
    assert_eq!(codes, (0..16).collect::<Vec<u8>>());
    assert_eq!(
        EventKindMsg::from_code(2),
        Some(EventKindMsg::CollisionDrone)
    );
    assert_eq!(EventKindMsg::from_code(14), Some(EventKindMsg::Ready));
    assert_eq!(
        EventKindMsg::from_code(15),
        Some(EventKindMsg::CorridorReentry)
    );
    assert_eq!(EventKindMsg::from_code(16), None);
    assert_eq!(ClockPhase::Shutdown.code(), 2);
    assert_eq!(CommandKindMsg::Land.code(), 4);
    assert_eq!(CommandKindMsg::ALL.len(), 5);
}

#[test]
fn zenoh_encoding() {
    let e = encoding();
    assert_eq!(e.to_string(), ENCODING);
    assert_eq!(zenoh::bytes::Encoding::from(ENCODING), e);
    assert!(wire::is_wire_encoding(&e));
    assert!(!wire::is_wire_encoding(
        &zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM
    ));
    assert!(!wire::is_wire_encoding(
        &zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema("starling-v1")
    ));
}
