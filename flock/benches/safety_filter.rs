#![allow(missing_docs)] // criterion macros generate undocumented items
//! Criterion benchmark of the safety filter alone (corridor guard, obstacle shield with
//! its memory, corner detour, drift estimate) on `corridor-true-50` at 50 drones.
//!
//! Vásárhelyi, filtered, flies the first 400 ticks of an episode (past take-off, into
//! the obstacles); the next 100 ticks' observations and Vásárhelyi's unfiltered
//! actions are recorded. One iteration filters those 100 ticks in order from the
//! memory the drones had at tick 400.
//!
//! `cargo bench -p flock --bench safety_filter`; throughput is reported in drone-ticks
//! (elements) per second.

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use flock::controllers::{unfiltered_by_name, Action, SafetyFilter, ShieldMemory};
use flock::env::Env;
use flock::obs::Observation;
use flock::scenario::Scenario;

const WARM_TICKS: usize = 400;
const TICKS: usize = 100;

fn safety_filter(c: &mut Criterion) {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/corridor-true-50.toml");
    let s = Scenario::load(&path).expect("scenario");
    let n = s.config.agents;
    let filter = SafetyFilter::of(&s).expect("corridor-true-50 has a safety filter");
    let mut inner = unfiltered_by_name("vasarhelyi", &s).expect("vasarhelyi");
    let mut env = Env::new(&s, 1);
    let mut mems: Vec<ShieldMemory> = Vec::new();
    let mut actions = vec![Action::default(); n];
    let mut recorded: Vec<(Vec<Observation>, Vec<Action>)> = Vec::with_capacity(TICKS);
    let mut start = Vec::new();
    for tick in 0..WARM_TICKS + TICKS {
        assert!(!env.done(), "the episode ended at tick {tick}");
        inner.act(env.observations(), &mut actions);
        if tick == WARM_TICKS {
            start = mems.clone();
        }
        if tick >= WARM_TICKS {
            recorded.push((env.observations().to_vec(), actions.clone()));
        }
        filter.apply_all(env.observations(), &mut mems, &mut actions);
        env.step(&actions);
    }
    let drone_ticks: usize = recorded
        .iter()
        .map(|(o, _)| o.iter().filter(|o| o.active).count())
        .sum();
    let mut g = c.benchmark_group("safety_filter");
    g.throughput(Throughput::Elements(drone_ticks as u64));
    g.bench_function("corridor-true-50", |b| {
        b.iter(|| {
            let mut mems = start.clone();
            for (obs, asked) in &recorded {
                let mut a = asked.clone();
                filter.apply_all(obs, &mut mems, &mut a);
                std::hint::black_box(&a);
            }
        });
    });
    g.finish();
}

criterion_group!(benches, safety_filter);
criterion_main!(benches);
