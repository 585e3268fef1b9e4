//! MAVLink messages ↔ wire messages, with the frame conversions of [`mav::frames`].
//!
//! - Vehicle → Zenoh: ODOMETRY ([`drone_state_from_odometry`]; pose in MAV_FRAME_LOCAL_NED,
//!   velocity in MAV_FRAME_BODY_FRD or MAV_FRAME_LOCAL_NED), or LOCAL_POSITION_NED + the latest
//!   ATTITUDE_QUATERNION ([`drone_state`], the fallback) → [`DroneStateMsg`]:
//!   `position_enu = origin_enu + ned_to_enu(x, y, z)`, `velocity_enu = ned_to_enu(v_ned)`
//!   (`v_ned = q_ned_frd · v_frd` for a body-frame ODOMETRY velocity), the attitude from (body
//!   FRD → world NED) to (body FLU → world ENU), body rates FRD → FLU. Both give the same state
//!   for the same physical state.
//! - Time: [`ClockOffset`] maps the autopilot's boot clock (ODOMETRY.time_usec,
//!   LOCAL_POSITION_NED.time_boot_ms) to UNIX time for [`DroneStateMsg::stamp_s`].
//! - Zenoh → vehicle: a [`SetpointKindMsg`] → SET_POSITION_TARGET_LOCAL_NED (frame
//!   MAV_FRAME_LOCAL_NED, velocity ENU → NED) or SET_ATTITUDE_TARGET (attitude ENU/FLU →
//!   NED/FRD, thrust, body rates ignored).
//!
//! Yaw of a velocity setpoint:
//! - [`YawMsg::Rate`]: type_mask 0x05C7, `yaw_rate_ned = −rate_enu`.
//! - [`YawMsg::Angle`]: type_mask 0x09C7, `yaw_ned = π/2 − yaw_enu`.
//! - [`YawMsg::FollowVelocity`]: type_mask 0x09C7 with the absolute yaw of the model's heading
//!   rule (`flock::env`, `sim-server`'s vehicles): the nose follows the *commanded* horizontal
//!   velocity, `ψ_ref = atan2(v_n, v_e)` whenever its speed exceeds [`FOLLOW_MIN_SPEED_M_S`],
//!   and keeps its last value below it ([`FollowYaw`]; it starts from the vehicle's own yaw,
//!   and is 0x05C7 with a zero rate while neither is known). The autopilot's attitude loop
//!   then turns the nose as the model's does (PX4: `MC_YAW_P`, `MC_YAWRATE_MAX`; the model:
//!   3 s⁻¹ up to 3 rad/s). A learned policy observes and acts in its heading frame, so a nose
//!   that lags the velocity puts it in states it never saw: a rate-limited turn (1 rad/s)
//!   cost PX4 SITL runs drones that left the swarm and never came back.

use mav::frames;
use mav::masks;
use mav::mavlink::dialects::common::{
    AttitudeTargetTypemask, MavFrame, MavMessage, PositionTargetTypemask, LOCAL_POSITION_NED_DATA,
    ODOMETRY_DATA, SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use record::vehicle::VehicleSetpoint;
use wire::{DecodeError, DroneStateMsg, SetpointKindMsg, SetpointMsg, WireMsg, YawMsg, READY_TICK};

/// At or below this commanded horizontal speed [`YawMsg::FollowVelocity`] keeps its heading,
/// m/s (the model's threshold: `|v_xy|² > 0.09`).
pub const FOLLOW_MIN_SPEED_M_S: f64 = 0.3;

/// The vehicle's attitude as MAVLink reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeNed {
    /// Body FRD → world NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Body rates (roll, pitch, yaw speed), FRD, rad/s.
    pub rates_frd_rad_s: Vector3<f64>,
}

impl AttitudeNed {
    /// From ATTITUDE_QUATERNION's q1..q4 and rates; `None` if the quaternion is not a finite
    /// unit quaternion.
    pub fn from_quaternion(q: [f32; 4], rates: [f32; 3]) -> Option<AttitudeNed> {
        let q = frames::quaternion_from_wxyz(q)?;
        let r = Vector3::new(
            f64::from(rates[0]),
            f64::from(rates[1]),
            f64::from(rates[2]),
        );
        r.iter().all(|x| x.is_finite()).then_some(AttitudeNed {
            q_ned_frd: q,
            rates_frd_rad_s: r,
        })
    }

    /// Yaw in the ENU convention (0 = east, counter-clockwise), rad.
    pub fn yaw_enu(&self) -> f64 {
        let q = frames::attitude_ned_frd_to_enu_flu(&self.q_ned_frd);
        let x = q * Vector3::x();
        x.y.atan2(x.x)
    }
}

fn vec3(x: f32, y: f32, z: f32) -> Vector3<f64> {
    Vector3::new(f64::from(x), f64::from(y), f64::from(z))
}

/// The state from its NED/FRD parts; `None` if a number is not finite.
fn state_from_ned(
    id: u32,
    origin_enu_m: [f64; 3],
    p_ned: Vector3<f64>,
    v_ned: Vector3<f64>,
    att: &AttitudeNed,
    flying: bool,
    stamp_s: f64,
) -> Option<DroneStateMsg> {
    let p = Vector3::from(origin_enu_m) + frames::ned_to_enu(p_ned);
    let v = frames::ned_to_enu(v_ned);
    let q = frames::attitude_ned_frd_to_enu_flu(&att.q_ned_frd);
    let w = frames::frd_to_flu(att.rates_frd_rad_s);
    let all = p.iter().chain(v.iter()).chain(w.iter());
    if !all.into_iter().all(|x| x.is_finite()) || !stamp_s.is_finite() {
        return None;
    }
    Some(DroneStateMsg {
        id,
        flying,
        position_enu_m: [p.x, p.y, p.z],
        velocity_enu_m_s: [v.x, v.y, v.z],
        attitude_wxyz: [q.w, q.i, q.j, q.k],
        angular_velocity_flu_rad_s: [w.x, w.y, w.z],
        stamp_s,
    })
}

/// LOCAL_POSITION_NED + attitude → one drone's state in ENU/FLU, measured at `stamp_s` (UNIX
/// time, s); `None` if a field is not finite.
pub fn drone_state(
    id: u32,
    origin_enu_m: [f64; 3],
    lpn: &LOCAL_POSITION_NED_DATA,
    att: &AttitudeNed,
    flying: bool,
    stamp_s: f64,
) -> Option<DroneStateMsg> {
    let p_ned = vec3(lpn.x, lpn.y, lpn.z);
    let v_ned = vec3(lpn.vx, lpn.vy, lpn.vz);
    state_from_ned(id, origin_enu_m, p_ned, v_ned, att, flying, stamp_s)
}

/// LOCAL_POSITION_NED → (position, velocity) in the world ENU frame (`origin_enu_m` applied),
/// without the attitude; `None` if a number is not finite.
pub fn lpn_position_velocity_enu(
    origin_enu_m: [f64; 3],
    lpn: &LOCAL_POSITION_NED_DATA,
) -> Option<([f64; 3], [f64; 3])> {
    let p = Vector3::from(origin_enu_m) + frames::ned_to_enu(vec3(lpn.x, lpn.y, lpn.z));
    let v = frames::ned_to_enu(vec3(lpn.vx, lpn.vy, lpn.vz));
    p.iter()
        .chain(v.iter())
        .all(|x| x.is_finite())
        .then_some(([p.x, p.y, p.z], [v.x, v.y, v.z]))
}

/// Whether the bridge reads an ODOMETRY with these frames: the pose (`frame_id`) in
/// MAV_FRAME_LOCAL_NED, the velocity (`child_frame_id`) in MAV_FRAME_BODY_FRD (what PX4 sends)
/// or MAV_FRAME_LOCAL_NED.
pub fn odometry_frames_supported(odo: &ODOMETRY_DATA) -> bool {
    odo.frame_id == MavFrame::MAV_FRAME_LOCAL_NED
        && matches!(
            odo.child_frame_id,
            MavFrame::MAV_FRAME_BODY_FRD | MavFrame::MAV_FRAME_LOCAL_NED
        )
}

/// ODOMETRY → one drone's state in ENU/FLU, measured at `stamp_s` (UNIX time, s); `None` for
/// frames that [`odometry_frames_supported`] refuses, a quaternion that is not a finite unit
/// quaternion, or a number that is not finite.
///
/// Position x, y, z in the local NED frame; `q` = `[w, x, y, z]`, body FRD → local NED; the
/// velocity in the body FRD frame (rotated into NED by `q`) or, with `child_frame_id`
/// MAV_FRAME_LOCAL_NED, already in NED; the body rates (roll, pitch, yaw speed) in body FRD
/// in either case. The same physical state gives the same message as [`drone_state`].
pub fn drone_state_from_odometry(
    id: u32,
    origin_enu_m: [f64; 3],
    odo: &ODOMETRY_DATA,
    flying: bool,
    stamp_s: f64,
) -> Option<DroneStateMsg> {
    if !odometry_frames_supported(odo) {
        return None;
    }
    let att = AttitudeNed::from_quaternion(odo.q, [odo.rollspeed, odo.pitchspeed, odo.yawspeed])?;
    let v = vec3(odo.vx, odo.vy, odo.vz);
    let v_ned = if odo.child_frame_id == MavFrame::MAV_FRAME_BODY_FRD {
        att.q_ned_frd * v
    } else {
        v
    };
    let p_ned = vec3(odo.x, odo.y, odo.z);
    state_from_ned(id, origin_enu_m, p_ned, v_ned, &att, flying, stamp_s)
}

/// Maps an autopilot's clock (its boot time, s) onto UNIX time with a passive offset estimate.
///
/// Every sample is (autopilot time of a message, UNIX time it was received); the offset is the
/// smallest `received − autopilot` seen since the last reset: transport and scheduling delays
/// only ever add, so the smallest offset is the least delayed sample's. A message's stamp is
/// its autopilot time plus that offset. Reset on link-up ([`ClockOffset::reset`]) and whenever
/// the autopilot time goes back by more than [`ClockOffset::REBOOT_STEP_S`] (a reboot). The
/// estimate does not follow a drift between the two clocks (tens of ppm: a few ms per minute
/// on a long link); a relink resets it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClockOffset {
    offset_s: Option<f64>,
    last_autopilot_s: Option<f64>,
}

impl ClockOffset {
    /// A step back of the autopilot time beyond this is a reboot, s.
    pub const REBOOT_STEP_S: f64 = 1.0;

    /// No estimate yet.
    pub fn new() -> ClockOffset {
        ClockOffset::default()
    }

    /// Forgets the estimate (link-up).
    pub fn reset(&mut self) {
        *self = ClockOffset::default();
    }

    /// The current offset (UNIX time − autopilot time), s, once a sample was taken.
    pub fn offset_s(&self) -> Option<f64> {
        self.offset_s
    }

    /// Takes one sample and returns its stamp: `autopilot_s` as UNIX time, s.
    pub fn stamp(&mut self, autopilot_s: f64, received_unix_s: f64) -> f64 {
        if self
            .last_autopilot_s
            .is_some_and(|last| autopilot_s < last - Self::REBOOT_STEP_S)
        {
            self.offset_s = None;
        }
        self.last_autopilot_s = Some(autopilot_s);
        let sample = received_unix_s - autopilot_s;
        let offset = self.offset_s.map_or(sample, |o| o.min(sample));
        self.offset_s = Some(offset);
        autopilot_s + offset
    }
}

/// Where to send and when.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    /// Autopilot system id.
    pub system: u8,
    /// Autopilot component id.
    pub component: u8,
    /// Milliseconds since the bridge started (time_boot_ms).
    pub time_boot_ms: u32,
}

/// The heading reference of [`YawMsg::FollowVelocity`]: the model's rule, kept between
/// setpoints (one per vehicle).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FollowYaw {
    reference_enu_rad: Option<f64>,
}

impl FollowYaw {
    /// The yaw (ENU, rad) to command with this commanded velocity: along its horizontal
    /// part when faster than [`FOLLOW_MIN_SPEED_M_S`], else the last reference (the
    /// vehicle's own `yaw_enu` before there was one); `None` while neither is known.
    pub fn angle(&mut self, velocity_enu: [f64; 3], yaw_enu: Option<f64>) -> Option<f64> {
        let [vx, vy, _] = velocity_enu;
        if vx * vx + vy * vy > FOLLOW_MIN_SPEED_M_S * FOLLOW_MIN_SPEED_M_S {
            self.reference_enu_rad = Some(vy.atan2(vx));
        } else if self.reference_enu_rad.is_none() {
            self.reference_enu_rad = yaw_enu.filter(|y| y.is_finite());
        }
        self.reference_enu_rad
    }

    /// Forgets the reference (after a position hold, which commands its own yaw): the next
    /// slow setpoint keeps the vehicle's heading.
    pub fn reset(&mut self) {
        self.reference_enu_rad = None;
    }
}

/// A setpoint (world ENU) → the MAVLink message streamed to the autopilot. `follow` holds the
/// heading reference of [`YawMsg::FollowVelocity`], `yaw_enu` is the vehicle's current yaw.
pub fn setpoint_message(
    sp: &SetpointKindMsg,
    follow: &mut FollowYaw,
    yaw_enu: Option<f64>,
    to: Target,
) -> MavMessage {
    match *sp {
        SetpointKindMsg::Velocity {
            velocity_enu_m_s,
            yaw,
        } => {
            let v = frames::enu_to_ned(Vector3::from(velocity_enu_m_s));
            let (mask, yaw_ned, rate_ned) = match yaw {
                YawMsg::Angle(a) => (masks::VELOCITY_YAW, frames::yaw_enu_to_ned(a), 0.0),
                YawMsg::Rate(r) => (masks::VELOCITY_YAW_RATE, 0.0, -r),
                YawMsg::FollowVelocity => match follow.angle(velocity_enu_m_s, yaw_enu) {
                    Some(a) => (masks::VELOCITY_YAW, frames::yaw_enu_to_ned(a), 0.0),
                    None => (masks::VELOCITY_YAW_RATE, 0.0, 0.0),
                },
            };
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: to.time_boot_ms,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
                yaw: yaw_ned as f32,
                yaw_rate: rate_ned as f32,
                type_mask: PositionTargetTypemask::from_bits_retain(mask),
                target_system: to.system,
                target_component: to.component,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
            })
        }
        SetpointKindMsg::Attitude {
            attitude_wxyz,
            thrust_normalised,
        } => {
            let [w, i, j, k] = attitude_wxyz;
            let q_enu = UnitQuaternion::new_normalize(Quaternion::new(w, i, j, k));
            let q_ned = frames::attitude_enu_flu_to_ned_frd(&q_enu);
            MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: to.time_boot_ms,
                q: frames::quaternion_to_wxyz(&q_ned),
                thrust: thrust_normalised.clamp(0.0, 1.0) as f32,
                target_system: to.system,
                target_component: to.component,
                type_mask: AttitudeTargetTypemask::from_bits_retain(masks::ATTITUDE_THRUST),
                ..SET_ATTITUDE_TARGET_DATA::DEFAULT
            })
        }
    }
}

/// What a streamed message commands, back in the swarm frame (ENU, `origin_enu_m` added to
/// a position), from the numbers that went out (`f32`): the recording's
/// `/starling/vehicle/setpoint`. `None` for any other message.
pub fn recorded_setpoint(msg: &MavMessage, origin_enu_m: [f64; 3]) -> Option<VehicleSetpoint> {
    match msg {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => {
            let mask = m.type_mask.bits();
            let yaw_enu_rad = (mask & 0x400 == 0).then(|| frames::yaw_ned_to_enu(f64::from(m.yaw)));
            if masks::is_velocity_only(mask) {
                let v = frames::ned_to_enu(Vector3::new(
                    f64::from(m.vx),
                    f64::from(m.vy),
                    f64::from(m.vz),
                ));
                Some(VehicleSetpoint::Velocity {
                    velocity_enu_m_s: v.into(),
                    yaw_enu_rad,
                    yaw_rate_rad_s: (mask & 0x800 == 0)
                        .then(|| frames::yaw_rate_ned_to_enu(f64::from(m.yaw_rate))),
                })
            } else {
                let p = frames::ned_to_enu(Vector3::new(
                    f64::from(m.x),
                    f64::from(m.y),
                    f64::from(m.z),
                )) + Vector3::from(origin_enu_m);
                Some(VehicleSetpoint::Position {
                    position_enu_m: p.into(),
                    yaw_enu_rad,
                })
            }
        }
        MavMessage::SET_ATTITUDE_TARGET(m) => {
            let q_ned = frames::quaternion_from_wxyz(m.q)?;
            let q = frames::attitude_ned_frd_to_enu_flu(&q_ned);
            Some(VehicleSetpoint::Attitude {
                attitude_wxyz: [q.w, q.i, q.j, q.k],
                thrust_normalised: f64::from(m.thrust),
            })
        }
        _ => None,
    }
}

/// Why a setpoint sample was not taken.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// Not a command at all ([`READY_TICK`]): ignored, not counted.
    Ready,
    /// Rejected: counted and logged, never sent.
    Rejected(String),
}

/// A position hold → SET_POSITION_TARGET_LOCAL_NED, position only, in the vehicle's local NED
/// frame (`position_enu_m − origin_enu_m`, NED), with the heading `yaw_enu` held when known
/// (type_mask [`masks::POSITION_YAW`]) or left to the autopilot ([`masks::POSITION`]).
pub fn position_message(
    position_enu_m: [f64; 3],
    yaw_enu: Option<f64>,
    origin_enu_m: [f64; 3],
    to: Target,
) -> MavMessage {
    let p = frames::enu_to_ned(Vector3::from(position_enu_m) - Vector3::from(origin_enu_m));
    let (mask, yaw) = match yaw_enu.filter(|y| y.is_finite()) {
        Some(y) => (masks::POSITION_YAW, frames::yaw_enu_to_ned(y)),
        None => (masks::POSITION, 0.0),
    };
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: to.time_boot_ms,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        yaw: yaw as f32,
        type_mask: PositionTargetTypemask::from_bits_retain(mask),
        target_system: to.system,
        target_component: to.component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
    })
}

/// Checks one setpoint sample for drone `me` received on a key whose id is `key_id`.
///
/// Rejected: undecodable bytes, an id that is not `me` or not the key's, a non-finite number,
/// a speed above `max_speed_m_s`, a thrust outside [0, 1]. [`READY_TICK`] setpoints are
/// [`Refusal::Ready`].
pub fn validate_setpoint(
    bytes: &[u8],
    key_id: Option<u32>,
    me: u32,
    max_speed_m_s: f64,
) -> Result<SetpointMsg, Refusal> {
    let m = SetpointMsg::decode(bytes)
        .map_err(|e: DecodeError| Refusal::Rejected(format!("undecodable: {e}")))?;
    if m.id != me || key_id != Some(me) {
        return Err(Refusal::Rejected(format!(
            "id {} on the key of drone {key_id:?}, this bridge flies {me}",
            m.id
        )));
    }
    if m.tick == READY_TICK {
        return Err(Refusal::Ready);
    }
    match m.setpoint {
        SetpointKindMsg::Velocity {
            velocity_enu_m_s,
            yaw,
        } => {
            let yaw_value = match yaw {
                YawMsg::FollowVelocity => 0.0,
                YawMsg::Angle(a) | YawMsg::Rate(a) => a,
            };
            if !velocity_enu_m_s.iter().all(|x| x.is_finite()) || !yaw_value.is_finite() {
                return Err(Refusal::Rejected("non-finite velocity or yaw".into()));
            }
            let speed = Vector3::from(velocity_enu_m_s).norm();
            if speed > max_speed_m_s {
                return Err(Refusal::Rejected(format!(
                    "speed {speed:.2} m/s above the limit {max_speed_m_s} m/s"
                )));
            }
        }
        SetpointKindMsg::Attitude {
            attitude_wxyz,
            thrust_normalised,
        } => {
            if !attitude_wxyz.iter().all(|x| x.is_finite()) || !thrust_normalised.is_finite() {
                return Err(Refusal::Rejected("non-finite attitude or thrust".into()));
            }
            if !(0.0..=1.0).contains(&thrust_normalised) {
                return Err(Refusal::Rejected(format!(
                    "thrust {thrust_normalised} outside [0, 1]"
                )));
            }
        }
    }
    Ok(m)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_1_SQRT_2, FRAC_PI_2, FRAC_PI_4};

    const TO: Target = Target {
        system: 3,
        component: 1,
        time_boot_ms: 1234,
    };

    fn level_north() -> AttitudeNed {
        AttitudeNed::from_quaternion([1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 0.3]).unwrap()
    }

    #[test]
    fn recorded_setpoints_by_hand() {
        // ENU (1, 2, 0.5) m/s with yaw rate 0.2 rad/s CCW goes out as NED (2, 1, −0.5),
        // rate −0.2, and reads back as it was.
        let sp = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [1.0, 2.0, 0.5],
            yaw: YawMsg::Rate(0.2),
        };
        let m = setpoint_message(&sp, &mut FollowYaw::default(), None, TO);
        let Some(VehicleSetpoint::Velocity {
            velocity_enu_m_s: v,
            yaw_enu_rad,
            yaw_rate_rad_s,
        }) = recorded_setpoint(&m, [5.0, 5.0, 5.0])
        else {
            panic!("not a velocity")
        };
        assert_eq!(v, [1.0, 2.0, 0.5]);
        assert_eq!(yaw_enu_rad, None);
        assert!((yaw_rate_rad_s.unwrap_or(9.0) - 0.2).abs() < 1e-6);
        // Absolute yaw: ENU 0 (east) = NED π/2.
        let sp = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0, 0.0, 0.0],
            yaw: YawMsg::Angle(0.0),
        };
        let m = setpoint_message(&sp, &mut FollowYaw::default(), None, TO);
        match recorded_setpoint(&m, [0.0; 3]) {
            Some(VehicleSetpoint::Velocity {
                yaw_enu_rad: Some(y),
                yaw_rate_rad_s: None,
                ..
            }) => assert!(y.abs() < 1e-6, "{y}"),
            r => panic!("{r:?}"),
        }
        // A hold at swarm ENU (11, 22, 3) with origin (10, 20, 0): local NED (2, 1, −3);
        // read back with the origin added, heading π/2 (north).
        let m = position_message([11.0, 22.0, 3.0], Some(FRAC_PI_2), [10.0, 20.0, 0.0], TO);
        match recorded_setpoint(&m, [10.0, 20.0, 0.0]) {
            Some(VehicleSetpoint::Position {
                position_enu_m,
                yaw_enu_rad: Some(y),
            }) => {
                assert_eq!(position_enu_m, [11.0, 22.0, 3.0]);
                assert!((y - FRAC_PI_2).abs() < 1e-6, "{y}");
            }
            r => panic!("{r:?}"),
        }
        let m = position_message([11.0, 22.0, 3.0], None, [10.0, 20.0, 0.0], TO);
        assert!(matches!(
            recorded_setpoint(&m, [10.0, 20.0, 0.0]),
            Some(VehicleSetpoint::Position {
                yaw_enu_rad: None,
                ..
            })
        ));
        // Attitude: level, nose east (identity in ENU/FLU), half thrust.
        let sp = SetpointKindMsg::Attitude {
            attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
            thrust_normalised: 0.5,
        };
        let m = setpoint_message(&sp, &mut FollowYaw::default(), None, TO);
        match recorded_setpoint(&m, [0.0; 3]) {
            Some(VehicleSetpoint::Attitude {
                attitude_wxyz: q,
                thrust_normalised,
            }) => {
                assert!(
                    (q[0] - 1.0).abs() < 1e-6 && q[1..].iter().all(|x| x.abs() < 1e-6),
                    "{q:?}"
                );
                assert_eq!(thrust_normalised, 0.5);
            }
            r => panic!("{r:?}"),
        }
        assert!(recorded_setpoint(&crate::link::heartbeat(), [0.0; 3]).is_none());
    }

    #[test]
    fn state_by_hand() {
        // 1 m north, 2 m east, 3 m below the origin (10, 20, 30) ENU, moving 0.5 m/s north and
        // 1 m/s up; PX4 identity attitude = level, nose north.
        let lpn = LOCAL_POSITION_NED_DATA {
            time_boot_ms: 0,
            x: 1.0,
            y: 2.0,
            z: 3.0,
            vx: 0.5,
            vy: 0.0,
            vz: -1.0,
        };
        let s = drone_state(7, [10.0, 20.0, 30.0], &lpn, &level_north(), true, 5.5).unwrap();
        assert_eq!(s.id, 7);
        assert_eq!(s.stamp_s, 5.5);
        assert!(s.flying);
        assert_eq!(s.position_enu_m, [12.0, 21.0, 27.0]);
        assert_eq!(s.velocity_enu_m_s, [0.0, 0.5, 1.0]);
        // Nose north = ENU yaw +90°: q = (cos 45°, 0, 0, sin 45°).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        for (g, w) in s.attitude_wxyz.iter().zip([h, 0.0, 0.0, h]) {
            assert!((g - w).abs() < 1e-7, "{:?}", s.attitude_wxyz);
        }
        // FRD (0.1, 0.2, 0.3) = FLU (0.1, −0.2, −0.3) (f32 inputs).
        let w = s.angular_velocity_flu_rad_s;
        assert!(
            (w[0] - 0.1).abs() < 1e-7 && (w[1] + 0.2).abs() < 1e-7 && (w[2] + 0.3).abs() < 1e-7
        );
        assert!((level_north().yaw_enu() - FRAC_PI_2).abs() < 1e-7);
        let bad = LOCAL_POSITION_NED_DATA { x: f32::NAN, ..lpn };
        assert!(drone_state(7, [0.0; 3], &bad, &level_north(), true, 0.0).is_none());
        assert!(drone_state(7, [0.0; 3], &lpn, &level_north(), true, f64::NAN).is_none());
        assert!(AttitudeNed::from_quaternion([0.5, 0.0, 0.0, 0.0], [0.0; 3]).is_none());
    }

    /// Level, nose east: yaw +90° about NED down, q = (cos 45°, 0, 0, sin 45°) body FRD → NED.
    const Q_NOSE_EAST: [f32; 4] = [
        std::f32::consts::FRAC_1_SQRT_2,
        0.0,
        0.0,
        std::f32::consts::FRAC_1_SQRT_2,
    ];

    /// ODOMETRY as PX4 sends it: 1 m north, 2 m east, 3 m up (NED (1, 2, −3)), nose east,
    /// body FRD velocity `v_frd`, body rates FRD (0.1, 0.2, 0.3).
    fn odometry(v_frd: [f32; 3]) -> ODOMETRY_DATA {
        ODOMETRY_DATA {
            time_usec: 12_345_678,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            x: 1.0,
            y: 2.0,
            z: -3.0,
            q: Q_NOSE_EAST,
            vx: v_frd[0],
            vy: v_frd[1],
            vz: v_frd[2],
            rollspeed: 0.1,
            pitchspeed: 0.2,
            yawspeed: 0.3,
            ..ODOMETRY_DATA::DEFAULT
        }
    }

    fn assert_close(got: &[f64], want: &[f64], what: &str) {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{what}: {got:?} != {want:?}");
        }
    }

    fn assert_same_state(a: &DroneStateMsg, b: &DroneStateMsg) {
        assert_eq!((a.id, a.flying), (b.id, b.flying));
        assert_close(&a.position_enu_m, &b.position_enu_m, "position");
        assert_close(&a.velocity_enu_m_s, &b.velocity_enu_m_s, "velocity");
        assert_close(&a.attitude_wxyz, &b.attitude_wxyz, "attitude");
        assert_close(
            &a.angular_velocity_flu_rad_s,
            &b.angular_velocity_flu_rad_s,
            "rates",
        );
        assert_close(&[a.stamp_s], &[b.stamp_s], "stamp");
    }

    #[test]
    fn odometry_by_hand() {
        let origin = [10.0, 20.0, 30.0];
        let stamp = 1_700_000_000.25;
        let s =
            drone_state_from_odometry(4, origin, &odometry([1.0, 0.0, 0.0]), true, stamp).unwrap();
        assert_eq!((s.id, s.flying, s.stamp_s), (4, true, stamp));
        // NED (1, 2, −3) = 2 m east, 1 m north, 3 m up; plus the origin (10, 20, 30).
        assert_close(&s.position_enu_m, &[12.0, 21.0, 33.0], "position");
        // Nose east, 1 m/s forward = 1 m/s east: ENU (1, 0, 0).
        assert_close(&s.velocity_enu_m_s, &[1.0, 0.0, 0.0], "velocity");
        // Level, nose east = ENU yaw 0: the identity.
        assert_close(&s.attitude_wxyz, &[1.0, 0.0, 0.0, 0.0], "attitude");
        // FRD (0.1, 0.2, 0.3) = FLU (0.1, −0.2, −0.3).
        assert_close(&s.angular_velocity_flu_rad_s, &[0.1, -0.2, -0.3], "rates");

        // Every body axis: forward 1 = east, right 0.5 = south (nose east), down 0.25 = down:
        // NED (−0.5, 1, 0.25) = ENU (1, −0.5, −0.25).
        let s =
            drone_state_from_odometry(4, origin, &odometry([1.0, 0.5, 0.25]), true, stamp).unwrap();
        assert_close(&s.velocity_enu_m_s, &[1.0, -0.5, -0.25], "velocity");
    }

    #[test]
    fn odometry_and_the_fallback_agree() {
        let origin = [10.0, 20.0, 30.0];
        let stamp = 1_700_000_000.25;
        for v_frd in [[1.0, 0.0, 0.0], [1.0, 0.5, 0.25]] {
            let odo = odometry(v_frd);
            let from_odo = drone_state_from_odometry(4, origin, &odo, false, stamp).unwrap();
            // The same physical state as LOCAL_POSITION_NED (velocity in NED, from the hand
            // computation above) + ATTITUDE_QUATERNION.
            let v_ned = [-v_frd[1], v_frd[0], v_frd[2]];
            let lpn = LOCAL_POSITION_NED_DATA {
                time_boot_ms: 12_345,
                x: 1.0,
                y: 2.0,
                z: -3.0,
                vx: v_ned[0],
                vy: v_ned[1],
                vz: v_ned[2],
            };
            let att = AttitudeNed::from_quaternion(Q_NOSE_EAST, [0.1, 0.2, 0.3]).unwrap();
            let from_lpn = drone_state(4, origin, &lpn, &att, false, stamp).unwrap();
            assert_same_state(&from_odo, &from_lpn);
            // A velocity already in NED (child_frame_id MAV_FRAME_LOCAL_NED).
            let ned = ODOMETRY_DATA {
                child_frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                vx: v_ned[0],
                vy: v_ned[1],
                vz: v_ned[2],
                ..odo
            };
            let from_ned = drone_state_from_odometry(4, origin, &ned, false, stamp).unwrap();
            assert_same_state(&from_ned, &from_lpn);
            let (p, v) = lpn_position_velocity_enu(origin, &lpn).unwrap();
            assert_close(&p, &from_lpn.position_enu_m, "position");
            assert_close(&v, &from_lpn.velocity_enu_m_s, "velocity");
        }
    }

    #[test]
    fn odometry_rejects_other_frames_and_non_finite_numbers() {
        let ok = odometry([1.0, 0.0, 0.0]);
        assert!(odometry_frames_supported(&ok));
        let state =
            |o: &ODOMETRY_DATA, stamp: f64| drone_state_from_odometry(0, [0.0; 3], o, true, stamp);
        assert!(state(&ok, 0.0).is_some());
        let bad = [
            ODOMETRY_DATA {
                frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
                ..ok
            },
            ODOMETRY_DATA {
                frame_id: MavFrame::MAV_FRAME_LOCAL_ENU,
                ..ok
            },
            ODOMETRY_DATA {
                child_frame_id: MavFrame::MAV_FRAME_LOCAL_FLU,
                ..ok
            },
        ];
        for o in &bad {
            assert!(!odometry_frames_supported(o), "{o:?}");
            assert!(state(o, 0.0).is_none(), "{o:?}");
        }
        for o in [
            ODOMETRY_DATA { x: f32::NAN, ..ok },
            ODOMETRY_DATA {
                vy: f32::INFINITY,
                ..ok
            },
            ODOMETRY_DATA {
                yawspeed: f32::NAN,
                ..ok
            },
            ODOMETRY_DATA {
                q: [0.5, 0.0, 0.0, 0.0],
                ..ok
            },
            ODOMETRY_DATA {
                q: [f32::NAN, 0.0, 0.0, 0.0],
                ..ok
            },
        ] {
            assert!(odometry_frames_supported(&o));
            assert!(state(&o, 0.0).is_none(), "{o:?}");
        }
        assert!(state(&ok, f64::INFINITY).is_none());
    }

    #[test]
    fn clock_offset_by_hand() {
        // The autopilot booted at UNIX 1_700_000_000 s; three messages at boot times 10.00,
        // 10.02, 10.04 s arrive 5, 2 and 9 ms late.
        let boot = 1_700_000_000.0;
        let close = |a: f64, b: f64| assert!((a - b).abs() < 1e-6, "{a} != {b}");
        let mut c = ClockOffset::new();
        assert_eq!(c.offset_s(), None);
        // First sample: the only estimate, offset = boot + 5 ms.
        close(c.stamp(10.00, boot + 10.005), boot + 10.005);
        close(c.offset_s().unwrap(), boot + 0.005);
        // Less delayed: offset = boot + 2 ms, the stamp is this sample's receive time.
        close(c.stamp(10.02, boot + 10.022), boot + 10.022);
        close(c.offset_s().unwrap(), boot + 0.002);
        // More delayed: the offset stays at the 2 ms sample, the stamp is 10.04 + boot + 2 ms.
        close(c.stamp(10.04, boot + 10.049), boot + 10.042);
        close(c.offset_s().unwrap(), boot + 0.002);
        // A step back of less than 1 s is not a reboot: the offset stays.
        close(c.stamp(9.5, boot + 10.06), boot + 9.502);
        close(c.offset_s().unwrap(), boot + 0.002);
        // A reboot at UNIX boot + 10.5 s: boot time 0.5 s, 3 ms late; the estimate restarts.
        close(c.stamp(0.5, boot + 11.003), boot + 11.003);
        close(c.offset_s().unwrap(), boot + 10.503);
        // A link-up forgets it.
        c.reset();
        assert_eq!(c, ClockOffset::new());
        close(c.stamp(20.0, boot + 30.5), boot + 30.5);
    }

    fn sptln(m: MavMessage) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => d,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn velocity_setpoints_by_hand() {
        // 1 m/s east, 2 m/s north, 0.5 m/s up = NED (2, 1, −0.5); yaw rate 0.3 rad/s CCW = −0.3
        // about down.
        let sp = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [1.0, 2.0, 0.5],
            yaw: YawMsg::Rate(0.3),
        };
        let d = sptln(setpoint_message(&sp, &mut FollowYaw::default(), None, TO));
        assert_eq!((d.vx, d.vy, d.vz), (2.0, 1.0, -0.5));
        assert_eq!(d.yaw_rate, -0.3);
        assert_eq!(d.type_mask.bits(), 0x05C7);
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(
            (d.target_system, d.target_component, d.time_boot_ms),
            (3, 1, 1234)
        );
        assert_eq!(
            (d.x, d.y, d.z, d.afx, d.afy, d.afz),
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        );
        // Absolute yaw: facing east in ENU (0) = 90° in NED.
        let sp = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0; 3],
            yaw: YawMsg::Angle(0.0),
        };
        let d = sptln(setpoint_message(&sp, &mut FollowYaw::default(), None, TO));
        assert_eq!(d.type_mask.bits(), 0x09C7);
        assert!((f64::from(d.yaw) - FRAC_PI_2).abs() < 1e-6);
    }

    #[test]
    fn follow_velocity_points_the_nose_along_the_commanded_velocity() {
        // Flying east with the nose north: yaw ENU 0 = NED π/2, an absolute yaw (0x09C7),
        // whatever the current heading (the model's rule, not a rate towards it).
        let mut f = FollowYaw::default();
        let sp = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [3.0, 0.0, 0.0],
            yaw: YawMsg::FollowVelocity,
        };
        let d = sptln(setpoint_message(&sp, &mut f, Some(FRAC_PI_2), TO));
        assert_eq!(d.type_mask.bits(), 0x09C7);
        assert!((f64::from(d.yaw) - FRAC_PI_2).abs() < 1e-6, "{}", d.yaw);
        assert_eq!(d.yaw_rate, 0.0);
        // North-west at 1 m/s: ENU 135°, NED 90° − 135° = −45°.
        let a = f.angle([-FRAC_1_SQRT_2, FRAC_1_SQRT_2, 0.0], Some(0.0));
        assert!((a.unwrap() - 3.0 * FRAC_PI_4).abs() < 1e-12, "{a:?}");
        // At or below 0.3 m/s horizontally (climbing fast): the last reference stays.
        assert_eq!(f.angle([0.3, 0.0, 2.0], Some(0.0)), a);
        assert_eq!(f.angle([0.0, 0.0, 0.0], None), a);
        // After a reset, a slow setpoint keeps the vehicle's own heading …
        f.reset();
        assert_eq!(f.angle([0.1, 0.1, 0.0], Some(1.0)), Some(1.0));
        // … and while none is known, a zero yaw rate (the autopilot keeps its heading).
        let mut g = FollowYaw::default();
        let slow = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0, 0.2, 0.0],
            yaw: YawMsg::FollowVelocity,
        };
        let d = sptln(setpoint_message(&slow, &mut g, None, TO));
        assert_eq!((d.type_mask.bits(), d.yaw_rate), (0x05C7, 0.0));
        // Across ±π: −170° stays −170° (the autopilot turns the short way).
        let b = (-170f64).to_radians();
        let r = g.angle(
            [b.cos() * 2.0, b.sin() * 2.0, 0.0],
            Some(170f64.to_radians()),
        );
        assert!((r.unwrap() - b).abs() < 1e-12, "{r:?}");
    }

    #[test]
    fn attitude_setpoint_by_hand() {
        // ENU yaw +90° (nose north), level = PX4 identity.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let sp = SetpointKindMsg::Attitude {
            attitude_wxyz: [h, 0.0, 0.0, h],
            thrust_normalised: 0.6,
        };
        match setpoint_message(&sp, &mut FollowYaw::default(), None, TO) {
            MavMessage::SET_ATTITUDE_TARGET(d) => {
                for (g, w) in d.q.iter().zip([1.0f32, 0.0, 0.0, 0.0]) {
                    assert!((g - w).abs() < 1e-6, "{:?}", d.q);
                }
                assert_eq!(d.thrust, 0.6);
                assert_eq!(d.type_mask.bits(), 0x07);
                assert_eq!((d.target_system, d.target_component), (3, 1));
            }
            other => panic!("{other:?}"),
        }
    }

    fn msg(id: u32, tick: u64, v: [f64; 3]) -> Vec<u8> {
        SetpointMsg {
            episode: 0,
            tick,
            id,
            setpoint: SetpointKindMsg::Velocity {
                velocity_enu_m_s: v,
                yaw: YawMsg::FollowVelocity,
            },
        }
        .to_bytes()
    }

    #[test]
    fn validation() {
        assert!(validate_setpoint(&msg(2, 5, [1.0, 2.0, 0.0]), Some(2), 2, 15.0).is_ok());
        let rejected = |r: Result<SetpointMsg, Refusal>| matches!(r, Err(Refusal::Rejected(_)));
        assert!(rejected(validate_setpoint(&[1, 2, 3], Some(2), 2, 15.0)));
        assert!(rejected(validate_setpoint(
            &msg(3, 5, [0.0; 3]),
            Some(2),
            2,
            15.0
        )));
        assert!(rejected(validate_setpoint(
            &msg(2, 5, [0.0; 3]),
            Some(3),
            2,
            15.0
        )));
        assert!(rejected(validate_setpoint(
            &msg(2, 5, [15.1, 0.0, 0.0]),
            Some(2),
            2,
            15.0
        )));
        assert!(validate_setpoint(&msg(2, 5, [15.0, 0.0, 0.0]), Some(2), 2, 15.0).is_ok());
        assert_eq!(
            validate_setpoint(&msg(2, READY_TICK, [0.0; 3]), Some(2), 2, 15.0),
            Err(Refusal::Ready)
        );
        // A NaN written straight into the bytes (the codec refuses to decode it).
        let mut b = msg(2, 5, [1.0, 0.0, 0.0]);
        b[21..29].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(rejected(validate_setpoint(&b, Some(2), 2, 15.0)));
        let att = |t: f64| {
            SetpointMsg {
                episode: 0,
                tick: 1,
                id: 2,
                setpoint: SetpointKindMsg::Attitude {
                    attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
                    thrust_normalised: t,
                },
            }
            .to_bytes()
        };
        assert!(validate_setpoint(&att(0.5), Some(2), 2, 15.0).is_ok());
        assert!(rejected(validate_setpoint(&att(1.5), Some(2), 2, 15.0)));
    }
}
