//! The offboard setpoint stream of a simulated PX4: which SET_POSITION_TARGET_LOCAL_NED /
//! SET_ATTITUDE_TARGET it accepts and how, and PX4's rule for entering OFFBOARD (setpoints
//! faster than 2 Hz for more than 1 s).

use mav::frames::quaternion_from_wxyz;
use mav::masks;
use mav::mavlink::dialects::common::{
    AttitudeTargetTypemask, MavFrame, SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::Vector3;

use super::{Offboard, Px4Vehicle, STREAM_MAX_GAP_S, STREAM_MIN_DURATION_S};

impl Px4Vehicle {
    /// The setpoint stream is good enough for OFFBOARD at `now_s`: setpoints for more than
    /// 1 s, never 0.5 s apart, the last one less than 0.5 s ago.
    pub fn stream_ok(&self, now_s: f64) -> bool {
        match (self.stream_start_s, self.last_setpoint_s) {
            (Some(start), Some(last)) => {
                now_s - last < STREAM_MAX_GAP_S && now_s - start > STREAM_MIN_DURATION_S
            }
            _ => false,
        }
    }

    pub(super) fn accept_setpoint(&mut self, sp: Offboard, now_s: f64) {
        if self
            .last_setpoint_s
            .is_none_or(|t| now_s - t >= STREAM_MAX_GAP_S)
        {
            self.stream_start_s = Some(now_s);
        }
        self.last_setpoint_s = Some(now_s);
        self.setpoint = Some(sp);
    }
}

fn finite3(x: f32, y: f32, z: f32) -> Option<Vector3<f64>> {
    let v = Vector3::new(f64::from(x), f64::from(y), f64::from(z));
    v.iter().all(|c| c.is_finite()).then_some(v)
}

/// The setpoint a SET_POSITION_TARGET_LOCAL_NED commands, if it is one the vehicle flies.
/// (MAV_FRAME_BODY_NED is deprecated in the dialect but still what PX4 and MAVSDK use for
/// body velocities.)
#[allow(deprecated)]
pub(super) fn decode_position_target(s: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Option<Offboard> {
    let mask = s.type_mask.bits();
    let local = matches!(
        s.coordinate_frame,
        MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_OFFSET_NED
    );
    let body = matches!(
        s.coordinate_frame,
        MavFrame::MAV_FRAME_BODY_NED | MavFrame::MAV_FRAME_BODY_OFFSET_NED
    );
    let vel = finite3(s.vx, s.vy, s.vz);
    if masks::is_velocity_only(mask) {
        return match (local, body) {
            (true, _) => vel.map(Offboard::VelocityNed),
            (_, true) => vel.map(Offboard::VelocityBody),
            _ => None,
        };
    }
    if !local || s.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
        return None;
    }
    let pos = finite3(s.x, s.y, s.z)?;
    match mask & 0x1FF {
        // position only (velocity and acceleration ignored)
        0x1F8 => Some(Offboard::PositionNed {
            position: pos,
            velocity_ff: Vector3::zeros(),
        }),
        // position + velocity
        0x1C0 => Some(Offboard::PositionNed {
            position: pos,
            velocity_ff: vel?,
        }),
        _ => None,
    }
}

/// The setpoint a SET_ATTITUDE_TARGET commands, if it is one the vehicle flies (attitude
/// and thrust used, a unit quaternion, thrust in 0..1).
pub(super) fn decode_attitude_target(s: &SET_ATTITUDE_TARGET_DATA) -> Option<Offboard> {
    let m = s.type_mask;
    if m.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        || m.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    {
        return None;
    }
    let q = quaternion_from_wxyz(s.q)?;
    let thrust = f64::from(s.thrust);
    if !(0.0..=1.0).contains(&thrust) {
        return None;
    }
    Some(Offboard::Attitude {
        q_ned_frd: q,
        thrust,
    })
}
