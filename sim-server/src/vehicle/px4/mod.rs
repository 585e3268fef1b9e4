//! The PX4 state machine of one simulated vehicle: pure (time is an argument, in
//! seconds on any monotonic clock), so every rule is unit-tested with exact times.
//!
//! What it reproduces of a real PX4 (v1.16, SIH quadx) on its offboard link
//! (ECOSYSTEM.md, "PX4 / ArduPilot facts"):
//! - HEARTBEAT at exactly 1 Hz (never early on a change): type 2 (quadrotor), autopilot
//!   12 (PX4), `base_mode`/`custom_mode` from [`mav::px4::Px4Mode`]: idle AUTO.LOITER
//!   `0x03040000`, armed OFFBOARD `0x91` / `0x00060000`; `system_status` STANDBY when
//!   disarmed, ACTIVE when armed, CRITICAL while a failsafe is active (as PX4).
//! - Every COMMAND_LONG / COMMAND_INT addressed to it gets a COMMAND_ACK at once:
//!   - COMPONENT_ARM_DISARM (400): param1 1 arms, 0 disarms. Disarming in the air is
//!     TEMPORARILY_REJECTED ("Disarming denied: not landed") unless param2 = 21196
//!     (force): then the motors stop and the drone falls (an attitude setpoint with
//!     zero thrust, so the model sees it hit the ground). Arming a drone that already
//!     left the episode is TEMPORARILY_REJECTED.
//!   - DO_SET_MODE (176): param1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (else
//!     DENIED), param2 the main mode, param3 the sub mode. OFFBOARD (6) is ACCEPTED only
//!     while setpoints have streamed for more than 1 s with no gap of 0.5 s or more
//!     (i.e. faster than 2 Hz); otherwise TEMPORARILY_REJECTED with the STATUSTEXT
//!     "Switching to Offboard is currently not available", which is what PX4's commander
//!     answers to a denied mode transition. AUTO.LOITER (4.3), AUTO.LAND (4.6), AUTO.TAKEOFF
//!     (4.2) and POSCTL (3, flown as a hold: there is no manual input) are ACCEPTED; other
//!     modes TEMPORARILY_REJECTED.
//!   - NAV_LAND (21) → AUTO.LAND; NAV_TAKEOFF (22) → AUTO.TAKEOFF (on the ground; in the
//!     air the drone is already above any take-off altitude, so it holds in AUTO.LOITER).
//!   - SET_MESSAGE_INTERVAL (511, param2 µs; −1 off, 0 default), GET_MESSAGE_INTERVAL
//!     (510, answered with MESSAGE_INTERVAL), REQUEST_MESSAGE (512: AUTOPILOT_VERSION,
//!     HOME_POSITION and every streamed message), REQUEST_AUTOPILOT_CAPABILITIES (520).
//!     Messages it cannot produce: DENIED.
//!   - anything else: UNSUPPORTED. (A COMMAND_LONG whose command number is not in the
//!     common dialect cannot be decoded by rust-mavlink and is dropped without an ACK.)
//! - Offboard setpoints (SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET) addressed to
//!   it feed the stream check whatever the mode, and are flown in OFFBOARD:
//!   - velocity (type_mask velocity-only, e.g. 0x05C7 or 0x09C7) in MAV_FRAME_LOCAL_NED
//!     (or LOCAL_OFFSET_NED), or in MAV_FRAME_BODY_NED / BODY_OFFSET_NED (rotated by the
//!     current heading): the model's velocity command (NED → ENU);
//!   - position (velocity ignored) or position + velocity in LOCAL_NED: flown as
//!     v = v_ff + 1 s⁻¹ · (p_sp − p), clipped to the scenario's v_max (PX4 would fly its
//!     own position controller);
//!   - attitude + thrust (SET_ATTITUDE_TARGET with attitude and thrust used; body rates are
//!     not used as feed-forward): the model's attitude setpoint (FRD/NED → FLU/ENU,
//!     normalised thrust = fraction of the airframe's maximum);
//!   - the yaw / yaw-rate fields are not followed: the model's heading follows the
//!     horizontal velocity (its range sensors depend on it). Acceleration/force setpoints,
//!     other frames and malformed values are ignored and counted.
//! - Offboard loss: in OFFBOARD and armed, no setpoint for more than `offboard_loss_s`
//!   (COM_OF_LOSS_T = 1.0 s) → STATUSTEXT "Failsafe activated", AUTO.LOITER holding the
//!   position where it happened; `offboard_loss_land_s` later → AUTO.LAND, descending at
//!   `land_speed_m_s` (0.5 m/s) while holding x/y; touchdown → landed and disarmed. Setpoints
//!   coming back do not re-enter OFFBOARD (a new DO_SET_MODE must ask for it); an explicit
//!   mode change ends the failsafe.
//! - Auto-disarm: armed but not flying (before the episode, or out of it) for
//!   `auto_disarm_s` (COM_DISARM_PRFLT = 10 s) → disarmed.
//!
//! Phases, driven by the episode loop ([`super::serve`]): [`Phase::Ground`] before an
//! episode (frozen at the scenario's start pose: the model has no ground phase, so the
//! drone "stands" at its start position, ~6 m up, reporting ON_GROUND), [`Phase::Air`]
//! while the model flies it, [`Phase::Out`] once it left the episode (arrived, crashed or
//! landed: reported ON_GROUND and disarmed).

use std::collections::BTreeMap;

use mav::frames::{attitude_enu_flu_to_ned_frd, attitude_ned_frd_to_enu_flu, ned_to_enu};
use mav::mavlink::dialects::common::{
    MavLandedState, MavMessage, MavModeFlag, MavSeverity, MavState, STATUSTEXT_DATA,
};
use mav::px4::Px4Mode;
use nalgebra::{UnitQuaternion, Vector3};

use super::telemetry::{self, Snapshot};

/// COMPONENT_ARM_DISARM param2 that forces the transition (PX4's magic number).
pub const FORCE_MAGIC: f32 = 21196.0;

/// Message ids.
pub mod ids {
    /// SYS_STATUS.
    pub const SYS_STATUS: u32 = 1;
    /// ATTITUDE.
    pub const ATTITUDE: u32 = 30;
    /// ATTITUDE_QUATERNION.
    pub const ATTITUDE_QUATERNION: u32 = 31;
    /// LOCAL_POSITION_NED.
    pub const LOCAL_POSITION_NED: u32 = 32;
    /// GLOBAL_POSITION_INT.
    pub const GLOBAL_POSITION_INT: u32 = 33;
    /// AUTOPILOT_VERSION.
    pub const AUTOPILOT_VERSION: u32 = 148;
    /// HOME_POSITION.
    pub const HOME_POSITION: u32 = 242;
    /// EXTENDED_SYS_STATE.
    pub const EXTENDED_SYS_STATE: u32 = 245;
    /// ODOMETRY.
    pub const ODOMETRY: u32 = 331;
}

/// The messages a vehicle can stream, by name, with PX4's rate on its offboard link (Hz;
/// 0 = off unless asked for). Rates above the control rate are capped by it.
pub const STREAMS: &[(&str, u32, f64)] = &[
    ("ATTITUDE", ids::ATTITUDE, 100.0),
    ("ATTITUDE_QUATERNION", ids::ATTITUDE_QUATERNION, 50.0),
    ("GLOBAL_POSITION_INT", ids::GLOBAL_POSITION_INT, 50.0),
    ("LOCAL_POSITION_NED", ids::LOCAL_POSITION_NED, 30.0),
    ("ODOMETRY", ids::ODOMETRY, 30.0),
    ("SYS_STATUS", ids::SYS_STATUS, 5.0),
    ("EXTENDED_SYS_STATE", ids::EXTENDED_SYS_STATE, 5.0),
    ("HOME_POSITION", ids::HOME_POSITION, 0.0),
];

/// The message id of a stream name (case-insensitive).
pub fn stream_id(name: &str) -> Option<u32> {
    STREAMS
        .iter()
        .find(|(n, _, _)| n.eq_ignore_ascii_case(name))
        .map(|(_, id, _)| *id)
}

/// Gap in the setpoint stream (s) that restarts it: setpoints must come faster than 2 Hz.
pub const STREAM_MAX_GAP_S: f64 = 0.5;
/// How long (s) setpoints must have streamed before OFFBOARD is accepted.
pub const STREAM_MIN_DURATION_S: f64 = 1.0;
/// Gain (1/s) of the position hold and of position setpoints.
pub const POSITION_GAIN_PER_S: f64 = 1.0;
/// Speed limit (m/s) of the position hold (LOITER, failsafe).
pub const HOLD_MAX_SPEED_M_S: f64 = 1.0;
/// Ground start: a position setpoint this high (m above the vehicle's origin) lifts it off.
pub const LIFT_OFF_HEIGHT_M: f64 = 0.5;
/// AUTO.TAKEOFF climbs at this speed (m/s) to [`TAKEOFF_ALT_M`] above the origin
/// (PX4's MPC_TKO_SPEED 1.5, MIS_TAKEOFF_ALT 2.5), then holds in AUTO.LOITER.
pub const TAKEOFF_SPEED_M_S: f64 = 1.5;
/// See [`TAKEOFF_SPEED_M_S`].
pub const TAKEOFF_ALT_M: f64 = 2.5;

/// Settings of a vehicle (CLI options of MAVLink mode).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleConfig {
    /// Offboard-loss timeout (s), PX4's COM_OF_LOSS_T.
    pub offboard_loss_s: f64,
    /// Hold time (s) after an offboard loss before landing.
    pub offboard_loss_land_s: f64,
    /// Armed but not flying this long (s) → disarm (COM_DISARM_PRFLT); ≤ 0: never.
    pub auto_disarm_s: f64,
    /// Descent speed of AUTO.LAND (m/s), PX4's MPC_LAND_SPEED.
    pub land_speed_m_s: f64,
    /// Touchdown: a landing drone whose ENU z is at or below this (m) has landed
    /// (above the model's ground-collision height, the collision radius).
    pub touchdown_height_m: f64,
    /// Speed limit of position setpoints (m/s): the scenario's v_max.
    pub max_speed_m_s: f64,
    /// Default rate (Hz) of each streamed message id.
    pub rates_hz: BTreeMap<u32, f64>,
}

impl VehicleConfig {
    /// PX4's defaults: 1 s offboard loss, land after 5 s of hold, auto-disarm after 10 s,
    /// land at 0.5 m/s, PX4's offboard-link stream rates.
    pub fn px4_defaults(touchdown_height_m: f64, max_speed_m_s: f64) -> Self {
        Self {
            offboard_loss_s: 1.0,
            offboard_loss_land_s: 5.0,
            auto_disarm_s: 10.0,
            land_speed_m_s: 0.5,
            touchdown_height_m,
            max_speed_m_s,
            rates_hz: STREAMS.iter().map(|(_, id, hz)| (*id, *hz)).collect(),
        }
    }
}

/// Where the vehicle is in the episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Before the episode: frozen at the start pose, on the "ground".
    Ground,
    /// Flown by the model.
    Air,
    /// Left the episode (arrived, crashed, landed).
    Out,
}

/// The model's state of the drone, as the vehicle sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneView {
    /// Position, world ENU (m).
    pub position_enu: Vector3<f64>,
    /// Velocity, world ENU (m/s).
    pub velocity_enu: Vector3<f64>,
    /// Attitude, body FLU → world ENU.
    pub attitude_enu_flu: UnitQuaternion<f64>,
    /// Body rates, FLU (rad/s).
    pub angular_velocity_flu: Vector3<f64>,
}

/// What the model should do with the drone this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Control {
    /// Nothing: the drone is not in the model's air (before the episode, or out of it).
    Frozen,
    /// Fly this velocity (world ENU, m/s).
    Velocity(Vector3<f64>),
    /// Fly this attitude and normalised thrust.
    Attitude {
        /// Body FLU → world ENU.
        attitude_enu_flu: UnitQuaternion<f64>,
        /// 0..1 of the maximum collective thrust.
        thrust_normalised: f64,
    },
    /// The landing drone touched down: take it out of the episode as landed
    /// (then call [`Px4Vehicle::leave`]).
    Touchdown,
}

/// A decoded offboard setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Offboard {
    VelocityNed(Vector3<f64>),
    /// Body-frame velocity (forward, right, down), rotated by the heading when flown.
    VelocityBody(Vector3<f64>),
    PositionNed {
        position: Vector3<f64>,
        velocity_ff: Vector3<f64>,
    },
    Attitude {
        q_ned_frd: UnitQuaternion<f64>,
        thrust: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    interval_s: Option<f64>,
    next_due_s: f64,
}

/// A read-only parameter.
#[derive(Debug, Clone, Copy)]
enum Param {
    Real(f32),
    Int(i32),
}

/// One simulated PX4 vehicle.
#[derive(Debug)]
pub struct Px4Vehicle {
    sysid: u8,
    cfg: VehicleConfig,
    boot_s: f64,
    phase: Phase,
    armed: bool,
    mode: Px4Mode,
    /// When the running setpoint stream started, and its last setpoint.
    stream_start_s: Option<f64>,
    last_setpoint_s: Option<f64>,
    setpoint: Option<Offboard>,
    /// Start of the active failsafe (offboard loss or not ready at the episode start).
    failsafe_since_s: Option<f64>,
    failsafes: u64,
    /// Position held in LOITER/LAND (set on the first tick of the mode).
    hold_enu: Option<Vector3<f64>>,
    /// Armed and not flying since.
    idle_since_s: Option<f64>,
    next_heartbeat_s: f64,
    streams: BTreeMap<u32, Stream>,
    /// Messages to send on the next update (status texts of phase changes).
    pending: Vec<MavMessage>,
    ignored_setpoints: u64,
    last_view: Option<DroneView>,
}

fn status_text(severity: MavSeverity, text: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text.into(),
        id: 0,
        chunk_seq: 0,
    })
}

fn param_id(name: &str) -> mav::mavlink::types::CharArray<16> {
    name.into()
}

impl Px4Vehicle {
    /// Vehicle with system id `sysid`, booted at `now_s`: disarmed, AUTO.LOITER, on the
    /// ground.
    pub fn new(sysid: u8, cfg: VehicleConfig, now_s: f64) -> Self {
        let streams = cfg
            .rates_hz
            .iter()
            .map(|(id, hz)| {
                (
                    *id,
                    Stream {
                        interval_s: (*hz > 0.0).then(|| 1.0 / hz),
                        next_due_s: now_s,
                    },
                )
            })
            .collect();
        Self {
            sysid,
            cfg,
            boot_s: now_s,
            phase: Phase::Ground,
            armed: false,
            mode: Px4Mode::LOITER,
            stream_start_s: None,
            last_setpoint_s: None,
            setpoint: None,
            failsafe_since_s: None,
            failsafes: 0,
            hold_enu: None,
            idle_since_s: None,
            next_heartbeat_s: now_s,
            streams,
            pending: Vec::new(),
            ignored_setpoints: 0,
            last_view: None,
        }
    }

    /// Armed.
    #[cfg(test)]
    pub fn armed(&self) -> bool {
        self.armed
    }
    /// Current mode.
    #[cfg(test)]
    pub fn mode(&self) -> Px4Mode {
        self.mode
    }
    /// Current phase.
    /// Whether the motors are armed.
    pub fn is_armed(&self) -> bool {
        self.armed
    }
    pub fn phase(&self) -> Phase {
        self.phase
    }
    /// Armed and in OFFBOARD: ready for the episode to start.
    pub fn ready(&self) -> bool {
        self.armed && self.mode == Px4Mode::OFFBOARD
    }
    /// Failsafes entered so far.
    pub fn failsafes(&self) -> u64 {
        self.failsafes
    }
    /// Setpoints ignored so far (unsupported masks or frames, malformed values, not
    /// addressed to this vehicle's component).
    pub fn ignored_setpoints(&self) -> u64 {
        self.ignored_setpoints
    }

    /// A new episode: disarmed, AUTO.LOITER, on the ground, no failsafe. The setpoint
    /// stream (a property of the link) is kept.
    pub fn reset(&mut self) {
        self.phase = Phase::Ground;
        self.armed = false;
        self.mode = Px4Mode::LOITER;
        self.failsafe_since_s = None;
        self.hold_enu = None;
        self.idle_since_s = None;
        self.setpoint = None;
        self.last_view = None;
    }

    /// The episode starts: the model flies the drone from now on. A vehicle that is not
    /// ready (armed in OFFBOARD) is handed to the failsafe: armed, holding position in
    /// AUTO.LOITER, landing after `offboard_loss_land_s`. Returns whether it was ready.
    pub fn start_flight(&mut self, now_s: f64) -> bool {
        self.phase = Phase::Air;
        self.idle_since_s = None;
        if self.ready() {
            return true;
        }
        self.armed = true;
        self.enter_failsafe(now_s);
        false
    }

    /// The drone left the episode (arrived, crashed, or touched down after
    /// [`Control::Touchdown`]): landed and disarmed.
    pub fn leave(&mut self, touchdown: bool) {
        if self.phase == Phase::Out {
            return;
        }
        if touchdown {
            self.pending.push(status_text(
                MavSeverity::MAV_SEVERITY_INFO,
                "Landing detected",
            ));
        }
        if self.armed {
            self.pending.push(status_text(
                MavSeverity::MAV_SEVERITY_INFO,
                "Disarmed by landing",
            ));
        }
        self.phase = Phase::Out;
        self.armed = false;
        self.failsafe_since_s = None;
        self.idle_since_s = None;
    }

    /// Ground start (`sim-server --vehicles sitl`, where the vehicle really stands on the
    /// ground): whether an armed vehicle on the ground is being told to leave it, i.e. it
    /// is in OFFBOARD with a climbing velocity (> 0.1 m/s up), a position above
    /// [`LIFT_OFF_HEIGHT_M`] or an attitude setpoint with more than half the thrust, or in
    /// AUTO.TAKEOFF.
    pub fn wants_lift_off(&self) -> bool {
        if self.phase != Phase::Ground || !self.armed {
            return false;
        }
        match self.mode {
            Px4Mode::TAKEOFF => true,
            Px4Mode::OFFBOARD => match self.setpoint {
                Some(Offboard::VelocityNed(v)) | Some(Offboard::VelocityBody(v)) => v.z < -0.1,
                Some(Offboard::PositionNed { position, .. }) => -position.z > LIFT_OFF_HEIGHT_M,
                Some(Offboard::Attitude { thrust, .. }) => thrust > 0.5,
                None => false,
            },
            _ => false,
        }
    }

    /// The vehicle left the ground (ground start): the model flies it from now on.
    pub fn lift_off(&mut self) {
        if self.phase == Phase::Ground {
            self.phase = Phase::Air;
            self.idle_since_s = None;
        }
    }

    /// The vehicle touched down (ground start): landed and disarmed, on the ground again,
    /// ready to be armed for another flight (unlike [`Px4Vehicle::leave`], which takes a
    /// vehicle out of the episode for good).
    pub fn touch_down(&mut self) {
        if self.phase != Phase::Air {
            return;
        }
        self.pending.push(status_text(
            MavSeverity::MAV_SEVERITY_INFO,
            "Landing detected",
        ));
        if self.armed {
            self.pending.push(status_text(
                MavSeverity::MAV_SEVERITY_INFO,
                "Disarmed by landing",
            ));
        }
        self.phase = Phase::Ground;
        self.armed = false;
        self.mode = Px4Mode::LOITER;
        self.failsafe_since_s = None;
        self.idle_since_s = None;
        self.hold_enu = None;
        self.setpoint = None;
    }

    fn enter_failsafe(&mut self, now_s: f64) {
        self.mode = Px4Mode::LOITER;
        self.hold_enu = None;
        self.failsafe_since_s = Some(now_s);
        self.failsafes += 1;
        self.pending.push(status_text(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "Failsafe activated",
        ));
    }

    fn set_mode(&mut self, mode: Px4Mode) {
        if mode != self.mode {
            self.hold_enu = None;
        }
        self.mode = mode;
        self.failsafe_since_s = None;
    }

    fn arm(&mut self, now_s: f64) {
        if !self.armed {
            self.armed = true;
            if self.phase != Phase::Air {
                self.idle_since_s = Some(now_s);
            }
        }
    }

    fn landed_state(&self) -> MavLandedState {
        match self.phase {
            Phase::Ground | Phase::Out => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            Phase::Air if self.mode == Px4Mode::LAND => MavLandedState::MAV_LANDED_STATE_LANDING,
            Phase::Air => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        }
    }

    fn system_status(&self) -> MavState {
        if !self.armed {
            MavState::MAV_STATE_STANDBY
        } else if self.failsafe_since_s.is_some() {
            MavState::MAV_STATE_CRITICAL
        } else {
            MavState::MAV_STATE_ACTIVE
        }
    }

    fn snapshot(&self, now_s: f64, view: &DroneView) -> Snapshot {
        let mut v = *view;
        if self.phase != Phase::Air {
            v.velocity_enu = Vector3::zeros();
            v.angular_velocity_flu = Vector3::zeros();
        }
        Snapshot {
            time_boot_ms: ((now_s - self.boot_s).max(0.0) * 1e3) as u32,
            time_usec: ((now_s - self.boot_s).max(0.0) * 1e6) as u64,
            view: v,
            landed_state: self.landed_state(),
        }
    }

    /// The HEARTBEAT this vehicle sends now.
    pub fn heartbeat(&self) -> MavMessage {
        telemetry::heartbeat(self.mode, self.armed, self.system_status())
    }
    /// Handles one received message from system `src_sys`, component `src_comp`; returns
    /// the replies to send at once (ACKs, requested messages).
    pub fn handle(
        &mut self,
        msg: &MavMessage,
        src_sys: u8,
        src_comp: u8,
        now_s: f64,
    ) -> Vec<MavMessage> {
        let mine = |sys: u8, comp: u8| (sys == self.sysid || sys == 0) && (comp == 1 || comp == 0);
        match msg {
            MavMessage::COMMAND_LONG(c) if mine(c.target_system, c.target_component) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.command(c.command, p, src_sys, src_comp, now_s)
            }
            MavMessage::COMMAND_INT(c) if mine(c.target_system, c.target_component) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.command(c.command, p, src_sys, src_comp, now_s)
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) if s.target_system == self.sysid => {
                if s.target_component == 1 || s.target_component == 0 {
                    match decode_position_target(s) {
                        Some(sp) => self.accept_setpoint(sp, now_s),
                        None => self.ignored_setpoints += 1,
                    }
                } else {
                    self.ignored_setpoints += 1;
                }
                Vec::new()
            }
            MavMessage::SET_ATTITUDE_TARGET(s) if s.target_system == self.sysid => {
                if s.target_component == 1 || s.target_component == 0 {
                    match decode_attitude_target(s) {
                        Some(sp) => self.accept_setpoint(sp, now_s),
                        None => self.ignored_setpoints += 1,
                    }
                } else {
                    self.ignored_setpoints += 1;
                }
                Vec::new()
            }
            MavMessage::PARAM_REQUEST_LIST(r) if mine(r.target_system, r.target_component) => (0
                ..self.params().len())
                .filter_map(|i| self.param_value(i))
                .collect(),
            MavMessage::PARAM_REQUEST_READ(r) if mine(r.target_system, r.target_component) => {
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    self.param_index(&r.param_id[..])
                };
                idx.and_then(|i| self.param_value(i)).into_iter().collect()
            }
            // Read-only parameters: PARAM_SET is answered with the unchanged value.
            MavMessage::PARAM_SET(r) if mine(r.target_system, r.target_component) => self
                .param_index(&r.param_id[..])
                .and_then(|i| self.param_value(i))
                .into_iter()
                .collect(),
            _ => Vec::new(),
        }
    }
    /// One control tick at `now_s` with the drone's current state: runs the timers
    /// (offboard loss, failsafe landing, auto-disarm), returns the messages due now
    /// (heartbeat, telemetry, status texts) and what the model should fly.
    pub fn update(&mut self, now_s: f64, view: &DroneView) -> (Vec<MavMessage>, Control) {
        self.last_view = Some(*view);
        let lost = self
            .last_setpoint_s
            .is_none_or(|t| now_s - t > self.cfg.offboard_loss_s);
        if self.mode == Px4Mode::OFFBOARD && self.armed && self.phase != Phase::Out && lost {
            self.enter_failsafe(now_s);
            if self.phase == Phase::Ground {
                // On the ground there is nothing to land: hold (auto-disarm follows).
                self.failsafe_since_s = None;
            }
        }
        if let Some(t0) = self.failsafe_since_s {
            if self.phase == Phase::Air
                && self.mode == Px4Mode::LOITER
                && now_s - t0 >= self.cfg.offboard_loss_land_s
            {
                self.mode = Px4Mode::LAND;
                self.hold_enu = None;
                self.pending.push(status_text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Landing at current position",
                ));
            }
        }
        if self.armed && self.phase != Phase::Air {
            let t0 = *self.idle_since_s.get_or_insert(now_s);
            if self.cfg.auto_disarm_s > 0.0 && now_s - t0 >= self.cfg.auto_disarm_s {
                self.armed = false;
                self.idle_since_s = None;
                self.pending.push(status_text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Disarmed by auto preflight disarming",
                ));
            }
        }
        let control = self.control(view);
        let mut out = std::mem::take(&mut self.pending);
        if now_s >= self.next_heartbeat_s {
            out.push(self.heartbeat());
            self.next_heartbeat_s += 1.0;
            if self.next_heartbeat_s <= now_s {
                self.next_heartbeat_s = now_s + 1.0;
            }
        }
        let snap = self.snapshot(now_s, view);
        for (id, s) in self.streams.iter_mut() {
            let Some(iv) = s.interval_s else { continue };
            if now_s >= s.next_due_s {
                if let Some(m) = telemetry::message(*id, &snap) {
                    out.push(m);
                }
                s.next_due_s += iv;
                if s.next_due_s < now_s - iv {
                    s.next_due_s = now_s + iv;
                }
            }
        }
        (out, control)
    }

    fn hold(&mut self, view: &DroneView, max_speed: f64, vz: Option<f64>) -> Vector3<f64> {
        let target = *self.hold_enu.get_or_insert(view.position_enu);
        let mut v = (target - view.position_enu) * POSITION_GAIN_PER_S;
        if let Some(vz) = vz {
            v.z = 0.0;
            let s = v.norm();
            if s > max_speed {
                v *= max_speed / s;
            }
            v.z = vz;
            return v;
        }
        let s = v.norm();
        if s > max_speed {
            v *= max_speed / s;
        }
        v
    }

    fn control(&mut self, view: &DroneView) -> Control {
        if self.phase != Phase::Air {
            return Control::Frozen;
        }
        if !self.armed {
            // Motors off (forced disarm in the air): level, no thrust; the drone falls.
            let yaw = view.attitude_enu_flu.euler_angles().2;
            return Control::Attitude {
                attitude_enu_flu: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
                thrust_normalised: 0.0,
            };
        }
        match self.mode {
            Px4Mode::OFFBOARD => match self.setpoint {
                Some(Offboard::VelocityNed(v)) => Control::Velocity(ned_to_enu(v)),
                Some(Offboard::VelocityBody(b)) => {
                    let q_ned = attitude_enu_flu_to_ned_frd(&view.attitude_enu_flu);
                    let yaw = q_ned.euler_angles().2;
                    let (s, c) = yaw.sin_cos();
                    let v_ned = Vector3::new(c * b.x - s * b.y, s * b.x + c * b.y, b.z);
                    Control::Velocity(ned_to_enu(v_ned))
                }
                Some(Offboard::PositionNed {
                    position,
                    velocity_ff,
                }) => {
                    let target = ned_to_enu(position);
                    let mut v = ned_to_enu(velocity_ff)
                        + (target - view.position_enu) * POSITION_GAIN_PER_S;
                    let s = v.norm();
                    if s > self.cfg.max_speed_m_s {
                        v *= self.cfg.max_speed_m_s / s;
                    }
                    Control::Velocity(v)
                }
                Some(Offboard::Attitude { q_ned_frd, thrust }) => Control::Attitude {
                    attitude_enu_flu: attitude_ned_frd_to_enu_flu(&q_ned_frd),
                    thrust_normalised: thrust,
                },
                None => Control::Velocity(self.hold(view, HOLD_MAX_SPEED_M_S, None)),
            },
            Px4Mode::LAND => {
                if view.position_enu.z <= self.cfg.touchdown_height_m {
                    return Control::Touchdown;
                }
                let vz = -self.cfg.land_speed_m_s;
                Control::Velocity(self.hold(view, HOLD_MAX_SPEED_M_S, Some(vz)))
            }
            Px4Mode::TAKEOFF if view.position_enu.z < TAKEOFF_ALT_M => {
                Control::Velocity(self.hold(view, HOLD_MAX_SPEED_M_S, Some(TAKEOFF_SPEED_M_S)))
            }
            Px4Mode::TAKEOFF => {
                self.mode = Px4Mode::LOITER;
                self.hold_enu = None;
                Control::Velocity(self.hold(view, HOLD_MAX_SPEED_M_S, None))
            }
            _ => Control::Velocity(self.hold(view, HOLD_MAX_SPEED_M_S, None)),
        }
    }
}
/// A HEARTBEAT's `base_mode` as the dialect's flags.
pub fn base_mode_flags(mode: Px4Mode, armed: bool) -> MavModeFlag {
    MavModeFlag::from_bits_truncate(mode.base_mode(armed))
}

mod commands;
mod setpoints;
#[cfg(test)]
mod tests;

use setpoints::{decode_attitude_target, decode_position_target};
