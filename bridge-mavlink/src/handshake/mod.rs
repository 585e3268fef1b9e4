//! The flight sequence as a pure state machine: which command to send when, what to
//! stream, and how to react to acknowledgements, heartbeats, operator commands and agent
//! silence. No sockets, no clocks: every method takes `now` in seconds on a monotonic clock
//! the caller owns, so the order and the timeouts are unit-tested without a network.
//!
//! # PX4 (OFFBOARD)
//! `PreStream` (zero-velocity setpoints for [`Timing::pre_stream_s`] > 1 s) → `Arm`
//! (`MAV_CMD_COMPONENT_ARM_DISARM(1)`) → `Mode` (`MAV_CMD_DO_SET_MODE(1, 6, 0)`) → `Climb`
//! (velocity [`Timing::climb_speed_m_s`] up until the ENU altitude ≥ takeoff altitude −
//! [`Timing::altitude_tolerance_m`]) → `Hover` (position hold) or, with goal `Mission`, the
//! episode sequence below (or, when no world server announces episodes, `Mission` at once).
//! Setpoints stream in every one of these phases, so PX4 sees > 2 Hz for > 1 s
//! before the OFFBOARD request and never loses the stream once in OFFBOARD.
//!
//! # ArduPilot (GUIDED)
//! `Mode` (`DO_SET_MODE(1, 4)`) → `Arm` → `Takeoff` (`MAV_CMD_NAV_TAKEOFF`, param7 = altitude
//! above the vehicle's origin) → `Climb` (nothing streamed: a velocity setpoint would cancel
//! the take-off) → `Hover` / `Mission`. Land = `DO_SET_MODE(1, 9)` (LAND).
//!
//! Steps already satisfied by the vehicle are skipped (armed → no ARM; already above the
//! take-off altitude → no climb): this is what happens after a relink and with the simulated
//! vehicles, which start at altitude. The mode is always requested (a 1 Hz heartbeat can
//! be a second stale). With `--arm`, a failed sequence (retries exhausted) is tried again
//! [`AUTO_RETRY_S`] later.
//!
//! # Commands and retries
//! Every command waits for its `COMMAND_ACK`; `TEMPORARILY_REJECTED`, `DENIED`, `FAILED` or no
//! ACK within [`Timing::retry_interval_s`] → sent again (confirmation + 1), at most
//! [`Timing::max_attempts`] times; `IN_PROGRESS` waits up to [`Timing::in_progress_wait_s`]
//! for the final ACK without resending; `UNSUPPORTED` and the rest fail at once. A failure
//! leaves the machine in `Failed` with an error naming the command and the last result; any
//! operator command restarts the sequence from the vehicle's state.
//!
//! # Episodes (a world server announcing missions)
//! Each mission gives this drone's start pose (world ENU, the scenario's start lattice of
//! that episode's world). Airborne with goal `Mission`, the vehicle flies there (`Goto`:
//! velocity [`Timing::transit_gain_per_s`] · (start − position), capped at
//! [`Timing::transit_speed_m_s`]), holds it (`AtStart`: a position setpoint) once within
//! [`Timing::start_tolerance_m`] and slower than [`Timing::start_max_speed_m_s`], and
//! reports [`Action::Ready`]. The episode's first running clock hands it to the agent
//! (`Mission`); a vehicle not at its start pose by then holds and sits that episode out. The
//! episode's end (its clock) holds a vehicle still flying; the next mission sends every
//! holding or flying vehicle to its new start pose.
//!
//! # Holds
//! Every hold — hover at the take-off altitude, operator `hold`, the start pose, the end of
//! an episode, a silent agent — is a position setpoint ([`Stream::Position`]) at the point
//! where the hold began, not a zero velocity (on PX4 a zero-velocity OFFBOARD "hold" drifts:
//! 2.1 m up and 1.8 m sideways in 30 s, ECOSYSTEM.md). Only while no position has been
//! received yet is it a zero velocity.
//!
//! # Goals
//! How far the sequence goes is the [`Goal`]: operator `arm` → [`Goal::Armed`], `takeoff` →
//! [`Goal::Airborne`], `start` (or `--arm`) → [`Goal::Mission`]; `hold` → a position hold in
//! OFFBOARD until the next `start` or the next mission (a world server holds arrived and
//! crashed drones this way); `land` → the land command at once, whatever the phase.
//!
//! # Agent silence, disarm, mode changes, link loss
//! In `Mission`, no agent setpoint for [`Timing::agent_hold_s`] → a position hold where the
//! silence began ([`EventKindMsg::Failsafe`]); for [`Timing::agent_land_s`] → land (another
//! `Failsafe`). A fresh setpoint during the hold resumes forwarding
//! ([`EventKindMsg::AgentRejoined`]). Before the agent's first setpoint the vehicle holds
//! position where the mission began, and the land timer runs from the start of `Mission`, so
//! a bridge that never hears its agent lands after [`Timing::agent_land_s`] too (with a
//! `Failsafe` event).
//! A disarm seen in the heartbeat (armed → disarmed) ends the flight: with `auto` (the
//! `--arm` flag) the sequence runs again from the start unless the bridge itself commanded the
//! landing (so multi-episode simulations re-arm), otherwise the goal drops to idle. A change
//! from OFFBOARD/GUIDED to another mode that the bridge did not request (a pilot taking over)
//! yields: nothing is streamed until the next operator command. Link loss clears the agent's
//! setpoint and the pending command; the sequence resumes after the relink, and the agent must
//! send a fresh setpoint before it is forwarded again.

use mav::mavlink::dialects::common::{MavCmd, MavResult};
use mav::px4::{ardupilot, Px4Mode};
use wire::{CommandKindMsg, EventKindMsg, SetpointKindMsg};

/// Which autopilot is on the other end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Autopilot {
    /// PX4: OFFBOARD mode.
    Px4,
    /// ArduPilot Copter: GUIDED mode.
    Ardupilot,
}

impl std::str::FromStr for Autopilot {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "px4" => Ok(Autopilot::Px4),
            "ardupilot" => Ok(Autopilot::Ardupilot),
            _ => Err(format!(
                "unknown autopilot {s:?}: expected px4 or ardupilot"
            )),
        }
    }
}

/// Timeouts and speeds of the sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Timing {
    /// Setpoints streamed before the mode request, s (PX4 needs > 1 s at > 2 Hz).
    pub pre_stream_s: f64,
    /// Resend interval of an unacknowledged or rejected command, s.
    pub retry_interval_s: f64,
    /// Sends of one command before giving up.
    pub max_attempts: u32,
    /// How long an `IN_PROGRESS` ACK may take to turn final, s.
    pub in_progress_wait_s: f64,
    /// Climb speed of the PX4 take-off, m/s.
    pub climb_speed_m_s: f64,
    /// Take-off altitude, world ENU z, m.
    pub takeoff_alt_m: f64,
    /// The climb ends at `takeoff_alt_m − altitude_tolerance_m`.
    pub altitude_tolerance_m: f64,
    /// Agent silence before the position hold, s.
    pub agent_hold_s: f64,
    /// Agent silence before the landing, s.
    pub agent_land_s: f64,
    /// The vehicle's local origin, world ENU z, m (ArduPilot's take-off altitude is relative to
    /// it).
    pub origin_z_m: f64,
    /// Top speed of the transit to an episode's start pose, m/s.
    pub transit_speed_m_s: f64,
    /// Gain of the transit's velocity command v = k · (start − position), 1/s.
    pub transit_gain_per_s: f64,
    /// At the start pose: within this distance of it, m …
    pub start_tolerance_m: f64,
    /// … and slower than this, m/s.
    pub start_max_speed_m_s: f64,
}

impl Default for Timing {
    /// 1.2 s of pre-stream (> PX4's 1 s), 5 sends 0.5 s apart (ACKs come within ~10 ms), 1 m/s
    /// climb to 5 m, hold after 0.5 s and land after 5 s of agent silence; transit to a start
    /// pose at up to 3 m/s (the scenarios' v_max) with gain 1 s⁻¹, at the start pose within
    /// 0.3 m and below 0.3 m/s.
    fn default() -> Timing {
        Timing {
            pre_stream_s: 1.2,
            retry_interval_s: 0.5,
            max_attempts: 5,
            in_progress_wait_s: 5.0,
            climb_speed_m_s: 1.0,
            takeoff_alt_m: 5.0,
            altitude_tolerance_m: 0.3,
            agent_hold_s: 0.5,
            agent_land_s: 5.0,
            origin_z_m: 0.0,
            transit_speed_m_s: 3.0,
            transit_gain_per_s: 1.0,
            start_tolerance_m: 0.3,
            start_max_speed_m_s: 0.3,
        }
    }
}

/// What the bridge knows of the vehicle (from HEARTBEAT and LOCAL_POSITION_NED).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleView {
    /// HEARTBEAT base_mode has MAV_MODE_FLAG_SAFETY_ARMED.
    pub armed: bool,
    /// HEARTBEAT custom_mode.
    pub custom_mode: u32,
    /// World ENU altitude, m, if a position has been received.
    pub altitude_m: Option<f64>,
    /// World ENU position (swarm frame, `--origin-enu` applied), m, if received.
    pub position_enu_m: Option<[f64; 3]>,
    /// World ENU velocity, m/s, if received.
    pub velocity_enu_m_s: Option<[f64; 3]>,
    /// Heading, ENU convention (0 = east, counter-clockwise), rad, if received.
    pub yaw_enu_rad: Option<f64>,
}

/// How far the flight sequence should go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Goal {
    /// Nothing.
    Idle,
    /// Armed on the ground, setpoints streaming.
    Armed,
    /// Airborne at the take-off altitude, holding.
    Airborne,
    /// Flying the agent's setpoints.
    Mission,
}

/// Where the sequence is.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// No autopilot heartbeat (yet, or any more).
    NoLink,
    /// Linked, nothing requested.
    Idle,
    /// Streaming zero velocity before arming / the mode request (PX4), since `since`.
    PreStream {
        /// When streaming started, s.
        since: f64,
    },
    /// ARM sent, waiting for the ACK.
    Arm,
    /// Armed on the ground (goal [`Goal::Armed`]), streaming zero velocity.
    Armed,
    /// Mode request (OFFBOARD / GUIDED) sent.
    Mode,
    /// ArduPilot take-off command sent.
    Takeoff,
    /// Climbing to the take-off altitude.
    Climb,
    /// At altitude, holding position (goal [`Goal::Airborne`]).
    Hover,
    /// Flying to the start pose of the mission's episode (world ENU).
    Goto {
        /// The start pose, m.
        start_enu_m: [f64; 3],
    },
    /// At the start pose, holding it, ready ([`Action::Ready`] sent); the agent takes over
    /// on the episode's first running clock.
    AtStart {
        /// The start pose, m.
        start_enu_m: [f64; 3],
    },
    /// Forwarding the agent's setpoints.
    Mission,
    /// Holding position until `start` or the next mission: operator `hold`, the end of an
    /// episode, or the world server's hold of an arrived or crashed drone.
    Hold,
    /// Land command sent / landing until disarmed.
    Land,
    /// A pilot or failsafe switched the mode: the bridge streams nothing.
    Yielded,
    /// A command was not accepted.
    Failed(String),
}

/// What the caller must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send this command (COMMAND_LONG) with this confirmation number.
    Send(CommandSpec, u8),
    /// Publish this event.
    Event(EventKindMsg),
    /// Publish [`EventKindMsg::Ready`] for this episode: at its start pose, holding.
    Ready(u32),
    /// Print this line (warnings, errors, progress).
    Log(String),
}

mod command;
mod episode;
#[cfg(test)]
mod tests;

pub use command::CommandSpec;
use command::{Pending, Progress};
use episode::MissionStart;
pub use episode::{transit_velocity, Stream};

/// Agent-silence state in `Mission`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Silence {
    Fresh,
    Holding,
}

/// With `--arm`, how long after a failed sequence (s) it is tried again.
pub const AUTO_RETRY_S: f64 = 2.0;

/// The flight-sequence state machine (see the [module docs](self)).
#[derive(Debug, Clone)]
pub struct Handshake {
    autopilot: Autopilot,
    timing: Timing,
    auto: bool,
    goal: Goal,
    phase: Phase,
    pending: Option<Pending>,
    /// Message-interval requests still to make, and the one in flight.
    intervals: Vec<CommandSpec>,
    interval_pending: Option<Pending>,
    interval_specs: Vec<CommandSpec>,
    landing_by_us: bool,
    /// When the sequence last failed (with `--arm` it is tried again
    /// [`AUTO_RETRY_S`] later).
    failed_at: Option<f64>,
    /// Previous heartbeat (armed, in the bridge's flight mode).
    prev_armed: Option<bool>,
    prev_flight_mode: Option<bool>,
    agent: Option<(SetpointKindMsg, f64)>,
    silence: Silence,
    /// The episode the world server announced last, and how far this vehicle got with it.
    mission: Option<MissionStart>,
    /// Where (and with which heading) the current hold keeps the vehicle.
    hold_at: Option<([f64; 3], Option<f64>)>,
    /// When `Mission` was entered (the agent-silence timers run from here until the
    /// agent's first setpoint).
    mission_since: f64,
}

impl Handshake {
    /// A machine for `autopilot`. `auto` = the `--arm` flag: start the whole sequence as soon
    /// as the link is up, and again after each disarm the bridge did not cause.
    /// `intervals` = the SET_MESSAGE_INTERVAL commands to make after each link-up.
    pub fn new(
        autopilot: Autopilot,
        timing: Timing,
        auto: bool,
        intervals: Vec<CommandSpec>,
    ) -> Handshake {
        Handshake {
            autopilot,
            timing,
            auto,
            goal: if auto { Goal::Mission } else { Goal::Idle },
            phase: Phase::NoLink,
            pending: None,
            intervals: Vec::new(),
            interval_pending: None,
            interval_specs: intervals,
            landing_by_us: false,
            failed_at: None,
            prev_armed: None,
            prev_flight_mode: None,
            agent: None,
            silence: Silence::Fresh,
            mission: None,
            hold_at: None,
            mission_since: 0.0,
        }
    }

    /// The current phase.
    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// The current goal.
    pub fn goal(&self) -> Goal {
        self.goal
    }

    /// The timing in use.
    pub fn timing(&self) -> &Timing {
        &self.timing
    }

    /// Whether `custom_mode` is the bridge's flight mode (OFFBOARD / GUIDED).
    pub fn is_flight_mode(&self, custom_mode: u32) -> bool {
        match self.autopilot {
            Autopilot::Px4 => Px4Mode::from_custom_mode(custom_mode).main == Px4Mode::OFFBOARD.main,
            Autopilot::Ardupilot => custom_mode == ardupilot::GUIDED,
        }
    }

    fn mode_command(&self) -> CommandSpec {
        match self.autopilot {
            Autopilot::Px4 => CommandSpec::set_mode(u32::from(Px4Mode::OFFBOARD.main), 0),
            Autopilot::Ardupilot => CommandSpec::set_mode(ardupilot::GUIDED, 0),
        }
    }

    fn land_command(&self) -> CommandSpec {
        match self.autopilot {
            Autopilot::Px4 => CommandSpec::px4_land(),
            Autopilot::Ardupilot => CommandSpec::set_mode(ardupilot::LAND, 0),
        }
    }

    fn enter(&mut self, phase: Phase, spec: Option<CommandSpec>, now: f64) {
        self.phase = phase;
        self.pending = spec.map(|s| Pending::new(s, now));
    }

    /// The autopilot's heartbeat has been found (first time or after a loss).
    pub fn link_up(&mut self, now: f64) -> Vec<Action> {
        self.phase = Phase::Idle;
        self.pending = None;
        self.agent = None;
        self.prev_armed = None;
        self.prev_flight_mode = None;
        self.intervals = self.interval_specs.iter().rev().copied().collect();
        self.interval_pending = None;
        let mut out = Vec::new();
        self.advance_intervals(now, &mut out);
        out
    }

    /// The autopilot's heartbeat has stopped: stop streaming, forget the agent's setpoint.
    pub fn link_lost(&mut self) {
        self.phase = Phase::NoLink;
        self.pending = None;
        self.interval_pending = None;
        self.intervals.clear();
        self.agent = None;
        self.silence = Silence::Fresh;
    }

    /// A new valid agent setpoint.
    pub fn on_agent_setpoint(&mut self, now: f64, sp: SetpointKindMsg) -> Vec<Action> {
        let mut out = Vec::new();
        if self.phase == Phase::NoLink {
            return out; // nothing from before a relink is replayed
        }
        if self.phase == Phase::Mission && self.silence == Silence::Holding {
            out.push(Action::Event(EventKindMsg::AgentRejoined));
            out.push(Action::Log(
                "agent back: forwarding its setpoints again".into(),
            ));
        }
        self.silence = Silence::Fresh;
        self.agent = Some((sp, now));
        out
    }

    /// An operator command (already filtered for this drone).
    pub fn command(&mut self, now: f64, cmd: CommandKindMsg) -> Vec<Action> {
        let mut out = Vec::new();
        let restartable = matches!(
            self.phase,
            Phase::Idle | Phase::Failed(_) | Phase::Yielded | Phase::Land
        );
        match cmd {
            CommandKindMsg::Land => {
                self.land(now, "operator land", &mut out);
                return out;
            }
            CommandKindMsg::Hold => {
                if self.phase == Phase::Climb {
                    self.goal = Goal::Airborne;
                    out.push(Action::Log(
                        "operator hold: hovering at the take-off altitude".into(),
                    ));
                } else if matches!(
                    self.phase,
                    Phase::Mission | Phase::Goto { .. } | Phase::AtStart { .. }
                ) {
                    self.phase = Phase::Hold;
                    self.hold_at = None; // taken from the next position seen
                    out.push(Action::Log(
                        "operator hold: holding position until start or the next mission".into(),
                    ));
                } else if matches!(self.phase, Phase::Hover | Phase::Hold) {
                    out.push(Action::Log("operator hold: already holding".into()));
                } else {
                    out.push(Action::Log(format!(
                        "operator hold ignored in phase {:?}",
                        self.phase
                    )));
                }
                return out;
            }
            CommandKindMsg::Arm => self.goal = self.goal.max(Goal::Armed),
            CommandKindMsg::Takeoff => self.goal = self.goal.max(Goal::Airborne),
            CommandKindMsg::Start => {
                self.goal = Goal::Mission;
                if matches!(self.phase, Phase::Hover | Phase::Hold) {
                    self.enter_mission(now);
                }
            }
        }
        self.landing_by_us = false;
        if restartable && self.phase != Phase::Idle {
            self.phase = Phase::Idle;
            self.pending = None;
        }
        out
    }

    fn land(&mut self, now: f64, why: &str, out: &mut Vec<Action>) {
        if self.phase == Phase::NoLink {
            out.push(Action::Log(format!("{why}: no link to the autopilot")));
            return;
        }
        out.push(Action::Log(format!("{why}: landing")));
        self.goal = Goal::Idle;
        self.landing_by_us = true;
        let spec = self.land_command();
        self.enter(Phase::Land, Some(spec), now);
        // Send at once (the caller may be a subscriber callback: no wait for a tick).
        if let Some(p) = self.pending.as_mut() {
            p.tick(now, &self.timing, out);
        }
    }

    /// A COMMAND_ACK from the autopilot.
    pub fn on_ack(
        &mut self,
        now: f64,
        command: MavCmd,
        result: MavResult,
        v: &VehicleView,
    ) -> Vec<Action> {
        let mut out = Vec::new();
        if let Some(p) = self
            .interval_pending
            .as_mut()
            .filter(|p| p.spec.command == command)
        {
            match p.ack(now, result, &self.timing) {
                Progress::Waiting => {}
                Progress::Accepted => {
                    self.interval_pending = None;
                    self.advance_intervals(now, &mut out);
                }
                Progress::Failed(e) => {
                    out.push(Action::Log(format!("warning: {e}")));
                    self.interval_pending = None;
                    self.advance_intervals(now, &mut out);
                }
            }
            return out;
        }
        let Some(p) = self.pending.as_mut().filter(|p| p.spec.command == command) else {
            return out;
        };
        match p.ack(now, result, &self.timing) {
            Progress::Waiting => {}
            Progress::Failed(e) => self.fail(e, now, &mut out),
            Progress::Accepted => {
                self.pending = None;
                self.accepted(now, v, &mut out);
            }
        }
        out
    }

    fn fail(&mut self, e: String, now: f64, out: &mut Vec<Action>) {
        out.push(Action::Log(format!("error: {e}")));
        self.pending = None;
        self.phase = Phase::Failed(e);
        self.failed_at = Some(now);
    }

    fn advance_intervals(&mut self, now: f64, out: &mut Vec<Action>) {
        if self.interval_pending.is_none() {
            if let Some(spec) = self.intervals.pop() {
                let mut p = Pending::new(spec, now);
                p.tick(now, &self.timing, out);
                self.interval_pending = Some(p);
            }
        }
    }

    /// After the current phase's command was accepted.
    fn accepted(&mut self, now: f64, v: &VehicleView, out: &mut Vec<Action>) {
        match (&self.phase, self.autopilot) {
            (Phase::Arm, Autopilot::Px4) => {
                if self.goal >= Goal::Airborne {
                    self.begin_mode(now, v, out);
                } else {
                    self.phase = Phase::Armed;
                }
            }
            (Phase::Arm, Autopilot::Ardupilot) => {
                if self.goal >= Goal::Airborne {
                    self.begin_takeoff(now, v);
                } else {
                    self.phase = Phase::Armed;
                }
            }
            (Phase::Mode, Autopilot::Px4) => self.phase = Phase::Climb,
            (Phase::Mode, Autopilot::Ardupilot) => self.begin_arm(now, v, out),
            (Phase::Takeoff, _) => self.phase = Phase::Climb,
            (Phase::Land, _) => {} // stays in Land until the disarm
            _ => {}
        }
        self.step_climb(now, v, out);
    }

    fn begin_arm(&mut self, now: f64, v: &VehicleView, out: &mut Vec<Action>) {
        if v.armed {
            self.phase = Phase::Arm;
            self.accepted(now, v, out);
        } else {
            self.enter(Phase::Arm, Some(CommandSpec::arm()), now);
        }
    }

    /// The mode is always requested, even when the last heartbeat already shows it:
    /// heartbeats come at 1 Hz, so after a disarm or a relink the mode seen may be a
    /// second old (a simulated vehicle reset for a new episode, a pilot's switch), and
    /// asking for the current mode is harmless (PX4 and ArduPilot ACK it).
    fn begin_mode(&mut self, now: f64, _v: &VehicleView, _out: &mut Vec<Action>) {
        let spec = self.mode_command();
        self.enter(Phase::Mode, Some(spec), now);
    }

    fn begin_takeoff(&mut self, now: f64, v: &VehicleView) {
        if self.reached_altitude(v) {
            self.phase = Phase::Climb;
        } else {
            let rel = self.timing.takeoff_alt_m - self.timing.origin_z_m;
            self.enter(Phase::Takeoff, Some(CommandSpec::takeoff(rel as f32)), now);
        }
    }

    fn reached_altitude(&self, v: &VehicleView) -> bool {
        v.altitude_m
            .is_some_and(|z| z >= self.timing.takeoff_alt_m - self.timing.altitude_tolerance_m)
    }

    fn step_climb(&mut self, now: f64, v: &VehicleView, out: &mut Vec<Action>) {
        if self.phase == Phase::Climb && self.reached_altitude(v) {
            if self.goal >= Goal::Mission {
                out.push(Action::Log("at take-off altitude".into()));
                self.begin_flight(now, out);
            } else {
                self.phase = Phase::Hover;
                self.hold_at = None;
                out.push(Action::Log("at take-off altitude: hovering".into()));
            }
        }
        if self.phase == Phase::Hover && self.goal >= Goal::Mission {
            self.begin_flight(now, out);
        }
    }

    /// Heartbeat transitions: disarm and mode changes not requested by the bridge.
    fn watch_heartbeat(&mut self, v: &VehicleView, out: &mut Vec<Action>) {
        let flight_mode = self.is_flight_mode(v.custom_mode);
        let was_armed = self.prev_armed.replace(v.armed);
        let was_flight = self.prev_flight_mode.replace(flight_mode);
        let flying_phase = matches!(
            self.phase,
            Phase::Armed
                | Phase::Mode
                | Phase::Takeoff
                | Phase::Climb
                | Phase::Hover
                | Phase::Goto { .. }
                | Phase::AtStart { .. }
                | Phase::Mission
                | Phase::Hold
                | Phase::Land
        );
        if was_armed == Some(true) && !v.armed && flying_phase {
            self.pending = None;
            self.agent = None;
            if self.auto && !self.landing_by_us {
                self.goal = Goal::Mission;
                out.push(Action::Log(
                    "disarmed: running the sequence again (--arm)".into(),
                ));
            } else {
                self.goal = Goal::Idle;
                out.push(Action::Log("disarmed".into()));
            }
            self.landing_by_us = false;
            self.phase = Phase::Idle;
            return;
        }
        if was_flight == Some(true)
            && !flight_mode
            && matches!(
                self.phase,
                Phase::Climb
                    | Phase::Hover
                    | Phase::Goto { .. }
                    | Phase::AtStart { .. }
                    | Phase::Mission
                    | Phase::Hold
            )
        {
            out.push(Action::Log(format!(
                "mode changed to custom_mode {:#010x} by someone else: yielding until the next operator command",
                v.custom_mode
            )));
            self.goal = Goal::Idle;
            self.phase = Phase::Yielded;
            self.pending = None;
        }
    }

    /// Advances the sequence (call at the stream rate and after every heartbeat).
    pub fn step(&mut self, now: f64, v: &VehicleView) -> Vec<Action> {
        let mut out = Vec::new();
        if self.phase == Phase::NoLink {
            return out;
        }
        self.watch_heartbeat(v, &mut out);
        if let Some(p) = self.interval_pending.as_mut() {
            match p.tick(now, &self.timing, &mut out) {
                Progress::Failed(e) => {
                    out.push(Action::Log(format!("warning: {e}")));
                    self.interval_pending = None;
                    self.advance_intervals(now, &mut out);
                }
                Progress::Waiting | Progress::Accepted => {}
            }
        }
        if self.auto && matches!(self.phase, Phase::Failed(_)) {
            if let Some(at) = self.failed_at {
                if now - at >= AUTO_RETRY_S {
                    out.push(Action::Log(
                        "retrying the sequence (--arm keeps trying)".into(),
                    ));
                    self.failed_at = None;
                    self.phase = Phase::Idle;
                }
            }
        }
        if self.phase == Phase::Idle && self.goal > Goal::Idle {
            match self.autopilot {
                Autopilot::Px4 => self.phase = Phase::PreStream { since: now },
                Autopilot::Ardupilot => self.begin_mode(now, v, &mut out),
            }
        }
        if let Phase::PreStream { since } = self.phase {
            if now - since + 1e-9 >= self.timing.pre_stream_s {
                self.begin_arm(now, v, &mut out);
            }
        }
        if self.phase == Phase::Armed && self.goal >= Goal::Airborne {
            match self.autopilot {
                Autopilot::Px4 => self.begin_mode(now, v, &mut out),
                Autopilot::Ardupilot => self.begin_takeoff(now, v),
            }
        }
        self.step_climb(now, v, &mut out);
        if let Phase::Goto { start_enu_m } = self.phase {
            if self.at_start(v, &start_enu_m) {
                self.phase = Phase::AtStart { start_enu_m };
                self.hold_at = Some((start_enu_m, v.yaw_enu_rad));
                if let Some(m) = self.mission {
                    out.push(Action::Log(format!(
                        "episode {}: at the start pose, holding, ready",
                        m.episode
                    )));
                    out.push(Action::Ready(m.episode));
                }
            }
        }
        if matches!(self.phase, Phase::Hover | Phase::Hold) {
            self.capture_hold(v);
        }
        if self.phase == Phase::Mission {
            // From the agent's last setpoint, or from the start of the mission when no agent
            // was ever heard (a bridge whose agent never comes lands too).
            let (since, heard) = match self.agent {
                Some((_, at)) => (at, "agent silent"),
                None => (self.mission_since, "no agent heard"),
            };
            let age = now - since;
            if age > self.timing.agent_land_s {
                out.push(Action::Event(EventKindMsg::Failsafe));
                let why = format!("{heard} for {age:.1} s");
                self.land(now, &why, &mut out);
                self.agent = None;
            } else if age > self.timing.agent_hold_s
                && self.silence == Silence::Fresh
                && self.agent.is_some()
            {
                self.silence = Silence::Holding;
                self.hold_at = None;
                self.capture_hold(v);
                out.push(Action::Event(EventKindMsg::Failsafe));
                out.push(Action::Log(format!(
                    "{heard} for {age:.2} s: holding position"
                )));
            } else if self.agent.is_none() {
                // Before the agent's first setpoint: hold where the mission began.
                self.capture_hold(v);
            }
        }
        if let Some(p) = self.pending.as_mut() {
            if let Progress::Failed(e) = p.tick(now, &self.timing, &mut out) {
                self.fail(e, now, &mut out);
            }
        }
        out
    }
}
