//! MAVLink commands of the flight sequence and their ACK-checked retries: what to send
//! ([`CommandSpec`]) and how one command waits for its COMMAND_ACK ([`Pending`]). Pure:
//! time is an argument.

use mav::mavlink::dialects::common::{MavCmd, MavResult};

use super::{Action, Timing};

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

/// A command waiting for its ACK.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Pending {
    pub(super) spec: CommandSpec,
    attempts: u32,
    next_send_at: f64,
    last_result: Option<MavResult>,
}

pub(super) enum Progress {
    Waiting,
    Accepted,
    Failed(String),
}

impl Pending {
    pub(super) fn new(spec: CommandSpec, now: f64) -> Pending {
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
    pub(super) fn tick(&mut self, now: f64, t: &Timing, out: &mut Vec<Action>) -> Progress {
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

    pub(super) fn ack(&mut self, now: f64, result: MavResult, t: &Timing) -> Progress {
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
