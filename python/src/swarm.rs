//! One swarm episode as the Python classes see it: a [`flock::env::Env`] with the
//! scenario's flat observation layout, an action frame and the episode numbering of a
//! root seed. Pure Rust (no Python types), shared by `Env` and `VecEnv`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use flock::controllers::{Action, FilterState};
use flock::env::{Env, Status};
use flock::error::ConfigError;
use flock::obs::{heading_to_world, ObsLayout};
use flock::rng::episode_seed;
use flock::scenario::Scenario;
use nalgebra::Vector3;

include!(concat!(env!("OUT_DIR"), "/scenarios.rs"));

/// Where embedded scenarios say they come from (errors name it; `base` values resolve
/// against it among the embedded scenarios).
const EMBEDDED_DIR: &str = "starling/scenarios";

/// Reads a scenario file (from disk, or from the embedded scenarios).
type Reader = dyn Fn(&Path) -> Result<String, ConfigError>;

/// How a drone's action (3 numbers) becomes its velocity setpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// Units of v_max in the drone's heading frame (forward, left, up), each
    /// component clipped to [−1, 1]: what Starling's own policies emit, and the frame
    /// the observations are written in.
    Heading,
    /// World ENU velocity (m/s), as the rule-based baselines command it.
    Enu,
}

impl Frame {
    /// `"heading"` or `"enu"`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "heading" => Ok(Frame::Heading),
            "enu" => Ok(Frame::Enu),
            other => Err(format!(
                "action_frame `{other}`: use \"heading\" (units of v_max in the drone's heading frame, the default) or \"enu\" (world velocity, m/s)"
            )),
        }
    }
}

/// The names of the embedded scenarios.
pub fn scenario_names() -> Vec<&'static str> {
    SCENARIOS.iter().map(|(n, _)| *n).collect()
}

fn embedded(path: &Path) -> Result<String, ConfigError> {
    let name = path
        .strip_prefix(EMBEDDED_DIR)
        .ok()
        .and_then(|p| p.to_str())
        .and_then(|p| p.strip_suffix(".toml"));
    name.and_then(|n| SCENARIOS.iter().find(|(s, _)| *s == n))
        .map(|(_, text)| (*text).to_owned())
        .ok_or_else(|| ConfigError::Io {
            file: path.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "not one of the embedded scenarios",
            ),
        })
}

fn from_disk(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        file: path.to_path_buf(),
        source,
    })
}

/// The scenario `spec` (an embedded scenario's name, or a path to a scenario file),
/// with `overrides` (a TOML table merged over it key by key, as an overlay file with
/// `base` would be: unknown keys and bad values are refused with their names) and
/// then `agents` drones.
pub fn resolve(
    spec: &str,
    agents: Option<usize>,
    overrides: Option<toml::Table>,
) -> Result<Scenario, String> {
    let on_disk = spec.ends_with(".toml") || spec.contains('/');
    let (path, read): (PathBuf, &Reader) = if on_disk {
        (PathBuf::from(spec), &from_disk)
    } else {
        if !SCENARIOS.iter().any(|(n, _)| *n == spec) {
            return Err(format!(
                "unknown scenario `{spec}`: one of {} or a path to a scenario .toml file",
                scenario_names().join(", ")
            ));
        }
        (
            Path::new(EMBEDDED_DIR).join(format!("{spec}.toml")),
            &embedded,
        )
    };
    let text = read(&path).map_err(|e| e.to_string())?;
    let scenario = match overrides {
        None => Scenario::parse_with_reader(&text, &path, read),
        Some(over) => {
            if over.contains_key("base") {
                return Err(
                    "overrides: `base` cannot be overridden (name the scenario instead)".into(),
                );
            }
            let file = path
                .file_name()
                .and_then(|f| f.to_str())
                .ok_or_else(|| format!("{spec}: not a file name"))?
                .to_owned();
            let mut overlay = toml::Table::new();
            overlay.insert("base".into(), toml::Value::String(file));
            overlay.extend(over);
            let overlay_text = toml::to_string(&overlay)
                .map_err(|e| format!("overrides: not expressible as TOML: {e}"))?;
            let overlay_path = path.with_file_name(format!(
                "{} (overrides)",
                path.file_name().and_then(|f| f.to_str()).unwrap_or(spec)
            ));
            Scenario::parse_with_reader(&overlay_text, &overlay_path, read)
        }
    }
    .map_err(|e| e.to_string())?;
    match agents {
        None => Ok(scenario),
        Some(n) => scenario
            .with_agents(n)
            .map_err(|e| format!("agents={n}: {e}")),
    }
}

/// Per-entry bounds of the flat observation: what the model guarantees, ±∞ where it
/// guarantees nothing (velocities, corridor offsets, neighbours' relative states,
/// which delay, noise and a drone outside the corridor leave unbounded).
pub fn observation_bounds(layout: &ObsLayout) -> (Vec<f32>, Vec<f32>) {
    let inf = f32::INFINITY;
    let pi = std::f32::consts::PI;
    let mut lo = Vec::with_capacity(layout.len());
    let mut hi = Vec::with_capacity(layout.len());
    let mut push = |l: f32, h: f32| {
        lo.push(l);
        hi.push(h);
    };
    // self: velocity (3), roll, pitch, lateral offset (2), vertical offset, segment
    // direction (2), [next segment direction (2)], [distance to the bend (1)]
    for _ in 0..3 {
        push(-inf, inf);
    }
    push(-pi, pi);
    push(-pi / 2.0, pi / 2.0);
    for _ in 0..3 {
        push(-inf, inf);
    }
    let directions = if layout.version == 2 { 2 } else { 4 };
    for _ in 0..directions {
        push(-1.0, 1.0);
    }
    if layout.version >= 4 {
        push(-1.0, 1.0); // distance to the bend, clamped
    }
    for _ in 0..layout.max_neighbours {
        for _ in 0..6 {
            push(-inf, inf);
        }
        push(0.0, inf); // distance / d_com
        push(0.0, 1.0); // mask
    }
    for _ in 0..layout.rays {
        push(0.0, 1.0);
    }
    for _ in 0..3 {
        push(-1.0, 1.0);
    }
    push(0.0, 1.0);
    debug_assert_eq!(lo.len(), layout.len());
    (lo, hi)
}

/// Status codes returned to Python.
pub fn status_code(s: Status) -> u8 {
    match s {
        Status::Flying => 0,
        Status::Arrived(_) => 1,
        Status::Crashed(_) => 2,
        Status::Landed(_) => 3,
    }
}

/// One swarm and its episode numbering.
#[derive(Debug, Clone)]
pub struct Swarm {
    /// The scenario flown.
    pub scenario: Arc<Scenario>,
    /// Its observation layout (the current version).
    pub layout: ObsLayout,
    /// How actions are read.
    pub frame: Frame,
    /// The root seed: episode k flies `episode_seed(root_seed, k)`, as `trainer eval
    /// --seed root_seed` flies its episode k.
    pub root_seed: u64,
    /// Index of the episode being flown.
    pub episode: u64,
    /// The episode.
    pub env: Env,
    actions: Vec<Action>,
    /// The scenario's safety filter (corridor guard, shield, detour) and its state,
    /// which every action passes through before the model flies it, as in `trainer
    /// eval` and Starling's training (the intervention's price goes into the reward
    /// and r_c).
    safety: Option<FilterState>,
}

impl Swarm {
    /// Episode `episode` of root seed `root_seed`.
    pub fn new(scenario: Arc<Scenario>, frame: Frame, root_seed: u64, episode: u64) -> Self {
        let layout = ObsLayout::of(&scenario);
        let env = Env::with_shared(scenario.clone(), episode_seed(root_seed, episode));
        let n = scenario.config.agents;
        let safety = FilterState::of(&scenario);
        Self {
            scenario,
            layout,
            frame,
            root_seed,
            episode,
            env,
            actions: vec![Action::default(); n],
            safety,
        }
    }

    /// Starts episode `episode` of root seed `root_seed` in place.
    pub fn restart(&mut self, root_seed: u64, episode: u64) {
        self.root_seed = root_seed;
        self.episode = episode;
        self.env = Env::with_shared(self.scenario.clone(), episode_seed(root_seed, episode));
        if let Some(f) = &mut self.safety {
            f.reset();
        }
    }

    /// Drone `i`'s intervention price at the last step.
    fn price(&self, i: usize) -> f64 {
        self.safety.as_ref().map_or(0.0, |f| f.price()[i])
    }

    /// Drone `i`'s reward of the last step: the model's, plus the price of the safety
    /// filter's intervention (0 unless `reward.shield_intervention_penalty` is set).
    pub fn reward(&self, i: usize) -> f64 {
        self.env.rewards()[i].total + self.price(i)
    }

    /// Drone `i`'s weighted reward terms of the last step (the intervention's price
    /// inside r_c and the total, as [`Swarm::reward`]).
    pub fn reward_terms(&self, i: usize) -> [f64; 7] {
        let mut t = self.env.rewards()[i].as_array();
        let p = self.price(i);
        t[1] += p;
        t[6] += p;
        t
    }

    /// The velocity setpoints the model flew at the last step (after the filter).
    pub fn flown(&self) -> &[Action] {
        match &self.safety {
            Some(f) => f.flown(),
            None => &self.actions,
        }
    }

    /// Drones in the swarm.
    pub fn agents(&self) -> usize {
        self.scenario.config.agents
    }

    /// Writes every drone's flat observation into `out` (agents × layout length);
    /// drones that no longer fly get zeros.
    pub fn write_observations(&self, out: &mut [f32]) {
        let d = self.layout.len();
        for (o, row) in self.env.observations().iter().zip(out.chunks_exact_mut(d)) {
            if o.active {
                self.layout.write(o, row);
            } else {
                row.fill(0.0);
            }
        }
    }

    /// The velocity setpoint of drone `i` for action `a` in this swarm's frame. An
    /// action with a non-finite component gives a non-finite setpoint, which the model
    /// flies as a hover (in both frames: ±∞ is not clipped to ±1).
    pub fn velocity_of(&self, i: usize, a: [f64; 3]) -> Vector3<f64> {
        if !a.iter().all(|x| x.is_finite()) {
            return Vector3::repeat(f64::NAN);
        }
        match self.frame {
            Frame::Enu => Vector3::new(a[0], a[1], a[2]),
            Frame::Heading => {
                let v = self.scenario.config.v_max_m_s;
                let c = |x: f64| x.clamp(-1.0, 1.0) * v;
                let yaw = self.env.observations()[i].yaw_rad;
                heading_to_world(yaw, &Vector3::new(c(a[0]), c(a[1]), c(a[2])))
            }
        }
    }

    /// Steps one control tick with `actions` (agents × 3, this swarm's frame; rows of
    /// drones that no longer fly are ignored).
    pub fn step(&mut self, actions: &[f64]) {
        debug_assert_eq!(actions.len(), 3 * self.agents());
        for (i, a) in actions.chunks_exact(3).enumerate() {
            let v = if self.env.status()[i] == Status::Flying {
                self.velocity_of(i, [a[0], a[1], a[2]])
            } else {
                Vector3::zeros()
            };
            self.actions[i] = Action { velocity_enu: v };
        }
        match &mut self.safety {
            None => self.env.step(&self.actions),
            Some(f) => {
                let flown = f.apply(&self.env, &self.actions);
                self.env.step(flown);
            }
        }
    }
}
