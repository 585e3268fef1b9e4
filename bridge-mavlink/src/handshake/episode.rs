//! The episode sequence of a world server's missions (start pose, transit, ready, the
//! agent from the first running clock, the hold at the end) and what the bridge streams.
//! Pure, like the rest of the machine: time is an argument.

use wire::{ClockPhase, SetpointKindMsg, YawMsg};

use super::{Action, Autopilot, Goal, Handshake, Phase, Silence, Timing, VehicleView};

/// The start pose of an announced episode and this vehicle's progress with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct MissionStart {
    pub(super) episode: u32,
    pub(super) start_enu_m: [f64; 3],
    /// The episode's first running clock has been seen.
    pub(super) started: bool,
}

/// What to stream to the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stream {
    /// A velocity or attitude setpoint, world ENU (the agent's, or the bridge's own).
    Setpoint(SetpointKindMsg),
    /// Hold this world ENU position (swarm frame), m, with this heading (ENU, rad) when
    /// known: a position-only SET_POSITION_TARGET_LOCAL_NED.
    Position {
        /// The position to hold, m.
        position_enu_m: [f64; 3],
        /// The heading to hold, rad.
        yaw_enu_rad: Option<f64>,
    },
}

impl Handshake {
    /// Airborne with goal [`Goal::Mission`]: to the start pose of the announced episode, or
    /// (no world server announcing episodes) straight to the agent's setpoints.
    pub(super) fn begin_flight(&mut self, now: f64, out: &mut Vec<Action>) {
        match self.mission {
            Some(m) if !m.started => {
                out.push(Action::Log(format!(
                    "episode {}: flying to the start pose ({:.2}, {:.2}, {:.2})",
                    m.episode, m.start_enu_m[0], m.start_enu_m[1], m.start_enu_m[2]
                )));
                self.phase = Phase::Goto {
                    start_enu_m: m.start_enu_m,
                };
            }
            Some(m) => {
                out.push(Action::Log(format!(
                    "episode {} is already running without this vehicle: holding until the next mission",
                    m.episode
                )));
                self.phase = Phase::Hold;
                self.hold_at = None;
            }
            None => {
                out.push(Action::Log(
                    "started: forwarding the agent's setpoints".into(),
                ));
                self.enter_mission(now);
            }
        }
    }

    pub(super) fn enter_mission(&mut self, now: f64) {
        self.phase = Phase::Mission;
        self.silence = Silence::Fresh;
        self.mission_since = now;
        self.hold_at = None;
    }

    /// The world server announced an episode (its mission): this vehicle's start pose,
    /// world ENU. A vehicle flying (or holding) with goal [`Goal::Mission`] flies there;
    /// one still on its way up goes there once airborne. The same episode again is ignored.
    pub fn on_mission(&mut self, now: f64, episode: u32, start_enu_m: [f64; 3]) -> Vec<Action> {
        let mut out = Vec::new();
        if self.mission.is_some_and(|m| m.episode == episode) {
            return out;
        }
        self.mission = Some(MissionStart {
            episode,
            start_enu_m,
            started: false,
        });
        if self.goal >= Goal::Mission
            && matches!(
                self.phase,
                Phase::Mission
                    | Phase::Hold
                    | Phase::Hover
                    | Phase::Goto { .. }
                    | Phase::AtStart { .. }
            )
        {
            self.agent = None;
            self.begin_flight(now, &mut out);
        }
        out
    }

    /// The world server's clock. The first running clock of the announced episode hands a
    /// vehicle waiting at its start pose to the agent (one not there yet sits the episode
    /// out, holding); the episode's end holds a vehicle still flying the agent's setpoints.
    pub fn on_clock(
        &mut self,
        now: f64,
        episode: u32,
        phase: ClockPhase,
        v: &VehicleView,
    ) -> Vec<Action> {
        let mut out = Vec::new();
        let Some(m) = self.mission.as_mut().filter(|m| m.episode == episode) else {
            return out;
        };
        match phase {
            ClockPhase::Running if !m.started => {
                m.started = true;
                // At its start pose: holding it already, or arriving there now, or a vehicle
                // that starts on its start pose and is still finishing its sequence.
                let start = m.start_enu_m;
                let there = matches!(
                    self.phase,
                    Phase::Mode | Phase::Climb | Phase::Hover | Phase::Goto { .. }
                ) && self.at_start(v, &start);
                match self.phase {
                    _ if there => {
                        self.agent = None;
                        self.enter_mission(now);
                        out.push(Action::Log(format!(
                            "episode {episode} started: forwarding the agent's setpoints"
                        )));
                    }
                    Phase::AtStart { .. } => {
                        self.agent = None;
                        self.enter_mission(now);
                        out.push(Action::Log(format!(
                            "episode {episode} started: forwarding the agent's setpoints"
                        )));
                    }
                    Phase::Goto { .. } => {
                        self.phase = Phase::Hold;
                        self.hold_at = None;
                        out.push(Action::Log(format!(
                            "episode {episode} started before this vehicle reached its start pose: \
                             holding, out of this episode"
                        )));
                    }
                    _ => {}
                }
            }
            ClockPhase::EpisodeEnd if self.phase == Phase::Mission => {
                self.phase = Phase::Hold;
                self.hold_at = None;
                out.push(Action::Log(format!(
                    "episode {episode} ended: holding position"
                )));
            }
            _ => {}
        }
        out
    }

    pub(super) fn at_start(&self, v: &VehicleView, start: &[f64; 3]) -> bool {
        let (Some(p), Some(vel)) = (v.position_enu_m, v.velocity_enu_m_s) else {
            return false;
        };
        let d = ((p[0] - start[0]).powi(2) + (p[1] - start[1]).powi(2) + (p[2] - start[2]).powi(2))
            .sqrt();
        let s = (vel[0].powi(2) + vel[1].powi(2) + vel[2].powi(2)).sqrt();
        d <= self.timing.start_tolerance_m && s <= self.timing.start_max_speed_m_s
    }

    /// Starts a hold at the current position (kept until the phase changes).
    pub(super) fn capture_hold(&mut self, v: &VehicleView) {
        if self.hold_at.is_none() {
            if let Some(p) = v.position_enu_m {
                self.hold_at = Some((p, v.yaw_enu_rad));
            }
        }
    }

    /// What to stream now: `None` = nothing; otherwise a setpoint or a position to hold
    /// (world ENU). Every hold (hover, operator hold, the start pose, the end of an episode,
    /// a silent agent) is a position hold at the point where it began; only while that
    /// point is not yet known (no position received) is it a zero velocity.
    pub fn stream(&self, v: &VehicleView) -> Option<Stream> {
        let zero = Stream::Setpoint(SetpointKindMsg::Velocity {
            velocity_enu_m_s: [0.0; 3],
            yaw: YawMsg::Rate(0.0),
        });
        let held = match self.hold_at {
            Some((p, yaw)) => Stream::Position {
                position_enu_m: p,
                yaw_enu_rad: yaw,
            },
            None => zero,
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
            (Phase::Climb, Autopilot::Px4) => Some(Stream::Setpoint(SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0, 0.0, self.timing.climb_speed_m_s],
                yaw: YawMsg::Rate(0.0),
            })),
            (Phase::Mission, _) => match (&self.agent, self.silence) {
                (Some((sp, _)), Silence::Fresh) => Some(Stream::Setpoint(*sp)),
                _ => Some(held),
            },
            (Phase::Goto { start_enu_m }, _) => Some(match v.position_enu_m {
                Some(p) => Stream::Setpoint(SetpointKindMsg::Velocity {
                    velocity_enu_m_s: transit_velocity(p, *start_enu_m, &self.timing),
                    yaw: YawMsg::Rate(0.0),
                }),
                None => zero,
            }),
            (Phase::AtStart { .. } | Phase::Hover | Phase::Hold, _) => Some(held),
            _ => Some(zero),
        }
    }
}

/// The transit's velocity command: k · (start − position), its norm capped at the transit
/// speed, world ENU, m/s.
pub fn transit_velocity(position: [f64; 3], start: [f64; 3], t: &Timing) -> [f64; 3] {
    let mut v = [0.0; 3];
    for (k, c) in v.iter_mut().enumerate() {
        *c = t.transit_gain_per_s * (start[k] - position[k]);
    }
    let s = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if s > t.transit_speed_m_s {
        for c in &mut v {
            *c *= t.transit_speed_m_s / s;
        }
    }
    v
}
