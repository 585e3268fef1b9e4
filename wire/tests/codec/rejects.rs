//! Malformed payloads are rejected with a typed error naming the message and the field:
//! non-finite numbers, huge counts (before allocating), invalid bools, tags and UTF-8,
//! non-unit quaternions, the wrong message type.

use wire::{
    peek_kind, ClockMsg, ClockPhase, CommandKindMsg, CommandMsg, DecodeError, EventKindMsg,
    EventMsg, MissionMsg, ScanMsg, SetpointKindMsg, SetpointMsg, StateBatchMsg, ViewMsg, WireMsg,
    YawMsg,
};

use crate::common::*;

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

    // A view announcing u32::MAX drones, then one announcing more rays than it holds.
    let view = ViewMsg {
        episode: 0,
        tick: 0,
        time_s: 0.0,
        id: 0,
        cell: (0, 0),
        states: vec![],
        rays_m: vec![1.0],
    };
    let mut b = view.to_bytes();
    b[36..40].copy_from_slice(&u32::MAX.to_le_bytes());
    assert_eq!(
        ViewMsg::decode(&b),
        Err(DecodeError::Truncated {
            message: "ViewMsg",
            field: "states",
            needed: u32::MAX as usize * 117,
            available: 12,
        })
    );
    let mut b = view.to_bytes();
    b[40..44].copy_from_slice(&2u32.to_le_bytes());
    assert_eq!(
        ViewMsg::decode(&b),
        Err(DecodeError::Truncated {
            message: "ViewMsg",
            field: "rays_m",
            needed: 16,
            available: 8,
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
        ViewMsg::KIND,
    ];
    assert_eq!(kinds, [1, 2, 3, 4, 5, 6, 7, 8]);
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
