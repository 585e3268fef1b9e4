#![allow(missing_docs)] // criterion macros generate undocumented items
//! Criterion benchmark of the full model step (physics sub-steps, detection,
//! sensing, observation, reward) on `obstacles-50` at N = 5, 50 and 500 drones,
//! with every drone commanded towards the goal at 0.6 v_max.
//!
//! `cargo bench -p flock --bench model_step`; throughput is reported in agent
//! control-steps (elements) per second.

use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use flock::controllers::Action;
use flock::env::Env;
use flock::scenario::Scenario;

fn model_step(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/obstacles-50.toml");
    let base = Scenario::load(&path).expect("scenario");
    let mut g = c.benchmark_group("model_step");
    for n in [5usize, 50, 500] {
        let s = base.with_agents(n).expect("agents");
        let v = 0.6 * s.config.v_max_m_s;
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &s, |b, s| {
            let mut env = Env::new(s, 1);
            let mut actions = vec![Action::default(); n];
            let mut episode = 1;
            // Warm the episode up past take-off so the swarm is spread out.
            b.iter(|| {
                if env.done() || env.flying() < n * 3 / 4 {
                    episode += 1;
                    env = Env::new(s, episode);
                }
                for (o, a) in env.observations().iter().zip(actions.iter_mut()) {
                    a.velocity_enu = o.goal_direction_enu * v;
                }
                env.step(&actions);
            });
        });
    }
    g.finish();
}

criterion_group!(benches, model_step);
criterion_main!(benches);
