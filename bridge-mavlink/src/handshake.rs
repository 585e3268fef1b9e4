//! The flight sequence as a pure state machine: which command to send when, what to
//! stream, and how to react to acknowledgements, heartbeats, operator commands and agent
//! silence. No sockets, no clocks: every method takes `now` in seconds on a monotonic clock
//! the caller owns, so the order and the timeouts are unit-tested without a network.
//!
//! # PX4 (OFFBOARD)
//! `PreStream` (zero-velocity setpoints for [`Timing::pre_stream_s`] > 1 s) → `Arm`
//! (`MAV_CMD_COMPONENT_ARM_DISARM(1)`) → `Mode` (`MAV_CMD_DO_SET_MODE(1, 6, 0)`) → `Climb`
//! (velocity [`Timing::climb_speed_m_s`] up until the ENU altitude ≥ takeoff altitude −
//! [`Timing::altitude_tolerance_m`]) → `Hover` (zero velocity) or `Mission` (the agent's
//! setpoints). Setpoints stream in every one of these phases, so PX4 sees > 2 Hz for > 1 s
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
//! # Goals
//! How far the sequence goes is the [`Goal`]: operator `arm` → [`Goal::Armed`], `takeoff` →
//! [`Goal::Airborne`], `start` (or `--arm`) → [`Goal::Mission`]; `hold` → zero velocity in
//! OFFBOARD until the next `start`; `land` → the land command at once, whatever the phase.
//!
//! # Agent silence, disarm, mode changes, link loss
//! In `Mission`, no agent setpoint for [`Timing::agent_hold_s`] → zero velocity
//! ([`EventKindMsg::Failsafe`]); for [`Timing::agent_land_s`] → land (another `Failsafe`). A
//! fresh setpoint during the hold resumes forwarding ([`EventKindMsg::AgentRejoined`]).
//! Before the first setpoint of a mission the drone hovers and no timer runs.
//! A disarm seen in the heartbeat (armed → disarmed) ends the flight: with `auto` (the
//! `--arm` flag) the sequence runs again from the start unless the bridge itself commanded the
//! landing (so multi-episode simulations re-arm), otherwise the goal drops to idle. A change
//! from OFFBOARD/GUIDED to another mode that the bridge did not request (a pilot taking over)
//! yields: nothing is streamed until the next operator command. Link loss clears the agent's
//! setpoint and the pending command; the sequence resumes after the relink, and the agent must
//! send a fresh setpoint before it is forwarded again.

use mav::mavlink::dialects::common::{MavCmd, MavResult};
use mav::px4::{ardupilot, Px4Mode};
use wire::{CommandKindMsg, EventKindMsg, SetpointKindMsg, YawMsg};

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
    /// Agent silence before the zero-velocity hold, s.
    pub agent_hold_s: f64,
    /// Agent silence before the landing, s.
    pub agent_land_s: f64,
    /// The vehicle's local origin, world ENU z, m (ArduPilot's take-off altitude is relative to
    /// it).
    pub origin_z_m: f64,
}

impl Default for Timing {
    /// 1.2 s of pre-stream (> PX4's 1 s), 5 sends 0.5 s apart (ACKs come within ~10 ms), 1 m/s
    /// climb to 5 m, hold after 0.5 s and land after 5 s of agent silence.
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
    /// At altitude, zero velocity (goal [`Goal::Airborne`]).
    Hover,
    /// Forwarding the agent's setpoints.
    Mission,
    /// Operator hold: zero velocity until `start`.
    Hold,
    /// Land command sent / landing until disarmed.
    Land,
    /// A pilot or failsafe switched the mode: the bridge streams nothing.
    Yielded,
    /// A command was not accepted.
    Failed(String),
}

/// One MAVLink command (COMMAND_LONG) to send. Equality compares the parameters bit for bit
/// (NaN parameters mean "unchanged / here" and must compare equal).
#[derive(Debug, Clone, Copy)]
pub struct CommandSpec {
    /// The command.
    pub command: MavCmd,
    /// param1..param7.
    pub params: [f32; 7],
}

impl PartialEq for CommandSpec {
    fn eq(&self, other: &CommandSpec) -> bool {
        self.command == other.command
            && self
                .params
                .iter()
                .zip(&other.params)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

impl CommandSpec {
    fn new(command: MavCmd, params: [f32; 7]) -> CommandSpec {
        CommandSpec { command, params }
    }

    /// ARM.
    pub fn arm() -> CommandSpec {
        Self::new(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// DO_SET_MODE(CUSTOM_MODE_ENABLED, main, sub).
    pub fn set_mode(main: u32, sub: u32) -> CommandSpec {
        Self::new(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// PX4 NAV_LAND at the current position (yaw, latitude, longitude, altitude NaN =
    /// unchanged / here).
    pub fn px4_land() -> CommandSpec {
        let nan = f32::NAN;
        Self::new(
            MavCmd::MAV_CMD_NAV_LAND,
            [0.0, 0.0, 0.0, nan, nan, nan, nan],
        )
    }

    /// ArduPilot NAV_TAKEOFF to `alt_m` above the origin.
    pub fn takeoff(alt_m: f32) -> CommandSpec {
        Self::new(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m],
        )
    }

    /// SET_MESSAGE_INTERVAL(message id, interval µs).
    pub fn message_interval(message_id: u32, hz: f64) -> CommandSpec {
        Self::new(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [
                message_id as f32,
                (1e6 / hz) as f32,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        )
    }

    /// A readable name, e.g. `MAV_CMD_DO_SET_MODE(1, 6, 0)`.
    pub fn describe(&self) -> String {
        let p = &self.params;
        match self.command {
            MavCmd::MAV_CMD_DO_SET_MODE => {
                format!("{:?}({}, {}, {})", self.command, p[0], p[1], p[2])
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => format!("{:?}({})", self.command, p[0]),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                format!("{:?}(message {}, {} µs)", self.command, p[0], p[1])
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => format!("{:?}(alt {} m)", self.command, p[6]),
            c => format!("{c:?}"),
        }
    }
}

/// What the caller must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send this command (COMMAND_LONG) with this confirmation number.
    Send(CommandSpec, u8),
    /// Publish this event.
    Event(EventKindMsg),
    /// Print this line (warnings, errors, progress).
    Log(String),
}

/// A command waiting for its ACK.
#[derive(Debug, Clone, PartialEq)]
struct Pending {
    spec: CommandSpec,
    attempts: u32,
    next_send_at: f64,
    last_result: Option<MavResult>,
}

enum Progress {
    Waiting,
    Accepted,
    Failed(String),
}

impl Pending {
    fn new(spec: CommandSpec, now: f64) -> Pending {
        Pending {
            spec,
            attempts: 0,
            next_send_at: now,
            last_result: None,
        }
    }

    fn error(&self) -> String {
        let last = match self.last_result {
            Some(r) => format!("last result {r:?}"),
            None => "no COMMAND_ACK".to_string(),
        };
        format!(
            "{} not accepted after {} attempt(s) ({last})",
            self.spec.describe(),
            self.attempts
        )
    }

    /// Sends when due; fails when the attempts are used up.
    fn tick(&mut self, now: f64, t: &Timing, out: &mut Vec<Action>) -> Progress {
        if now + 1e-9 < self.next_send_at {
            return Progress::Waiting;
        }
        if self.attempts >= t.max_attempts {
            return Progress::Failed(self.error());
        }
        out.push(Action::Send(self.spec, self.attempts.min(255) as u8));
        self.attempts += 1;
        self.next_send_at = now + t.retry_interval_s;
        Progress::Waiting
    }

    fn ack(&mut self, now: f64, result: MavResult, t: &Timing) -> Progress {
        self.last_result = Some(result);
        match result {
            MavResult::MAV_RESULT_ACCEPTED => Progress::Accepted,
            MavResult::MAV_RESULT_IN_PROGRESS => {
                self.next_send_at = now + t.in_progress_wait_s;
                Progress::Waiting
            }
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            | MavResult::MAV_RESULT_DENIED
            | MavResult::MAV_RESULT_FAILED => Progress::Waiting,
            _ => Progress::Failed(format!("{} refused with {result:?}", self.spec.describe())),
        }
    }
}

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
                if matches!(self.phase, Phase::Mission | Phase::Hover | Phase::Climb) {
                    self.goal = Goal::Airborne;
                    if self.phase == Phase::Mission {
                        self.phase = Phase::Hold;
                    }
                    out.push(Action::Log("operator hold: zero velocity".into()));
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
                    self.phase = Phase::Mission;
                    self.silence = Silence::Fresh;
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
        self.step_climb(v, out);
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

    fn step_climb(&mut self, v: &VehicleView, out: &mut Vec<Action>) {
        if self.phase == Phase::Climb && self.reached_altitude(v) {
            if self.goal >= Goal::Mission {
                self.phase = Phase::Mission;
                self.silence = Silence::Fresh;
                out.push(Action::Log("at take-off altitude: started".into()));
            } else {
                self.phase = Phase::Hover;
                out.push(Action::Log("at take-off altitude: hovering".into()));
            }
        }
        if self.phase == Phase::Hover && self.goal >= Goal::Mission {
            self.phase = Phase::Mission;
            self.silence = Silence::Fresh;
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
                Phase::Climb | Phase::Hover | Phase::Mission | Phase::Hold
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
        self.step_climb(v, &mut out);
        if self.phase == Phase::Mission {
            if let Some((_, at)) = self.agent {
                let age = now - at;
                if age > self.timing.agent_land_s {
                    out.push(Action::Event(EventKindMsg::Failsafe));
                    let why = format!("agent silent for {age:.1} s");
                    self.land(now, &why, &mut out);
                    self.agent = None;
                } else if age > self.timing.agent_hold_s && self.silence == Silence::Fresh {
                    self.silence = Silence::Holding;
                    out.push(Action::Event(EventKindMsg::Failsafe));
                    out.push(Action::Log(format!(
                        "agent silent for {age:.2} s: zero-velocity hold"
                    )));
                }
            }
        }
        if let Some(p) = self.pending.as_mut() {
            if let Progress::Failed(e) = p.tick(now, &self.timing, &mut out) {
                self.fail(e, now, &mut out);
            }
        }
        out
    }

    /// What to stream now: `None` = nothing; otherwise the setpoint (world ENU).
    pub fn stream(&self) -> Option<SetpointKindMsg> {
        let zero = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0; 3],
            yaw: YawMsg::Rate(0.0),
        };
        match (&self.phase, self.autopilot) {
            (Phase::NoLink | Phase::Idle | Phase::Land | Phase::Yielded | Phase::Failed(_), _) => {
                None
            }
            // ArduPilot: nothing until airborne (a velocity setpoint cancels the take-off).
            (
                Phase::Mode | Phase::Arm | Phase::Armed | Phase::Takeoff | Phase::Climb,
                Autopilot::Ardupilot,
            ) => None,
            (Phase::Climb, Autopilot::Px4) => Some(SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0, 0.0, self.timing.climb_speed_m_s],
                yaw: YawMsg::Rate(0.0),
            }),
            (Phase::Mission, _) => match (&self.agent, self.silence) {
                (Some((sp, _)), Silence::Fresh) => Some(*sp),
                _ => Some(zero),
            },
            _ => Some(zero),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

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
        }
    }

    /// Runs the machine at 20 Hz from `t0` to `t1`, recording (time, sends, streamed?).
    fn run(
        h: &mut Handshake,
        t0: f64,
        t1: f64,
        v: &VehicleView,
    ) -> Vec<(f64, Vec<CommandSpec>, Option<SetpointKindMsg>)> {
        let mut log = Vec::new();
        let mut t = t0;
        while t < t1 - 1e-9 {
            let a = h.step(t, v);
            log.push((t, sends(&a), h.stream()));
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
            Some(SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::Rate(0.0)
            })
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
            h.stream().is_some(),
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
            h.stream(),
            Some(SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0, 0.0, 1.0],
                yaw: YawMsg::Rate(0.0)
            })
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
        assert_eq!(h.stream(), None);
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
        assert!(h.stream().is_some());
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
            h.stream(),
            Some(SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::Rate(0.0)
            }),
            "hold ignores the agent"
        );
        h.command(4.8, CommandKindMsg::Start);
        assert_eq!(h.stream(), Some(sp));
    }

    fn in_mission() -> (Handshake, VehicleView) {
        let mut h = px4(true);
        let v = VehicleView {
            armed: true,
            custom_mode: Px4Mode::OFFBOARD.custom_mode(),
            altitude_m: Some(6.0),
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

    #[test]
    fn agent_silence_holds_then_lands() {
        let (mut h, v) = in_mission();
        // No setpoint yet: hover, no timer.
        let log = run(&mut h, 1.3, 10.0, &v);
        assert!(log.iter().all(|(_, s, _)| s.is_empty()));
        assert_eq!(*h.phase(), Phase::Mission);
        let sp = SetpointKindMsg::Velocity {
            velocity_enu_m_s: [1.0, 0.0, 0.0],
            yaw: YawMsg::FollowVelocity,
        };
        h.on_agent_setpoint(10.0, sp);
        assert_eq!(h.stream(), Some(sp));
        let a = h.step(10.45, &v);
        assert!(a.is_empty());
        assert_eq!(h.stream(), Some(sp));
        let a = h.step(10.55, &v);
        assert!(a.contains(&Action::Event(EventKindMsg::Failsafe)));
        assert_eq!(
            h.stream(),
            Some(SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::Rate(0.0)
            })
        );
        // Back within the land timeout: rejoined.
        let a = h.on_agent_setpoint(12.0, sp);
        assert!(a.contains(&Action::Event(EventKindMsg::AgentRejoined)));
        assert_eq!(h.stream(), Some(sp));
        // Silent again past 5 s: hold, then land.
        let log = run(&mut h, 12.05, 17.0, &v);
        assert!(log.iter().all(|(_, s, _)| s.is_empty()));
        let a = h.step(17.05, &v);
        assert_eq!(sends(&a), vec![CommandSpec::px4_land()]);
        assert!(a.contains(&Action::Event(EventKindMsg::Failsafe)));
        assert_eq!(*h.phase(), Phase::Land);
        assert_eq!(h.stream(), None);
        // Landed and disarmed by us: no re-run even with --arm.
        let mut d = v;
        d.armed = false;
        h.step(30.0, &d);
        assert_eq!(h.goal(), Goal::Idle);
        assert!(run(&mut h, 30.0, 33.0, &d)
            .iter()
            .all(|(_, s, st)| s.is_empty() && st.is_none()));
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
        assert_eq!(h.stream(), None);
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
        assert_eq!(h.stream(), None);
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
            h.stream(),
            Some(SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::Rate(0.0)
            }),
            "no replay of the old setpoint"
        );
        h.on_agent_setpoint(4.5, sp);
        assert_eq!(h.stream(), Some(sp));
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
        };
        h.link_up(0.0);
        let a = h.step(0.0, &v);
        assert_eq!(sends(&a), vec![CommandSpec::set_mode(4, 0)]);
        assert_eq!(h.stream(), None);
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
            h.stream(),
            None,
            "no setpoints during the ArduPilot take-off"
        );
        v.altitude_m = Some(4.8);
        h.step(5.0, &v);
        assert_eq!(*h.phase(), Phase::Mission);
        assert!(h.stream().is_some());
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
}
