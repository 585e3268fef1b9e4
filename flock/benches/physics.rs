//! Physics throughput: 50 drones × one physics step (cascaded controller + rotor dynamics)
//! at 500 Hz, for each airframe preset. Criterion reports time per element = per
//! drone-step (target ≤ 100 ns on one core).

// criterion_group! generates undocumented items.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use flock::airframe::Airframe;
use flock::control::{CascadeController, Setpoint, YawCommand};
use flock::dynamics::{step, QuadState};
use nalgebra::Vector3;

const N_DRONES: usize = 50;
const DT_S: f64 = 0.002;

fn physics(c: &mut Criterion) {
    let mut group = c.benchmark_group("physics_step_50_drones");
    group.throughput(Throughput::Elements(N_DRONES as u64));
    for name in Airframe::PRESETS {
        let Some(af) = Airframe::preset(name) else {
            panic!("preset {name} missing");
        };
        let mut states: Vec<QuadState> = (0..N_DRONES)
            .map(|i| {
                QuadState::hover(
                    Vector3::new(i as f64, 0.5 * i as f64, 10.0),
                    0.1 * i as f64,
                    &af,
                )
            })
            .collect();
        let mut ctrls = vec![CascadeController::new(); N_DRONES];
        let setpoints: Vec<Setpoint> = (0..N_DRONES)
            .map(|i| {
                let a = i as f64 * 0.7;
                Setpoint::Velocity {
                    velocity_enu: Vector3::new(a.cos(), a.sin(), 0.2 * (a * 0.3).sin()),
                    yaw: if i % 2 == 0 {
                        YawCommand::Angle(0.2 * a)
                    } else {
                        YawCommand::Rate(0.3)
                    },
                }
            })
            .collect();
        // Warm up into a manoeuvring (not trivially hovering) state.
        for _ in 0..500 {
            for ((s, c), sp) in states.iter_mut().zip(ctrls.iter_mut()).zip(&setpoints) {
                let w = c.update(&af, s, sp, DT_S);
                step(&af, s, &w, DT_S);
            }
        }
        group.bench_function(name, |b| {
            b.iter(|| {
                for ((s, c), sp) in states.iter_mut().zip(ctrls.iter_mut()).zip(&setpoints) {
                    let w = c.update(black_box(&af), s, black_box(sp), DT_S);
                    black_box(step(&af, s, &w, DT_S));
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, physics);
criterion_main!(benches);
