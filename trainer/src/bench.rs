//! `trainer bench`: single-threaded model throughput.

use std::time::Instant;

use flock::control::{CascadeController, Setpoint, YawCommand};
use flock::controllers::Action;
use flock::dynamics::{self, QuadState};
use flock::env::Env;
use flock::rng::episode_seed;
use nalgebra::Vector3;

use crate::BenchArgs;

/// Runs the benchmark.
pub fn run(a: &BenchArgs) -> anyhow::Result<()> {
    let scenario = crate::eval::load_scenario(&a.scenario, a.agents)?;
    let n = scenario.config.agents;
    // 1. Full model step: physics sub-steps + detection + sensing + observation + reward,
    //    with a fixed cruise action (no controller cost). The episode is restarted when done.
    let mut actions = vec![
        Action {
            velocity_enu: Vector3::new(scenario.config.v_max_m_s * 0.5, 0.0, 0.0)
        };
        n
    ];
    let mut env = Env::new(&scenario, episode_seed(0, 0));
    let mut agent_steps = 0u64;
    let mut episodes = 0u64;
    let t0 = Instant::now();
    let mut elapsed_env = 0.0;
    for _ in 0..a.steps {
        if env.done() {
            episodes += 1;
            env = Env::new(&scenario, episode_seed(0, episodes));
        }
        let t = Instant::now();
        let flying = env.flying() as u64;
        // deterministic cruise with goal direction from the observations
        for (o, act) in env.observations().iter().zip(actions.iter_mut()) {
            act.velocity_enu = o.goal_direction_enu * (scenario.config.v_max_m_s * 0.6);
        }
        env.step(&actions);
        elapsed_env += t.elapsed().as_secs_f64();
        agent_steps += flying;
    }
    let _ = t0;
    let agent_steps_per_s = agent_steps as f64 / elapsed_env;
    // 2. Physics alone: rotor-level dynamics + inner control loop.
    let af = &scenario.airframe;
    let dt = scenario.physics_dt_s();
    let mut states: Vec<QuadState> = (0..n)
        .map(|i| QuadState::hover(Vector3::new(i as f64 * 3.0, 0.0, 5.0), 0.0, af))
        .collect();
    let mut ctrls = vec![CascadeController::new(); n];
    let sp = Setpoint::Velocity {
        velocity_enu: Vector3::new(1.0, 0.5, 0.0),
        yaw: YawCommand::Angle(0.3),
    };
    let phys_steps = (a.steps * scenario.substeps() as u64).max(1000);
    let t = Instant::now();
    for _ in 0..phys_steps {
        for (s, c) in states.iter_mut().zip(ctrls.iter_mut()) {
            let cmd = c.update(af, s, &sp, dt);
            dynamics::step(af, s, &cmd, dt);
        }
    }
    let el = t.elapsed().as_secs_f64();
    std::hint::black_box(&states);
    let physics_steps_per_s = (phys_steps * n as u64) as f64 / el;
    let out = serde_json::json!({
        "agent_steps_per_s": agent_steps_per_s,
        "physics_steps_per_s": physics_steps_per_s,
        "agents": n,
        "scenario": scenario.config.name,
        "control_steps": a.steps,
        "physics_hz": scenario.config.physics_hz,
        "control_hz": scenario.config.control_hz,
        "episodes_restarted": episodes,
    });
    if a.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        println!(
            "scenario {} with {} drones, one thread:",
            scenario.config.name, n
        );
        println!("  model step (physics x{} + sensing + observation + reward): {:.0} agent control-steps/s", scenario.substeps(), agent_steps_per_s);
        println!(
            "  physics alone (dynamics + inner control loop): {:.0} drone physics steps/s",
            physics_steps_per_s
        );
    }
    Ok(())
}
