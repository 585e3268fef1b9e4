//! The messages a simulated vehicle sends, built from the model's state.
//!
//! Frames: the vehicle's local NED origin is the world ENU origin, so
//! `LOCAL_POSITION_NED = enu_to_ned(position_enu)`; attitudes are PX4's (body FRD →
//! world NED, [`mav::frames::attitude_enu_flu_to_ned_frd`]); body rates FRD. ODOMETRY
//! carries the pose in MAV_FRAME_LOCAL_NED and the velocity in the body frame
//! (MAV_FRAME_BODY_FRD), as PX4 sends it. GLOBAL_POSITION_INT places the ENU origin at
//! PX4 SITL's default home (47.397742° N, 8.545594° E, 488 m AMSL) with a flat-earth
//! conversion; `relative_alt` is the ENU height.

use mav::frames::{attitude_enu_flu_to_ned_frd, enu_to_ned, flu_to_frd, quaternion_to_wxyz};
use mav::mavlink::dialects::common::{
    MavAutopilot, MavEstimatorType, MavFrame, MavLandedState, MavMessage, MavProtocolCapability,
    MavState, MavSysStatusSensor, MavSysStatusSensorExtended, MavType, MavVtolState, ATTITUDE_DATA,
    ATTITUDE_QUATERNION_DATA, AUTOPILOT_VERSION_DATA, EXTENDED_SYS_STATE_DATA,
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
    ODOMETRY_DATA, SYS_STATUS_DATA,
};
use mav::px4::Px4Mode;

use super::px4::{base_mode_flags, ids, DroneView};

/// Latitude of the ENU origin (deg), PX4 SITL's default home.
pub const HOME_LAT_DEG: f64 = 47.397742;
/// Longitude of the ENU origin (deg).
pub const HOME_LON_DEG: f64 = 8.545594;
/// Altitude of the ENU origin (m AMSL).
pub const HOME_ALT_M: f64 = 488.0;
const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// What telemetry is built from.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    /// Milliseconds since the vehicle booted.
    pub time_boot_ms: u32,
    /// Microseconds since the vehicle booted.
    pub time_usec: u64,
    /// The model's state (velocities zeroed when not flying).
    pub view: DroneView,
    /// EXTENDED_SYS_STATE.landed_state.
    pub landed_state: MavLandedState,
}

/// The HEARTBEAT of a PX4 quadrotor in `mode`.
pub fn heartbeat(mode: Px4Mode, armed: bool, system_status: MavState) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: mode.custom_mode(),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base_mode_flags(mode, armed),
        system_status,
        mavlink_version: 3,
    })
}

/// AUTOPILOT_VERSION: PX4 v1.16.0 (flight_sw_version 0x01100000 | FIRMWARE_VERSION_TYPE_DEV),
/// MAVLink 2, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET and bytewise
/// parameter encoding.
pub fn autopilot_version(sysid: u8) -> MavMessage {
    let caps = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE;
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: caps,
        uid: 0x5354_4152_0000_0000 | u64::from(sysid),
        flight_sw_version: 0x0110_0000,
        middleware_sw_version: 0,
        os_sw_version: 0,
        board_version: 0,
        vendor_id: 0,
        product_id: 0,
        flight_custom_version: [0; 8],
        middleware_custom_version: [0; 8],
        os_custom_version: [0; 8],
        uid2: [0; 18],
    })
}

fn home_position(s: &Snapshot) -> MavMessage {
    let _ = s;
    MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: (HOME_LAT_DEG * 1e7).round() as i32,
        longitude: (HOME_LON_DEG * 1e7).round() as i32,
        altitude: (HOME_ALT_M * 1e3).round() as i32,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        q: [1.0, 0.0, 0.0, 0.0],
        approach_x: 0.0,
        approach_y: 0.0,
        approach_z: 0.0,
        time_usec: s.time_usec,
    })
}

/// Message `id` built from `s`, if it is one the vehicle streams.
pub fn message(id: u32, s: &Snapshot) -> Option<MavMessage> {
    let v = &s.view;
    let q_ned = attitude_enu_flu_to_ned_frd(&v.attitude_enu_flu);
    let rates = flu_to_frd(v.angular_velocity_flu);
    let p = enu_to_ned(v.position_enu);
    let vel = enu_to_ned(v.velocity_enu);
    Some(match id {
        ids::ATTITUDE => {
            let (roll, pitch, yaw) = q_ned.euler_angles();
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: s.time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
            })
        }
        ids::ATTITUDE_QUATERNION => {
            let q = quaternion_to_wxyz(&q_ned);
            MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: s.time_boot_ms,
                q1: q[0],
                q2: q[1],
                q3: q[2],
                q4: q[3],
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
                repr_offset_q: [0.0; 4],
            })
        }
        ids::LOCAL_POSITION_NED => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: s.time_boot_ms,
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            vx: vel.x as f32,
            vy: vel.y as f32,
            vz: vel.z as f32,
        }),
        ids::ODOMETRY => {
            let v_body = q_ned.inverse() * vel;
            let mut cov = [0.0f32; 21];
            cov[0] = f32::NAN; // unknown
            MavMessage::ODOMETRY(ODOMETRY_DATA {
                time_usec: s.time_usec,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                q: quaternion_to_wxyz(&q_ned),
                vx: v_body.x as f32,
                vy: v_body.y as f32,
                vz: v_body.z as f32,
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
                pose_covariance: cov,
                velocity_covariance: cov,
                frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                reset_counter: 0,
                estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE,
                quality: 100,
            })
        }
        ids::GLOBAL_POSITION_INT => {
            let lat = HOME_LAT_DEG + (p.x / EARTH_RADIUS_M).to_degrees();
            let lon = HOME_LON_DEG
                + (p.y / (EARTH_RADIUS_M * HOME_LAT_DEG.to_radians().cos())).to_degrees();
            let (_, _, yaw) = q_ned.euler_angles();
            let hdg = yaw.to_degrees().rem_euclid(360.0);
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: s.time_boot_ms,
                lat: (lat * 1e7).round() as i32,
                lon: (lon * 1e7).round() as i32,
                alt: ((HOME_ALT_M - p.z) * 1e3).round() as i32,
                relative_alt: (-p.z * 1e3).round() as i32,
                vx: (vel.x * 100.0).round() as i16,
                vy: (vel.y * 100.0).round() as i16,
                vz: (vel.z * 100.0).round() as i16,
                hdg: ((hdg * 100.0).round() as u16) % 36000,
            })
        }
        ids::SYS_STATUS => {
            let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | MavSysStatusSensor::MAV_SYS_STATUS_AHRS
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
                | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
            MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                onboard_control_sensors_present: sensors,
                onboard_control_sensors_enabled: sensors,
                onboard_control_sensors_health: sensors,
                load: 100,
                voltage_battery: 16_200,
                current_battery: -1,
                drop_rate_comm: 0,
                errors_comm: 0,
                errors_count1: 0,
                errors_count2: 0,
                errors_count3: 0,
                errors_count4: 0,
                battery_remaining: 100,
                onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
                onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
                onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
            })
        }
        ids::EXTENDED_SYS_STATE => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: s.landed_state,
        }),
        ids::HOME_POSITION => home_position(s),
        _ => return None,
    })
}
