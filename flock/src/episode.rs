//! Running one whole episode with a controller, optionally recording trajectories.

use crate::controllers::{Action, Controller};
use crate::env::Env;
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
    /// `samples[k][i]` = position of drone i at tick k·every_ticks (ENU, m); a drone
    /// that stopped (arrived or crashed) stays at its last position.
    pub samples: Vec<Vec<[f32; 3]>>,
    /// `flying[k][i]`: whether drone i was still flying at sample k.
    pub flying: Vec<Vec<bool>>,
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
    /// Events in order.
    pub events: Vec<Event>,
    /// Final position of every drone (ENU, m).
    pub final_positions: Vec<[f64; 3]>,
    /// The world it flew in.
    pub world: World,
    /// Recorded trajectory, if asked for.
    pub trajectory: Option<Trajectory>,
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
    let n = scenario.config.agents;
    let mut actions = vec![Action::default(); n];
    let mut traj = record_every.map(|every| Trajectory {
        every_ticks: every.max(1),
        control_dt_s: scenario.control_dt_s(),
        samples: Vec::new(),
        flying: Vec::new(),
    });
    let sample = |env: &Env, t: &mut Trajectory| {
        t.samples.push(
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
        t.flying.push(
            env.status()
                .iter()
                .map(|st| *st == crate::env::Status::Flying)
                .collect(),
        );
    };
    if let Some(t) = traj.as_mut() {
        sample(&env, t);
    }
    while !env.done() {
        controller.act(env.observations(), &mut actions);
        env.step(&actions);
        if let Some(t) = traj.as_mut() {
            if env.tick() % t.every_ticks == 0 || env.done() {
                sample(&env, t);
            }
        }
    }
    EpisodeResult {
        index,
        seed,
        metrics: env.metrics(),
        events: env.events().to_vec(),
        final_positions: env
            .states()
            .iter()
            .map(|s| [s.position_enu.x, s.position_enu.y, s.position_enu.z])
            .collect(),
        world: env.world().clone(),
        trajectory: traj,
    }
}
