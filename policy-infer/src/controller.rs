//! [`PolicyController`]: a trained checkpoint behind the same
//! [`flock::controllers::Controller`] trait as the rule-based baselines.
//!
//! Deterministic: each drone flies the action mean — a velocity in its heading
//! frame (forward, left, up; see `flock::obs`) — clipped to [−1, 1] per component,
//! scaled by the checkpoint's v_max and turned into world ENU, low-pass filtered with the
//! checkpoint's `action_smoothing` α (setpoint = α · previous + (1 − α) · new,
//! starting from zero); a decision is held for the checkpoint's `action_repeat`
//! control ticks (as in training), counted per drone from its first call. Inference runs
//! on plain numbers ([`ActorWeights::mean`], in a fixed order: bit-reproducible on every
//! x86-64 CPU), a few µs per decision on one core with no thread pool and no candle.
//! With the scenario's corridor guard (`[corridor] guard_margin_m`) or shield
//! (`[shield]`) the held setpoint passes through [`SafetyFilter`]
//! every tick, as a baseline's does.

use std::path::Path;

use flock::controllers::{Action, Controller, SafetyFilter, ShieldMemory};
use flock::obs::{ObsLayout, Observation};
use flock::scenario::Scenario;
use nalgebra::Vector3;

use crate::actor::ActorWeights;
use crate::checkpoint::ActorCheckpoint;
use crate::error::Result;
use crate::norm::RunningMeanStd;

/// A learned policy as a controller.
#[derive(Debug, Clone)]
pub struct PolicyController {
    name: String,
    layout: ObsLayout,
    actor: ActorWeights,
    obs_norm: RunningMeanStd,
    v_max_m_s: f64,
    repeat: u32,
    smoothing: f64,
    /// The scenario's safety filter (corridor guard, shield), applied to every
    /// tick's setpoint.
    safety: Option<SafetyFilter>,
    /// Each drone's shield memory (this controller flies one episode).
    memory: Vec<ShieldMemory>,
    /// Per drone id: ticks left on the held decision, and the decision.
    held: Vec<(u32, Action)>,
    raw: Vec<f32>,
    norm: Vec<f32>,
    scratch: [Vec<f32>; 2],
}

impl PolicyController {
    /// Loads the checkpoint at `path` (a folder, `.json` or `.safetensors`) for
    /// `scenario`, checking the layout version and the observation length.
    pub fn load(path: &Path, scenario: &Scenario) -> Result<Self> {
        let ck = ActorCheckpoint::load(path)?;
        ck.check_scenario(path, scenario)?;
        Self::from_checkpoint(&ck, scenario, format!("policy:{}", path.display()))
    }

    /// A controller from a checkpoint in memory (the caller checked the scenario;
    /// `policy::Checkpoint::actor_checkpoint` gives one from a training checkpoint). It
    /// writes observations in the layout version the checkpoint was trained with.
    pub fn from_checkpoint(
        ck: &ActorCheckpoint,
        scenario: &Scenario,
        name: String,
    ) -> Result<Self> {
        let layout = crate::checkpoint::layout_of(
            Path::new(name.strip_prefix("policy:").unwrap_or(&name)),
            ck.meta.obs_layout_version,
            scenario,
        )?;
        Ok(Self {
            name,
            layout,
            actor: ck.actor.clone(),
            obs_norm: ck.obs_norm.clone(),
            v_max_m_s: ck.meta.v_max_m_s,
            repeat: ck.meta.action_repeat.max(1),
            smoothing: ck.meta.action_smoothing.clamp(0.0, 0.99),
            safety: SafetyFilter::of(scenario),
            memory: Vec::new(),
            held: Vec::new(),
            raw: vec![0.0; layout.len()],
            norm: vec![0.0; layout.len()],
            scratch: [Vec::new(), Vec::new()],
        })
    }

    /// The deterministic action of one observation (no holding).
    pub fn decide(&mut self, o: &Observation) -> Action {
        self.layout.write(o, &mut self.raw);
        self.obs_norm.normalize(&self.raw, &mut self.norm);
        let mut mu = [0.0f32; 3];
        self.actor.mean(&self.norm, &mut self.scratch, &mut mu);
        Action {
            velocity_enu: action_to_velocity(&mu, self.v_max_m_s, o.yaw_rad),
        }
    }
}

/// Turns a network action (units of v_max, in the heading frame of yaw `yaw_rad`:
/// forward, left, up) into a world ENU velocity setpoint: each component clipped
/// to [−1, 1], scaled by v_max, then rotated (the environment clips the norm to
/// v_max).
pub fn action_to_velocity(a: &[f32], v_max_m_s: f64, yaw_rad: f64) -> Vector3<f64> {
    let c = |x: f32| f64::from(x.clamp(-1.0, 1.0)) * v_max_m_s;
    flock::obs::heading_to_world(yaw_rad, &Vector3::new(c(a[0]), c(a[1]), c(a[2])))
}

/// The smoothed setpoint α · `prev` + (1 − α) · `new`.
pub fn smooth(prev: &Vector3<f64>, new: &Vector3<f64>, alpha: f64) -> Vector3<f64> {
    prev * alpha + new * (1.0 - alpha)
}

impl Controller for PolicyController {
    fn name(&self) -> &str {
        &self.name
    }

    fn act(&mut self, obs: &[Observation], actions: &mut [Action]) {
        for (o, a) in obs.iter().zip(actions.iter_mut()) {
            if !o.active {
                continue;
            }
            if self.held.len() <= o.id {
                self.held.resize(o.id + 1, (0, Action::default()));
            }
            if self.held[o.id].0 == 0 {
                let d = self.decide(o);
                let prev = self.held[o.id].1.velocity_enu;
                let v = smooth(&prev, &d.velocity_enu, self.smoothing);
                self.held[o.id] = (self.repeat, Action { velocity_enu: v });
            }
            self.held[o.id].0 -= 1;
            *a = self.held[o.id].1;
            if let Some(g) = &self.safety {
                if self.memory.len() <= o.id {
                    self.memory.resize(o.id + 1, ShieldMemory::default());
                }
                a.velocity_enu = g.apply_remembering(o, &mut self.memory[o.id], a.velocity_enu);
            }
        }
    }
}

/// A controller by name: a rule-based baseline (one of `flock::controllers::NAMES`)
/// or `policy:PATH`, a checkpoint (folder, `.json` or `.safetensors`) checked
/// against `scenario`. Errors name what was wrong (unknown name, unreadable or
/// mismatched checkpoint).
pub fn by_name(
    name: &str,
    scenario: &Scenario,
) -> std::result::Result<Box<dyn Controller>, Box<dyn std::error::Error + Send + Sync>> {
    match name.strip_prefix("policy:") {
        Some(path) => Ok(Box::new(PolicyController::load(Path::new(path), scenario)?)),
        None => Ok(flock::controllers::by_name(name, scenario)?),
    }
}

/// Whether `name` names a controller [`by_name`] can build (the checkpoint of a
/// `policy:PATH` is only read by `by_name`).
pub fn is_known(name: &str) -> bool {
    name.starts_with("policy:") || flock::controllers::NAMES.contains(&name)
}
