//! Unit tests of the PX4 state machine, with exact times. Expected values come from
//! the PX4 behaviour recorded in ECOSYSTEM.md (heartbeat fields, 1 Hz, COM_OF_LOSS_T
//! = 1.0 s, COM_DISARM_PRFLT = 10 s, > 2 Hz for > 1 s before OFFBOARD).

use super::*;
use mav::masks;
use mav::mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavFrame, MavResult, MavType,
    PositionTargetTypemask, COMMAND_ACK_DATA, COMMAND_LONG_DATA, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};

const GCS: u8 = 255;
const DT: f64 = 0.02;

fn vehicle() -> Px4Vehicle {
    Px4Vehicle::new(1, VehicleConfig::px4_defaults(0.4, 3.0), 0.0)
}

fn view_at(z: f64) -> DroneView {
    DroneView {
        position_enu: Vector3::new(0.0, 0.0, z),
        velocity_enu: Vector3::zeros(),
        attitude_enu_flu: UnitQuaternion::identity(),
        angular_velocity_flu: Vector3::zeros(),
    }
}

fn velocity_setpoint(north: f32, east: f32, down: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: 0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: north,
        vy: east,
        vz: down,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(masks::VELOCITY_YAW_RATE),
        target_system: 1,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

fn command(cmd: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: cmd,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

/// Sends `cmd` and returns the result of its ACK (which must come first, exactly once).
fn run(v: &mut Px4Vehicle, cmd: MavCmd, p: [f32; 7], now: f64) -> (MavResult, Vec<MavMessage>) {
    let out = v.handle(&command(cmd, p), GCS, 190, now);
    let acks: Vec<&COMMAND_ACK_DATA> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => Some(a),
            _ => None,
        })
        .collect();
    assert_eq!(acks.len(), 1, "one ACK for {cmd:?}: {out:?}");
    let a = acks[0];
    assert!(matches!(out[0], MavMessage::COMMAND_ACK(_)), "ACK first");
    assert_eq!(a.command, cmd);
    assert_eq!((a.target_system, a.target_component), (GCS, 190));
    (a.result, out)
}

fn arm(v: &mut Px4Vehicle, now: f64) -> MavResult {
    run(
        v,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        now,
    )
    .0
}

fn offboard(v: &mut Px4Vehicle, now: f64) -> (MavResult, Vec<MavMessage>) {
    run(
        v,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        now,
    )
}

/// Streams velocity setpoints at `hz` from `from` (inclusive) to `to` (exclusive).
fn stream(v: &mut Px4Vehicle, from: f64, to: f64, hz: f64) {
    let mut k = 0;
    loop {
        let t = from + k as f64 / hz;
        if t >= to {
            break;
        }
        assert!(v
            .handle(&velocity_setpoint(0.0, 0.0, 0.0), GCS, 190, t)
            .is_empty());
        k += 1;
    }
}

fn texts(out: &[MavMessage]) -> Vec<String> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(s) => s.text.to_str().ok().map(|t| t.to_string()),
            _ => None,
        })
        .collect()
}

fn heartbeats(out: &[MavMessage]) -> Vec<HEARTBEAT_DATA_COPY> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::HEARTBEAT(h) => Some(HEARTBEAT_DATA_COPY {
                custom_mode: h.custom_mode,
                base_mode: h.base_mode.bits(),
                mavtype: h.mavtype,
                autopilot: h.autopilot,
                system_status: h.system_status,
            }),
            _ => None,
        })
        .collect()
}

#[derive(Debug, PartialEq)]
#[allow(non_camel_case_types)]
struct HEARTBEAT_DATA_COPY {
    custom_mode: u32,
    base_mode: u8,
    mavtype: MavType,
    autopilot: MavAutopilot,
    system_status: MavState,
}

fn landed_state(out: &[MavMessage]) -> Option<MavLandedState> {
    out.iter().rev().find_map(|m| match m {
        MavMessage::EXTENDED_SYS_STATE(e) => Some(e.landed_state),
        _ => None,
    })
}

/// A vehicle armed in OFFBOARD and flying (phase Air) at t = 2 s, having streamed 20 Hz
/// setpoints since t = 0.
fn flying_offboard() -> Px4Vehicle {
    let mut v = vehicle();
    stream(&mut v, 0.0, 2.0, 20.0);
    assert_eq!(arm(&mut v, 2.0), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(offboard(&mut v, 2.0).0, MavResult::MAV_RESULT_ACCEPTED);
    assert!(v.start_flight(2.0));
    v
}

#[test]
fn heartbeat_fields_idle_and_armed_offboard() {
    let mut v = vehicle();
    let (out, control) = v.update(0.0, &view_at(6.0));
    assert_eq!(control, Control::Frozen);
    let hb = heartbeats(&out);
    assert_eq!(
        hb,
        vec![HEARTBEAT_DATA_COPY {
            custom_mode: 0x0304_0000,
            base_mode: Px4Mode::LOITER.base_mode(false),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            system_status: MavState::MAV_STATE_STANDBY,
        }]
    );
    assert_eq!(
        landed_state(&out),
        Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    );
    let mut v = flying_offboard();
    let h = heartbeats(&[v.heartbeat()]);
    assert_eq!(h[0].custom_mode, 0x0006_0000);
    assert_eq!(h[0].base_mode, 0x91);
    assert_eq!(h[0].system_status, MavState::MAV_STATE_ACTIVE);
    v.handle(&velocity_setpoint(0.0, 0.0, 0.0), GCS, 190, 2.0);
    let (out, _) = v.update(2.0, &view_at(6.0));
    assert_eq!(
        landed_state(&out),
        Some(MavLandedState::MAV_LANDED_STATE_IN_AIR)
    );
}

#[test]
fn heartbeat_is_strictly_1_hz_even_across_mode_changes() {
    let mut v = vehicle();
    let mut times = Vec::new();
    for k in 0..=500 {
        let t = k as f64 * DT;
        if k == 130 {
            // A mode change must not bring the next heartbeat forward.
            run(&mut v, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7], t);
        }
        let (out, _) = v.update(t, &view_at(6.0));
        times.extend(std::iter::repeat_n(t, heartbeats(&out).len()));
    }
    assert_eq!(times.len(), 11, "{times:?}"); // 0, 1, …, 10 s
    for w in times.windows(2) {
        assert!((w[1] - w[0] - 1.0).abs() < DT, "{times:?}");
        assert!(w[1] - w[0] >= 1.0 - 1e-9, "never early: {times:?}");
    }
}

#[test]
fn offboard_needs_more_than_1_s_of_setpoints_faster_than_2_hz() {
    use MavResult::*;
    // No stream at all.
    let mut v = vehicle();
    let (r, out) = offboard(&mut v, 5.0);
    assert_eq!(r, MAV_RESULT_TEMPORARILY_REJECTED);
    assert_eq!(
        texts(&out),
        vec!["Switching to Offboard is currently not available".to_string()]
    );
    // 20 Hz, but only for 0.95 s.
    let mut v = vehicle();
    stream(&mut v, 0.0, 0.96, 20.0);
    assert_eq!(offboard(&mut v, 0.96).0, MAV_RESULT_TEMPORARILY_REJECTED);
    // 20 Hz for 1.1 s: accepted.
    stream(&mut v, 1.0, 1.11, 20.0);
    assert_eq!(offboard(&mut v, 1.11).0, MAV_RESULT_ACCEPTED);
    assert_eq!(v.mode(), Px4Mode::OFFBOARD);
    // Exactly 2 Hz for 3 s: every gap is 0.5 s, never a running stream.
    let mut v = vehicle();
    stream(&mut v, 0.0, 3.0, 2.0);
    assert_eq!(offboard(&mut v, 2.6).0, MAV_RESULT_TEMPORARILY_REJECTED);
    // 2.5 Hz for 3 s: accepted.
    let mut v = vehicle();
    stream(&mut v, 0.0, 3.0, 2.5);
    assert_eq!(offboard(&mut v, 2.85).0, MAV_RESULT_ACCEPTED);
    // A stream that stopped 0.6 s ago no longer counts.
    let mut v = vehicle();
    stream(&mut v, 0.0, 2.0, 20.0);
    assert_eq!(offboard(&mut v, 2.55).0, MAV_RESULT_TEMPORARILY_REJECTED);
}

#[test]
fn offboard_loss_failsafe_after_1_s_then_land_touchdown_disarm() {
    let mut v = flying_offboard();
    // Setpoints until t = 3.0 (the last one exactly then): flying the setpoint.
    stream_velocity(&mut v, 2.0, 3.0, 2.0);
    v.handle(&velocity_setpoint(2.0, 0.0, 0.0), GCS, 190, 3.0);
    let (_, c) = v.update(3.0, &view_at(6.0));
    assert_eq!(
        c,
        Control::Velocity(Vector3::new(0.0, 2.0, 0.0)),
        "north = ENU +y"
    );
    // 0.99 s after the last setpoint: still OFFBOARD.
    let (out, _) = v.update(3.99, &view_at(6.0));
    assert_eq!(v.mode(), Px4Mode::OFFBOARD);
    assert!(texts(&out).is_empty());
    // Just past 1.0 s: failsafe, hold in AUTO.LOITER.
    let (out, c) = v.update(4.01, &view_at(6.0));
    assert_eq!(texts(&out), vec!["Failsafe activated".to_string()]);
    assert_eq!(v.mode(), Px4Mode::LOITER);
    assert_eq!(v.failsafes(), 1);
    assert_eq!(c, Control::Velocity(Vector3::zeros()), "holds where it is");
    // Drifted 0.5 m east: flies back at 1 s⁻¹ · 0.5 m.
    let mut drifted = view_at(6.0);
    drifted.position_enu.x = 0.5;
    let (_, c) = v.update(4.03, &drifted);
    assert_eq!(c, Control::Velocity(Vector3::new(-0.5, 0.0, 0.0)));
    // Setpoints coming back do not re-enter OFFBOARD.
    stream_velocity(&mut v, 4.1, 5.0, 2.0);
    v.update(5.0, &view_at(6.0));
    assert_eq!(v.mode(), Px4Mode::LOITER);
    assert!(v.heartbeat() != heartbeats_offboard());
    // 5 s after the failsafe (4.01 + 5): AUTO.LAND, descending at 0.5 m/s.
    v.update(8.99, &view_at(6.0));
    assert_eq!(v.mode(), Px4Mode::LOITER);
    let (out, c) = v.update(9.03, &view_at(6.0));
    assert_eq!(v.mode(), Px4Mode::LAND);
    assert!(!texts(&out).is_empty());
    assert_eq!(c, Control::Velocity(Vector3::new(0.0, 0.0, -0.5)));
    v.set_stream_rate_for_test();
    let (out, _) = v.update(9.05, &view_at(3.0));
    assert_eq!(
        landed_state(&out),
        Some(MavLandedState::MAV_LANDED_STATE_LANDING)
    );
    // At the touchdown height (0.4 m here): touchdown, then landed and disarmed.
    let (_, c) = v.update(12.0, &view_at(0.4));
    assert_eq!(c, Control::Touchdown);
    v.leave(true);
    assert!(!v.armed());
    let (out, c) = v.update(12.02, &view_at(0.4));
    assert_eq!(c, Control::Frozen);
    assert!(texts(&out).contains(&"Landing detected".to_string()));
    let (out, _) = v.update(13.0, &view_at(0.4));
    assert_eq!(
        landed_state(&out),
        Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    );
    let hb = heartbeats(&[v.heartbeat()]);
    assert_eq!(hb[0].base_mode & 0x80, 0, "disarmed");
    assert_eq!(hb[0].system_status, MavState::MAV_STATE_STANDBY);
}

fn heartbeats_offboard() -> MavMessage {
    telemetry::heartbeat(Px4Mode::OFFBOARD, true, MavState::MAV_STATE_ACTIVE)
}

fn stream_velocity(v: &mut Px4Vehicle, from: f64, to: f64, north: f32) {
    let mut t = from;
    while t < to {
        v.handle(&velocity_setpoint(north, 0.0, 0.0), GCS, 190, t);
        t += 0.05;
    }
}

impl Px4Vehicle {
    /// Streams EXTENDED_SYS_STATE at every update (tests read landed_state).
    fn set_stream_rate_for_test(&mut self) {
        if let Some(s) = self.streams.get_mut(&ids::EXTENDED_SYS_STATE) {
            s.interval_s = Some(1e-3);
            s.next_due_s = 0.0;
        }
    }
}

#[test]
fn not_ready_at_the_start_means_failsafe_hold_then_land() {
    let mut v = vehicle();
    assert!(!v.start_flight(1.0));
    assert!(v.armed());
    assert_eq!(v.mode(), Px4Mode::LOITER);
    assert_eq!(v.failsafes(), 1);
    let (out, c) = v.update(1.0, &view_at(6.0));
    assert_eq!(texts(&out), vec!["Failsafe activated".to_string()]);
    assert_eq!(c, Control::Velocity(Vector3::zeros()));
    v.update(6.0, &view_at(6.0));
    assert_eq!(v.mode(), Px4Mode::LAND);
}

#[test]
fn auto_disarm_after_10_s_armed_on_the_ground() {
    let mut v = vehicle();
    v.update(0.0, &view_at(6.0));
    assert_eq!(arm(&mut v, 0.5), MavResult::MAV_RESULT_ACCEPTED);
    let mut t = 0.5;
    while t < 10.49 {
        v.update(t, &view_at(6.0));
        assert!(v.armed(), "still armed at {t}");
        t += DT;
    }
    let (out, _) = v.update(10.5, &view_at(6.0));
    assert!(!v.armed());
    assert_eq!(
        texts(&out),
        vec!["Disarmed by auto preflight disarming".to_string()]
    );
    // Flying vehicles are not auto-disarmed.
    let mut v = flying_offboard();
    for k in 0..700 {
        let t = 2.0 + k as f64 * DT;
        v.handle(&velocity_setpoint(0.0, 0.0, 0.0), GCS, 190, t);
        v.update(t, &view_at(6.0));
    }
    assert!(v.armed());
}

#[test]
fn every_command_is_acked() {
    use MavResult::*;
    let mut v = vehicle();
    v.update(0.0, &view_at(6.0));
    let z = [0.0f32; 7];
    let cases: Vec<(MavCmd, [f32; 7], MavResult)> = vec![
        (
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_ACCEPTED,
        ),
        (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, z, MAV_RESULT_ACCEPTED),
        (
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [7.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_DENIED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            [0.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_DENIED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_TEMPORARILY_REJECTED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            [129.0, 4.0, 6.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_ACCEPTED,
        ),
        (MavCmd::MAV_CMD_NAV_LAND, z, MAV_RESULT_ACCEPTED),
        (MavCmd::MAV_CMD_NAV_TAKEOFF, z, MAV_RESULT_ACCEPTED),
        (
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [105.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_DENIED,
        ),
        (
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [9999.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MAV_RESULT_DENIED,
        ),
        (MavCmd::MAV_CMD_DO_SET_SERVO, z, MAV_RESULT_UNSUPPORTED),
        (MavCmd::MAV_CMD_NAV_WAYPOINT, z, MAV_RESULT_UNSUPPORTED),
    ];
    for (cmd, p, expect) in cases {
        assert_eq!(run(&mut v, cmd, p, 1.0).0, expect, "{cmd:?} {p:?}");
    }
    // Requested messages follow the ACK.
    let (_, out) = run(
        &mut v,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        1.0,
    );
    assert!(matches!(out[1], MavMessage::AUTOPILOT_VERSION(_)));
    // Commands for another system are not ours: no ACK.
    let mut other = command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, z);
    if let MavMessage::COMMAND_LONG(c) = &mut other {
        c.target_system = 2;
    }
    assert!(v.handle(&other, GCS, 190, 1.0).is_empty());
}

#[test]
fn disarm_in_the_air_needs_force_and_then_the_motors_stop() {
    use MavResult::*;
    let mut v = flying_offboard();
    let (r, out) = run(&mut v, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], 2.1);
    assert_eq!(r, MAV_RESULT_TEMPORARILY_REJECTED);
    assert_eq!(
        texts(&out),
        vec!["Disarming denied: not landed".to_string()]
    );
    assert!(v.armed());
    let force = [0.0, FORCE_MAGIC, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        run(&mut v, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, force, 2.2).0,
        MAV_RESULT_ACCEPTED
    );
    let (_, c) = v.update(2.2, &view_at(6.0));
    assert!(matches!(c, Control::Attitude { thrust_normalised, .. } if thrust_normalised == 0.0));
}

#[test]
fn setpoint_kinds_and_frames() {
    let mut v = flying_offboard();
    let mut view = view_at(6.0);
    // Position-only setpoint 2 m north of the drone: v = 1 s⁻¹ · 2 m north.
    let mut m = velocity_setpoint(0.0, 0.0, 0.0);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) = &mut m {
        s.type_mask = PositionTargetTypemask::from_bits_truncate(0x0DF8);
        s.x = 2.0;
        s.z = -6.0;
    }
    v.handle(&m, GCS, 190, 2.1);
    let (_, c) = v.update(2.1, &view);
    assert_eq!(c, Control::Velocity(Vector3::new(0.0, 2.0, 0.0)));
    // Body-frame velocity 1 m/s forward with the nose east (ENU yaw 0 = NED yaw 90°).
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) = &mut m {
        s.type_mask = PositionTargetTypemask::from_bits_truncate(masks::VELOCITY_YAW_RATE);
        #[allow(deprecated)]
        {
            s.coordinate_frame = MavFrame::MAV_FRAME_BODY_NED;
        }
        s.vx = 1.0;
    }
    v.handle(&m, GCS, 190, 2.2);
    let (_, c) = v.update(2.2, &view);
    let Control::Velocity(vel) = c else {
        panic!("{c:?}")
    };
    assert!((vel - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-9, "{vel:?}");
    // Acceleration setpoints are ignored and counted; the last good one stays.
    let before = v.ignored_setpoints();
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) = &mut m {
        s.type_mask = PositionTargetTypemask::from_bits_truncate(0x0C3F);
    }
    v.handle(&m, GCS, 190, 2.3);
    assert_eq!(v.ignored_setpoints(), before + 1);
    // Attitude + thrust: PX4 identity (level, nose north) = ENU yaw 90°.
    let att = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: 0,
        q: [1.0, 0.0, 0.0, 0.0],
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: 0.5,
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::from_bits_truncate(masks::ATTITUDE_THRUST),
        thrust_body: [0.0; 3],
    });
    v.handle(&att, GCS, 190, 2.4);
    view.position_enu.z = 6.0;
    let (_, c) = v.update(2.4, &view);
    let Control::Attitude {
        attitude_enu_flu,
        thrust_normalised,
    } = c
    else {
        panic!("{c:?}")
    };
    assert_eq!(thrust_normalised, 0.5);
    assert!((attitude_enu_flu * Vector3::x() - Vector3::y()).norm() < 1e-9);
}

#[test]
fn message_intervals_and_frames_of_telemetry() {
    let mut v = vehicle();
    // LOCAL_POSITION_NED at 10 Hz instead of 30, EXTENDED_SYS_STATE off.
    let p = [32.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        run(&mut v, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p, 0.0).0,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let off = [245.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    run(&mut v, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, off, 0.0);
    let mut view = view_at(3.0);
    view.position_enu = Vector3::new(1.0, 2.0, 3.0);
    let (mut lpn, mut ess, mut att) = (Vec::new(), 0, 0);
    for k in 0..100 {
        let (out, _) = v.update(k as f64 * DT, &view);
        for m in out {
            match m {
                MavMessage::LOCAL_POSITION_NED(l) => lpn.push(l),
                MavMessage::EXTENDED_SYS_STATE(_) => ess += 1,
                MavMessage::ATTITUDE(_) => att += 1,
                _ => {}
            }
        }
    }
    assert_eq!(lpn.len(), 20, "10 Hz for 2 s");
    assert_eq!(ess, 0);
    assert_eq!(att, 100, "100 Hz capped at the 50 Hz tick");
    // ENU (1, 2, 3) = NED (2, 1, −3).
    assert_eq!((lpn[0].x, lpn[0].y, lpn[0].z), (2.0, 1.0, -3.0));
}

#[test]
fn frames_survive_the_link_with_and_without_signing() {
    use super::super::link::{decode, encode};
    let hb = telemetry::heartbeat(Px4Mode::OFFBOARD, true, MavState::MAV_STATE_ACTIVE);
    let frame = encode(3, 7, &hb, None).expect("encode");
    assert_eq!(frame[0], 0xFD, "MAVLink 2");
    let (msgs, dropped) = decode(&frame, None);
    assert_eq!(dropped, 0);
    assert_eq!(msgs.len(), 1);
    assert_eq!(msgs[0].0.system_id, 3);
    assert_eq!(msgs[0].1, hb);
    // Two frames in one datagram.
    let two = [frame.clone(), frame.clone()].concat();
    assert_eq!(decode(&two, None).0.len(), 2);
    // Signed: accepted with the key, unsigned frames rejected.
    let key = [7u8; 32];
    let tx = SigningData::from_config(SigningConfig::new(key, 0, true, false));
    let rx = SigningData::from_config(SigningConfig::new(key, 0, true, false));
    let signed = encode(3, 8, &hb, Some(&tx)).expect("encode");
    assert_eq!(signed.len(), frame.len() + 13, "13-byte signature");
    assert_eq!(decode(&signed, Some(&rx)).0.len(), 1);
    assert!(
        decode(&frame, Some(&rx)).0.is_empty(),
        "unsigned frame accepted"
    );
    let wrong = SigningData::from_config(SigningConfig::new([8u8; 32], 0, true, false));
    assert!(
        decode(&encode(3, 9, &hb, Some(&tx)).expect("encode"), Some(&wrong))
            .0
            .is_empty()
    );
}

use mav::mavlink::{SigningConfig, SigningData};
