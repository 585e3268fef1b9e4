//! Unit tests of the flight sequence (exact times, no network).
#![allow(clippy::unwrap_used)]

use super::*;
use wire::{ClockPhase, YawMsg};

const DT: f64 = 0.05; // 20 Hz

fn px4(auto: bool) -> Handshake {
    Handshake::new(Autopilot::Px4, Timing::default(), auto, Vec::new())
}

fn sends(actions: &[Action]) -> Vec<CommandSpec> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Send(s, _) => Some(*s),
            _ => None,
        })
        .collect()
}

fn on_ground() -> VehicleView {
    VehicleView {
        armed: false,
        custom_mode: Px4Mode::LOITER.custom_mode(),
        altitude_m: Some(0.0),
        ..VehicleView::default()
    }
}

/// Runs the machine at 20 Hz from `t0` to `t1`, recording (time, sends, streamed?).
fn run(
    h: &mut Handshake,
    t0: f64,
    t1: f64,
    v: &VehicleView,
) -> Vec<(f64, Vec<CommandSpec>, Option<Stream>)> {
    let mut log = Vec::new();
    let mut t = t0;
    while t < t1 - 1e-9 {
        let a = h.step(t, v);
        log.push((t, sends(&a), h.stream(v)));
        t += DT;
    }
    log
}

#[test]
fn px4_order_stream_before_offboard_then_arm_mode_climb() {
    let mut h = px4(true);
    let mut v = on_ground();
    assert!(h.link_up(0.0).is_empty());
    let log = run(&mut h, 0.0, 1.5, &v);
    // Streaming from the first tick, zero velocity.
    assert_eq!(
        log[0].2,
        Some(Stream::Setpoint(SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0; 3],
            yaw: YawMsg::Rate(0.0)
        }))
    );
    // ARM first sent at ≥ 1.2 s, after ≥ 24 streamed ticks.
    let (t_arm, _, _) = log.iter().find(|(_, s, _)| !s.is_empty()).unwrap();
    assert!(*t_arm >= 1.2 - 1e-9, "{t_arm}");
    let streamed = log
        .iter()
        .filter(|(t, _, s)| t < t_arm && s.is_some())
        .count();
    assert!(streamed >= 24, "{streamed}");
    assert_eq!(*h.phase(), Phase::Arm);
    let a = h.on_ack(
        1.5,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(sends(&a), vec![]);
    assert_eq!(*h.phase(), Phase::Mode);
    v.armed = true;
    let a = h.step(1.55, &v);
    assert_eq!(sends(&a), vec![CommandSpec::set_mode(6, 0)]);
    assert_eq!(sends(&a)[0].params[..3], [1.0, 6.0, 0.0]);
    assert!(
        h.stream(&v).is_some(),
        "still streaming while the mode is requested"
    );
    h.on_ack(
        1.56,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(*h.phase(), Phase::Climb);
    assert_eq!(
        h.stream(&v),
        Some(Stream::Setpoint(SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0, 0.0, 1.0],
            yaw: YawMsg::Rate(0.0)
        }))
    );
    v.custom_mode = Px4Mode::OFFBOARD.custom_mode();
    v.altitude_m = Some(4.6);
    h.step(2.0, &v);
    assert_eq!(*h.phase(), Phase::Climb, "4.6 < 5 − 0.3");
    v.altitude_m = Some(4.71);
    h.step(2.05, &v);
    assert_eq!(*h.phase(), Phase::Mission);
}

#[test]
fn retries_on_rejection_and_silence_then_fails_with_the_command_named() {
    let mut h = px4(true);
    let v = on_ground();
    h.link_up(0.0);
    run(&mut h, 0.0, 1.25, &v); // ARM #1 at 1.2 s
    assert_eq!(*h.phase(), Phase::Arm);
    h.on_ack(
        1.21,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        &v,
    );
    // Not resent before the interval, resent after it, with confirmation 1.
    assert!(sends(&h.step(1.5, &v)).is_empty());
    let a = h.step(1.71, &v);
    assert_eq!(
        a.iter().find(|x| matches!(x, Action::Send(..))),
        Some(&Action::Send(CommandSpec::arm(), 1))
    );
    h.on_ack(
        1.72,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_DENIED,
        &v,
    );
    // An ACK for another command is ignored.
    h.on_ack(
        1.73,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(*h.phase(), Phase::Arm);
    // No ACK at all from now on: attempts 3, 4, 5, then failure.
    let log = run(&mut h, 1.75, 5.0, &v);
    let n: usize = log.iter().map(|(_, s, _)| s.len()).sum();
    assert_eq!(n, 3);
    match h.phase() {
        Phase::Failed(e) => {
            assert!(e.contains("MAV_CMD_COMPONENT_ARM_DISARM"), "{e}");
            assert!(e.contains("5 attempt"), "{e}");
            assert!(e.contains("DENIED"), "{e}");
        }
        p => panic!("{p:?}"),
    }
    assert_eq!(h.stream(&v), None);
    // An operator command restarts the sequence.
    h.command(5.0, CommandKindMsg::Start);
    h.step(5.05, &v);
    assert!(matches!(h.phase(), Phase::PreStream { .. }));
}

#[test]
fn in_progress_waits_and_unsupported_fails_at_once() {
    let mut h = px4(true);
    let mut v = on_ground();
    h.link_up(0.0);
    run(&mut h, 0.0, 1.25, &v);
    h.on_ack(
        1.21,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_IN_PROGRESS,
        &v,
    );
    let log = run(&mut h, 1.25, 6.0, &v);
    assert!(
        log.iter().all(|(_, s, _)| s.is_empty()),
        "no resend while in progress"
    );
    h.on_ack(
        6.0,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(*h.phase(), Phase::Mode);
    v.armed = true;
    h.step(6.05, &v);
    h.on_ack(
        6.06,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavResult::MAV_RESULT_UNSUPPORTED,
        &v,
    );
    assert!(
        matches!(h.phase(), Phase::Failed(e) if e.contains("MAV_CMD_DO_SET_MODE(1, 6, 0)") && e.contains("UNSUPPORTED"))
    );
}

#[test]
fn manual_goals_and_skipping_satisfied_steps() {
    let mut h = px4(false);
    let mut v = on_ground();
    h.link_up(0.0);
    assert!(run(&mut h, 0.0, 3.0, &v)
        .iter()
        .all(|(_, s, st)| s.is_empty() && st.is_none()));
    // Operator arm: stream, arm, then armed on the ground (no mode request).
    h.command(3.0, CommandKindMsg::Arm);
    run(&mut h, 3.0, 4.3, &v);
    h.on_ack(
        4.3,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(*h.phase(), Phase::Armed);
    v.armed = true;
    assert!(sends(&h.step(4.4, &v)).is_empty());
    assert!(h.stream(&v).is_some());
    // A vehicle already in OFFBOARD above the altitude: takeoff needs only the
    // (idempotent) mode request, no climb.
    v.custom_mode = Px4Mode::OFFBOARD.custom_mode();
    v.altitude_m = Some(6.0);
    h.command(4.5, CommandKindMsg::Takeoff);
    let a = h.step(4.5, &v);
    assert_eq!(sends(&a).len(), 1, "{a:?}");
    h.on_ack(
        4.5,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(*h.phase(), Phase::Hover);
    h.command(4.6, CommandKindMsg::Start);
    assert_eq!(*h.phase(), Phase::Mission);
    h.command(4.7, CommandKindMsg::Hold);
    assert_eq!(*h.phase(), Phase::Hold);
    let sp = SetpointKindMsg::Velocity {
        velocity_enu_m_s: [1.0, 2.0, 0.0],
        yaw: YawMsg::FollowVelocity,
    };
    h.on_agent_setpoint(4.7, sp);
    assert_eq!(
        h.stream(&v),
        Some(Stream::Setpoint(SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0; 3],
            yaw: YawMsg::Rate(0.0)
        })),
        "hold ignores the agent"
    );
    h.command(4.8, CommandKindMsg::Start);
    assert_eq!(h.stream(&v), Some(Stream::Setpoint(sp)));
}

fn in_mission() -> (Handshake, VehicleView) {
    let mut h = px4(true);
    let v = VehicleView {
        armed: true,
        custom_mode: Px4Mode::OFFBOARD.custom_mode(),
        altitude_m: Some(6.0),
        ..VehicleView::default()
    };
    h.link_up(0.0);
    run(&mut h, 0.0, 1.3, &v);
    assert_eq!(
        *h.phase(),
        Phase::Mode,
        "armed: no ARM, but the mode is asked for"
    );
    h.on_ack(
        1.3,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(
        *h.phase(),
        Phase::Mission,
        "armed + offboard + at altitude: no climb"
    );
    (h, v)
}

fn hold_at(p: [f64; 3], yaw: f64) -> Option<Stream> {
    Some(Stream::Position {
        position_enu_m: p,
        yaw_enu_rad: Some(yaw),
    })
}

#[test]
fn a_bridge_that_never_hears_its_agent_holds_position_then_lands() {
    let (mut h, mut v) = in_mission();
    v.position_enu_m = Some([1.0, 2.0, 6.0]);
    v.velocity_enu_m_s = Some([0.0; 3]);
    v.yaw_enu_rad = Some(0.5);
    // Before the agent's first setpoint: a position hold where the mission began.
    let a = h.step(1.35, &v);
    assert!(sends(&a).is_empty());
    assert_eq!(h.stream(&v), hold_at([1.0, 2.0, 6.0], 0.5));
    // The vehicle drifts: the hold keeps the point where it began.
    v.position_enu_m = Some([1.4, 2.1, 6.3]);
    assert!(h.step(1.75, &v).is_empty());
    assert_eq!(h.stream(&v), hold_at([1.0, 2.0, 6.0], 0.5));
    // Past the hold timeout with no agent ever heard: still the same hold, no event yet.
    let a = h.step(1.85, &v);
    assert!(a.is_empty(), "{a:?}");
    assert_eq!(h.stream(&v), hold_at([1.0, 2.0, 6.0], 0.5));
    // 5 s after the mission began: a failsafe event and the landing.
    let log = run(&mut h, 1.9, 6.3, &v);
    assert!(log.iter().all(|(_, s, _)| s.is_empty()));
    let a = h.step(6.35, &v);
    assert_eq!(sends(&a), vec![CommandSpec::px4_land()]);
    assert!(a.contains(&Action::Event(EventKindMsg::Failsafe)), "{a:?}");
    assert_eq!(*h.phase(), Phase::Land);
}

#[test]
fn agent_silence_holds_position_then_lands() {
    let (mut h, mut v) = in_mission();
    v.position_enu_m = Some([0.0, 0.0, 6.0]);
    v.velocity_enu_m_s = Some([1.0, 0.0, 0.0]);
    v.yaw_enu_rad = Some(0.0);
    let sp = SetpointKindMsg::Velocity {
        velocity_enu_m_s: [1.0, 0.0, 0.0],
        yaw: YawMsg::FollowVelocity,
    };
    h.on_agent_setpoint(10.0, sp);
    assert_eq!(h.stream(&v), Some(Stream::Setpoint(sp)));
    let a = h.step(10.45, &v);
    assert!(a.is_empty());
    assert_eq!(h.stream(&v), Some(Stream::Setpoint(sp)));
    // Silent past 0.5 s: a position hold where it was when the silence began.
    v.position_enu_m = Some([0.55, 0.0, 6.0]);
    let a = h.step(10.55, &v);
    assert!(a.contains(&Action::Event(EventKindMsg::Failsafe)));
    v.position_enu_m = Some([0.9, 0.1, 6.0]);
    assert_eq!(h.stream(&v), hold_at([0.55, 0.0, 6.0], 0.0));
    // Back within the land timeout: rejoined.
    let a = h.on_agent_setpoint(12.0, sp);
    assert!(a.contains(&Action::Event(EventKindMsg::AgentRejoined)));
    assert_eq!(h.stream(&v), Some(Stream::Setpoint(sp)));
    // Silent again past 5 s: hold, then land.
    let log = run(&mut h, 12.05, 17.0, &v);
    assert!(log.iter().all(|(_, s, _)| s.is_empty()));
    assert_eq!(h.stream(&v), hold_at([0.9, 0.1, 6.0], 0.0));
    let a = h.step(17.05, &v);
    assert_eq!(sends(&a), vec![CommandSpec::px4_land()]);
    assert!(a.contains(&Action::Event(EventKindMsg::Failsafe)));
    assert_eq!(*h.phase(), Phase::Land);
    assert_eq!(h.stream(&v), None);
    // Landed and disarmed by us: no re-run even with --arm.
    let mut d = v;
    d.armed = false;
    h.step(30.0, &d);
    assert_eq!(h.goal(), Goal::Idle);
    assert!(run(&mut h, 30.0, 33.0, &d)
        .iter()
        .all(|(_, s, st)| s.is_empty() && st.is_none()));
}

/// The episode sequence of a world server: the mission's start pose, the transit there
/// (velocity toward it, capped), the hold there and Ready, the agent from the first running
/// clock, the hold at the episode's end, the next mission's start pose.
#[test]
fn episodes_fly_to_the_start_pose_hold_there_and_start_on_the_clock() {
    let (mut h, mut v) = in_mission();
    v.position_enu_m = Some([-10.0, 4.0, 5.0]);
    v.velocity_enu_m_s = Some([0.0; 3]);
    v.yaw_enu_rad = Some(0.0);
    let a = h.on_mission(2.0, 0, [0.0, 0.0, 6.0]);
    assert!(a.iter().any(|x| matches!(x, Action::Log(_))));
    assert_eq!(
        *h.phase(),
        Phase::Goto {
            start_enu_m: [0.0, 0.0, 6.0]
        }
    );
    // 10.8 m away: the transit's 1 s⁻¹ · (10, −4, 1) capped at 3 m/s.
    let d = (100.0f64 + 16.0 + 1.0).sqrt();
    match h.stream(&v) {
        Some(Stream::Setpoint(SetpointKindMsg::Velocity {
            velocity_enu_m_s: [x, y, z],
            ..
        })) => {
            assert!((x - 3.0 * 10.0 / d).abs() < 1e-12, "{x}");
            assert!((y + 3.0 * 4.0 / d).abs() < 1e-12, "{y}");
            assert!((z - 3.0 / d).abs() < 1e-12, "{z}");
        }
        s => panic!("{s:?}"),
    }
    // Running clocks of another episode change nothing; the same mission again neither.
    assert!(h.on_clock(2.1, 7, ClockPhase::Running, &v).is_empty());
    assert!(h.on_mission(2.1, 0, [0.0, 0.0, 6.0]).is_empty());
    // Near but still moving: not there yet.
    v.position_enu_m = Some([0.1, 0.1, 6.1]);
    v.velocity_enu_m_s = Some([0.5, 0.0, 0.0]);
    assert!(!h.step(20.0, &v).contains(&Action::Ready(0)));
    // Within 0.3 m and below 0.3 m/s: at the start pose, a position hold there, Ready.
    v.velocity_enu_m_s = Some([0.1, 0.0, 0.0]);
    let a = h.step(20.05, &v);
    assert!(a.contains(&Action::Ready(0)), "{a:?}");
    assert_eq!(h.stream(&v), hold_at([0.0, 0.0, 6.0], 0.0));
    // The episode's first running clock hands over to the agent.
    h.on_clock(25.0, 0, ClockPhase::Running, &v);
    assert_eq!(*h.phase(), Phase::Mission);
    let sp = SetpointKindMsg::Velocity {
        velocity_enu_m_s: [2.0, 0.0, 0.0],
        yaw: YawMsg::FollowVelocity,
    };
    h.on_agent_setpoint(25.02, sp);
    assert_eq!(h.stream(&v), Some(Stream::Setpoint(sp)));
    // An arrived drone is held by the world server (operator hold to it).
    v.position_enu_m = Some([78.0, 1.0, 6.0]);
    h.command(40.0, CommandKindMsg::Hold);
    h.step(40.05, &v);
    assert_eq!(*h.phase(), Phase::Hold);
    assert_eq!(h.stream(&v), hold_at([78.0, 1.0, 6.0], 0.0));
    h.on_clock(41.0, 0, ClockPhase::EpisodeEnd, &v);
    assert_eq!(*h.phase(), Phase::Hold);
    // The next mission: back to its start pose.
    h.on_mission(42.0, 1, [2.5, 0.0, 6.0]);
    assert_eq!(
        *h.phase(),
        Phase::Goto {
            start_enu_m: [2.5, 0.0, 6.0]
        }
    );
    // An episode that starts before the vehicle got there: it holds, out of that episode.
    h.on_clock(43.0, 1, ClockPhase::Running, &v);
    assert_eq!(*h.phase(), Phase::Hold);
    h.step(43.05, &v);
    assert_eq!(h.stream(&v), hold_at([78.0, 1.0, 6.0], 0.0));
}

#[test]
fn land_is_sent_immediately_from_any_phase() {
    let (mut h, _) = in_mission();
    let a = h.command(2.0, CommandKindMsg::Land);
    assert_eq!(
        a.iter().find(|x| matches!(x, Action::Send(..))),
        Some(&Action::Send(CommandSpec::px4_land(), 0))
    );
    let mut h = px4(false);
    h.link_up(0.0);
    assert_eq!(
        sends(&h.command(0.1, CommandKindMsg::Land)),
        vec![CommandSpec::px4_land()]
    );
}

#[test]
fn disarm_after_flight_reruns_with_auto_and_mode_takeover_yields() {
    let (mut h, v) = in_mission();
    let mut d = v;
    d.armed = false;
    d.custom_mode = Px4Mode::LOITER.custom_mode();
    h.step(2.0, &d);
    assert_eq!(h.goal(), Goal::Mission);
    h.step(2.05, &d);
    assert!(
        matches!(h.phase(), Phase::PreStream { .. }),
        "{:?}",
        h.phase()
    );
    // A pilot switching out of OFFBOARD mid-mission.
    let (mut h, v) = in_mission();
    let mut p = v;
    p.custom_mode = Px4Mode::POSCTL.custom_mode();
    h.step(2.0, &p);
    assert_eq!(*h.phase(), Phase::Yielded);
    assert_eq!(h.stream(&v), None);
    assert!(run(&mut h, 2.0, 5.0, &p)
        .iter()
        .all(|(_, s, _)| s.is_empty()));
}

#[test]
fn link_loss_clears_the_agent_setpoint() {
    let (mut h, v) = in_mission();
    let sp = SetpointKindMsg::Velocity {
        velocity_enu_m_s: [1.0, 0.0, 0.0],
        yaw: YawMsg::FollowVelocity,
    };
    h.on_agent_setpoint(2.0, sp);
    h.link_lost();
    assert_eq!(h.stream(&v), None);
    h.on_agent_setpoint(2.1, sp); // during the loss: dropped
    h.link_up(3.0);
    run(&mut h, 3.0, 4.5, &v);
    assert_eq!(
        *h.phase(),
        Phase::Mode,
        "after a relink the mode is asked for again"
    );
    h.on_ack(
        4.5,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(*h.phase(), Phase::Mission);
    assert_eq!(
        h.stream(&v),
        Some(Stream::Setpoint(SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0; 3],
            yaw: YawMsg::Rate(0.0)
        })),
        "no replay of the old setpoint"
    );
    h.on_agent_setpoint(4.5, sp);
    assert_eq!(h.stream(&v), Some(Stream::Setpoint(sp)));
}

#[test]
fn message_intervals_are_requested_one_by_one_with_retries() {
    let specs = vec![
        CommandSpec::message_interval(32, 50.0),
        CommandSpec::message_interval(31, 50.0),
    ];
    let mut h = Handshake::new(Autopilot::Px4, Timing::default(), false, specs.clone());
    let v = on_ground();
    let a = h.link_up(0.0);
    assert_eq!(sends(&a), vec![specs[0]]);
    assert_eq!(specs[0].params[1], 20_000.0);
    let a = h.on_ack(
        0.01,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(sends(&a), vec![specs[1]]);
    // The second is never acknowledged: 5 sends, then a warning, no failure of the flight.
    let log = run(&mut h, 0.05, 4.0, &v);
    let n: usize = log.iter().map(|(_, s, _)| s.len()).sum();
    assert_eq!(n, 4);
    assert_eq!(*h.phase(), Phase::Idle);
}

#[test]
fn ardupilot_guided_arm_takeoff_without_streaming() {
    let mut h = Handshake::new(Autopilot::Ardupilot, Timing::default(), true, Vec::new());
    let mut v = VehicleView {
        armed: false,
        custom_mode: ardupilot::STABILIZE,
        altitude_m: Some(0.0),
        ..VehicleView::default()
    };
    h.link_up(0.0);
    let a = h.step(0.0, &v);
    assert_eq!(sends(&a), vec![CommandSpec::set_mode(4, 0)]);
    assert_eq!(h.stream(&v), None);
    let a = h.on_ack(
        0.1,
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert!(sends(&a).is_empty());
    assert_eq!(sends(&h.step(0.15, &v)), vec![CommandSpec::arm()]);
    v.custom_mode = ardupilot::GUIDED;
    h.on_ack(
        0.2,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    v.armed = true;
    let a = h.step(0.25, &v);
    assert_eq!(sends(&a), vec![CommandSpec::takeoff(5.0)]);
    h.on_ack(
        0.3,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        MavResult::MAV_RESULT_ACCEPTED,
        &v,
    );
    assert_eq!(*h.phase(), Phase::Climb);
    assert_eq!(
        h.stream(&v),
        None,
        "no setpoints during the ArduPilot take-off"
    );
    v.altitude_m = Some(4.8);
    h.step(5.0, &v);
    assert_eq!(*h.phase(), Phase::Mission);
    assert!(h.stream(&v).is_some());
    assert_eq!(
        sends(&h.command(6.0, CommandKindMsg::Land)),
        vec![CommandSpec::set_mode(9, 0)]
    );
}

#[test]
fn arm_flag_retries_a_failed_sequence_and_manual_mode_does_not() {
    for auto in [true, false] {
        let mut h = px4(auto);
        let v = on_ground();
        h.link_up(0.0);
        if !auto {
            h.command(0.0, CommandKindMsg::Arm);
        }
        // ARM never ACKed: sent at 1.2, 1.7, 2.2, 2.7, 3.2 s, failed at 3.7 s.
        let log = run(&mut h, 0.0, 4.5, &v);
        let arms = log.iter().filter(|(_, s, _)| !s.is_empty()).count();
        assert_eq!(arms, 5, "bounded attempts");
        assert!(matches!(h.phase(), Phase::Failed(_)), "{:?}", h.phase());
        run(&mut h, 4.5, 3.7 + AUTO_RETRY_S + 0.3, &v);
        if auto {
            assert!(
                matches!(h.phase(), Phase::PreStream { .. }),
                "--arm tries again: {:?}",
                h.phase()
            );
        } else {
            assert!(matches!(h.phase(), Phase::Failed(_)), "{:?}", h.phase());
        }
    }
}
