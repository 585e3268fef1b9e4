//! The documented byte layout, built by hand with `to_le_bytes` (independent of the
//! encoder), the stable codes of events and enums, and the zenoh encoding.

use wire::{
    encoding, ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, EventKindMsg, EventMsg, MissionMsg,
    ScanMsg, SetpointKindMsg, SetpointMsg, StateBatchMsg, ViewMsg, WireMsg, YawMsg, ENCODING,
};

use crate::common::*;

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

    // ViewMsg: "<2sBBIQdIiiI" + one 117-byte drone + "<I" + "<1d"; the drone's bytes are
    // those of the same drone in a StateBatchMsg (after its 36-byte header).
    let drone = sample_drone(4);
    let view = ViewMsg {
        episode: 1,
        tick: 2,
        time_s: 0.5,
        id: 4,
        cell: (-1, 3),
        states: vec![drone.clone()],
        rays_m: vec![6.0],
    };
    let mut want = vec![0x53, 0x54, 2, 8, 1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0];
    want.extend_from_slice(&0.5f64.to_le_bytes());
    want.extend_from_slice(&[4, 0, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF, 3, 0, 0, 0, 1, 0, 0, 0]);
    let batch = StateBatchMsg {
        episode: 1,
        tick: 2,
        time_s: 0.5,
        cell: (-1, 3),
        states: vec![drone],
    }
    .to_bytes();
    want.extend_from_slice(&batch[36..]);
    want.extend_from_slice(&[1, 0, 0, 0]);
    want.extend_from_slice(&6.0f64.to_le_bytes());
    assert_eq!(view.to_bytes(), want);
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
