//! Running one whole episode with a controller, optionally recording trajectories;
//! and the [`EpisodeResult`] every runtime (in-process eval, sim-server) reports.

use crate::controllers::{Action, Controller};
use crate::env::{Env, Status};
use crate::metrics::{EpisodeMetrics, Event};
use crate::scenario::Scenario;
use crate::world::World;

/// Positions of every drone, sampled every `every_ticks` control ticks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    /// Sampling period in control ticks.
    pub every_ticks: u64,
    /// Control step (s).
    pub control_dt_s: f64,
    /// `samples[k][i]` = position of drone i at the k-th sample (ENU, m); a drone
    /// that stopped (arrived or crashed) stays at its last position.
    pub samples: Vec<Vec<[f32; 3]>>,
    /// `flying[k][i]`: whether drone i was still flying at sample k.
    pub flying: Vec<Vec<bool>>,
}

impl Trajectory {
    /// An empty recording sampled every `every_ticks` ticks.
    pub fn new(every_ticks: u64, control_dt_s: f64) -> Self {
        Self {
            every_ticks: every_ticks.max(1),
            control_dt_s,
            ..Self::default()
        }
    }

    /// Samples `env` if its tick is on the sampling period, at the first tick and
    /// when the episode is over.
    pub fn observe(&mut self, env: &Env) {
        if env.tick() % self.every_ticks != 0 && !env.done() && !self.samples.is_empty() {
            return;
        }
        self.samples.push(
            env.states()
                .iter()
                .map(|s| {
                    [
                        s.position_enu.x as f32,
                        s.position_enu.y as f32,
                        s.position_enu.z as f32,
                    ]
                })
                .collect(),
        );
        self.flying.push(
            env.status()
                .iter()
                .map(|st| *st == Status::Flying)
                .collect(),
        );
    }
}

/// Outcome of one episode.
#[derive(Debug, Clone)]
pub struct EpisodeResult {
    /// Episode index within the run.
    pub index: usize,
    /// Episode seed.
    pub seed: u64,
    /// Metrics.
    pub metrics: EpisodeMetrics,
    /// Events in order of ticks (model events, then runtime events of the same tick).
    pub events: Vec<Event>,
    /// Final position of every drone (ENU, m).
    pub final_positions: Vec<[f64; 3]>,
    /// The world it flew in.
    pub world: World,
    /// Recorded trajectory, if asked for.
    pub trajectory: Option<Trajectory>,
}

impl EpisodeResult {
    /// The result of a finished (or stopped) episode; `runtime_events` (failsafes,
    /// rejoins) are merged with the model's events by tick.
    pub fn from_env(
        index: usize,
        env: &Env,
        trajectory: Option<Trajectory>,
        runtime_events: &[Event],
    ) -> Self {
        let mut events = env.events().to_vec();
        events.extend_from_slice(runtime_events);
        events.sort_by_key(|e| e.tick); // stable: model events first within a tick
        EpisodeResult {
            index,
            seed: env.seed(),
            metrics: env.metrics(),
            events,
            final_positions: env
                .states()
                .iter()
                .map(|s| [s.position_enu.x, s.position_enu.y, s.position_enu.z])
                .collect(),
            world: env.world().clone(),
            trajectory,
        }
    }
}

/// Runs episode `index` with seed `seed` to the end. `record_every` samples the
/// trajectory every that many ticks (None: no recording).
pub fn run(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    index: usize,
    seed: u64,
    record_every: Option<u64>,
) -> EpisodeResult {
    let mut env = Env::new(scenario, seed);
    let mut actions = vec![Action::default(); scenario.config.agents];
    let mut traj = record_every.map(|every| Trajectory::new(every, scenario.control_dt_s()));
    if let Some(t) = traj.as_mut() {
        t.observe(&env);
    }
    while !env.done() {
        controller.act(env.observations(), &mut actions);
        env.step(&actions);
        if let Some(t) = traj.as_mut() {
            t.observe(&env);
        }
    }
    EpisodeResult::from_env(index, &env, traj, &[])
}
