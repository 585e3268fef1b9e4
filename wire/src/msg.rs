//! Message types of the Starling wire protocol.
//!
//! Plain data with no behaviour: arrays of `f64` in SI units, frames named in the field
//! (`_enu` = world East-North-Up, `_flu` = body Forward-Left-Up). The binary layout of each
//! message is in [`crate::codec`]; the one-byte codes of every enum are listed on the enum and
//! returned by its `code()` method.

use serde::{Deserialize, Serialize};

/// One drone's state, as published inside a [`StateBatchMsg`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneStateMsg {
    /// Drone id (0-based, as in the scenario).
    pub id: u32,
    /// Whether the drone is airborne and under control (false: on the ground or crashed).
    pub flying: bool,
    /// Position in the world ENU frame, m.
    pub position_enu_m: [f64; 3],
    /// Velocity in the world ENU frame, m/s.
    pub velocity_enu_m_s: [f64; 3],
    /// Attitude quaternion `[w, x, y, z]` rotating body FLU vectors into world ENU; unit norm
    /// (within [`crate::QUATERNION_NORM_TOLERANCE`], checked on decode).
    pub attitude_wxyz: [f64; 4],
    /// Body angular velocity in the body FLU frame, rad/s.
    pub angular_velocity_flu_rad_s: [f64; 3],
    /// When the state was measured, UNIX time in seconds: the publisher's best estimate of the
    /// measurement time (the sim-server's wall clock when it publishes a simulated state; for a
    /// bridge, the autopilot's own timestamp of the message mapped to UNIX time). Consumers
    /// judge staleness as `now − stamp_s`. Finite (checked on decode).
    pub stamp_s: f64,
}

/// The states of the drones inside one spatial cell at one tick
/// (key [`crate::Keys::cell_state`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateBatchMsg {
    /// Episode number.
    pub episode: u32,
    /// Simulation tick (control step) the states belong to.
    pub tick: u64,
    /// Simulated time of that tick, s.
    pub time_s: f64,
    /// The cell `(cx, cy)` the batch is for (see [`crate::cells`]).
    pub cell: (i32, i32),
    /// The drones inside the cell.
    pub states: Vec<DroneStateMsg>,
}

/// Simulated range rays of one drone (key [`crate::Keys::scan`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanMsg {
    /// Episode number.
    pub episode: u32,
    /// Tick the scan belongs to.
    pub tick: u64,
    /// Drone id.
    pub id: u32,
    /// Range of each ray, m, in the order fixed by the scenario's sensor configuration.
    pub rays_m: Vec<f64>,
}

/// One drone's view of a tick (key [`crate::Keys::view`]), published by a sim-server
/// that simulates the vehicles: the states of every drone in the 3 × 3 cells around
/// the drone's own cell (every drone its d_com disc can reach, since the cell side is
/// d_com) and its scan. An agent decides on it alone: one message per drone and tick
/// instead of a batch per cell of its block and a scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewMsg {
    /// Episode number.
    pub episode: u32,
    /// Tick the view belongs to.
    pub tick: u64,
    /// Simulated time of the tick, s.
    pub time_s: f64,
    /// Drone id.
    pub id: u32,
    /// The drone's cell (the centre of the 3 × 3 block).
    pub cell: (i32, i32),
    /// The states of the drones in the block, the drone's own among them, by id.
    pub states: Vec<DroneStateMsg>,
    /// The drone's scan: range of each ray, m (as [`ScanMsg::rays_m`]).
    pub rays_m: Vec<f64>,
}

/// Yaw part of a velocity setpoint.
///
/// Codes: 0 = `FollowVelocity` (no payload), 1 = `Angle`, 2 = `Rate` (each followed by one f64).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum YawMsg {
    /// Point the body x axis along the horizontal velocity.
    FollowVelocity,
    /// Absolute yaw, rad, ENU convention (0 = facing east, positive counter-clockwise seen from
    /// above).
    Angle(f64),
    /// Yaw rate about world up, rad/s, positive counter-clockwise.
    Rate(f64),
}

impl YawMsg {
    /// The one-byte tag.
    pub fn code(self) -> u8 {
        match self {
            YawMsg::FollowVelocity => 0,
            YawMsg::Angle(_) => 1,
            YawMsg::Rate(_) => 2,
        }
    }
}

/// What a setpoint commands.
///
/// Codes: 0 = `Velocity`, 1 = `Attitude`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum SetpointKindMsg {
    /// Velocity command in the world ENU frame.
    Velocity {
        /// Desired velocity, world ENU, m/s.
        velocity_enu_m_s: [f64; 3],
        /// Desired yaw behaviour.
        yaw: YawMsg,
    },
    /// Attitude-and-thrust command.
    Attitude {
        /// Desired attitude `[w, x, y, z]`, body FLU → world ENU, unit norm (checked on decode).
        attitude_wxyz: [f64; 4],
        /// Collective thrust, 0 = none, 1 = the airframe's maximum.
        thrust_normalised: f64,
    },
}

impl SetpointKindMsg {
    /// The one-byte tag.
    pub fn code(&self) -> u8 {
        match self {
            SetpointKindMsg::Velocity { .. } => 0,
            SetpointKindMsg::Attitude { .. } => 1,
        }
    }
}

/// A setpoint from an agent for one drone (key [`crate::Keys::setpoint`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetpointMsg {
    /// Episode number.
    pub episode: u32,
    /// The tick whose states the decision was made on (lockstep answers tick k with k).
    pub tick: u64,
    /// Drone id.
    pub id: u32,
    /// The command.
    pub setpoint: SetpointKindMsg,
}

macro_rules! coded_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $code:literal,)* }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        pub enum $name {
            $($(#[$vmeta])* $variant,)*
        }

        impl $name {
            /// Every variant, in code order.
            pub const ALL: &'static [$name] = &[$($name::$variant,)*];

            /// The one-byte code.
            pub fn code(self) -> u8 {
                match self {
                    $($name::$variant => $code,)*
                }
            }

            /// The variant of a code, `None` for an unknown code.
            pub fn from_code(code: u8) -> Option<$name> {
                match code {
                    $($code => Some($name::$variant),)*
                    _ => None,
                }
            }
        }
    };
}

coded_enum! {
    /// What happened to a drone. Codes in brackets.
    EventKindMsg {
        /// (0) Reached its goal.
        Arrival = 0,
        /// (1) Hit an obstacle.
        CollisionObstacle = 1,
        /// (2) Hit another drone (`other` = that drone).
        CollisionDrone = 2,
        /// (3) Hit the ground.
        CollisionGround = 3,
        /// (4) Hit the ceiling.
        CollisionCeiling = 4,
        /// (5) Came closer than the separation minimum to another drone (`other`).
        LossOfSeparation = 5,
        /// (6) Left the flight corridor.
        CorridorExit = 6,
        /// (7) The episode ran out of time for this drone.
        Timeout = 7,
        /// (8) Handed to failsafe (agent silent past the timeout): holds position.
        Failsafe = 8,
        /// (9) Its agent came back and took over again.
        AgentRejoined = 9,
        /// (10) The link to the vehicle was lost (bridge).
        LinkLost = 10,
        /// (11) Armed.
        Armed = 11,
        /// (12) Disarmed.
        Disarmed = 12,
        /// (13) Flight mode changed (bridge).
        ModeChanged = 13,
        /// (14) At its start pose for the coming episode, holding, ready (bridge).
        Ready = 14,
        /// (15) Came back inside the flight corridor after leaving it.
        CorridorReentry = 15,
    }
}

/// An event of one drone (key [`crate::Keys::event`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventMsg {
    /// Episode number.
    pub episode: u32,
    /// Tick at which it happened.
    pub tick: u64,
    /// Drone id.
    pub id: u32,
    /// What happened.
    pub kind: EventKindMsg,
    /// The other drone involved, if any.
    pub other: Option<u32>,
    /// Where the drone was, world ENU, m.
    pub position_enu_m: [f64; 3],
}

/// The mission of an episode, answered by the sim-server's queryable
/// (key [`crate::Keys::mission`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionMsg {
    /// Episode number.
    pub episode: u32,
    /// Seed of the episode (obstacles, goals, noise).
    pub episode_seed: u64,
    /// Number of agents (drones) in the episode.
    pub agents: u32,
    /// Control rate, Hz.
    pub control_hz: u32,
    /// Whether the sim waits for every live agent's setpoint before stepping.
    pub lockstep: bool,
    /// The scenario, as TOML text.
    pub scenario_toml: String,
    /// The airframe, as TOML text.
    pub airframe_toml: String,
}

coded_enum! {
    /// Phase of the simulation clock. Codes in brackets.
    ClockPhase {
        /// (0) The episode is running; agents decide on this tick.
        Running = 0,
        /// (1) The episode has ended; a new mission follows.
        EpisodeEnd = 1,
        /// (2) The sim-server is shutting down.
        Shutdown = 2,
    }
}

/// The lockstep clock, published after all states and scans of a tick
/// (key [`crate::Keys::clock`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockMsg {
    /// Episode number.
    pub episode: u32,
    /// Tick.
    pub tick: u64,
    /// Simulated time of the tick, s.
    pub time_s: f64,
    /// Phase.
    pub phase: ClockPhase,
}

coded_enum! {
    /// An operator command. Codes in brackets.
    CommandKindMsg {
        /// (0) Arm the motors.
        Arm = 0,
        /// (1) Take off to the start altitude.
        Takeoff = 1,
        /// (2) Start the mission (agents take control).
        Start = 2,
        /// (3) Hold position.
        Hold = 3,
        /// (4) Land.
        Land = 4,
    }
}

/// An operator command to the bridges and the sim-server (key [`crate::Keys::command`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandMsg {
    /// The drone addressed; `None` = the whole swarm.
    pub target: Option<u32>,
    /// The command.
    pub command: CommandKindMsg,
}

/// The `tick` of a [`SetpointMsg`] with which an agent says it has taken the
/// mission of `episode` and its subscriptions are in place (sent once per mission,
/// with a zero velocity); a server never applies it as a setpoint.
pub const READY_TICK: u64 = u64::MAX;
