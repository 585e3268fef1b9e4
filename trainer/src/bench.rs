//! `trainer bench`: single-threaded model throughput and, with `--policy`, one
//! agent's decision time (observation from the heard states + forward pass).

use std::time::Instant;

use flock::control::{CascadeController, Setpoint, YawCommand};
use flock::controllers::{Action, Controller};
use flock::dynamics::{self, QuadState};
use flock::env::{Env, Status};
use flock::neighbours::{HeardObserver, KnownState};
use flock::rng::episode_seed;
use flock::scenario::Scenario;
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
    let decision = match &a.policy {
        Some(p) => Some(decision_time(&scenario, p, a.steps)?),
        None => None,
    };
    let mut out = serde_json::json!({
        "agent_steps_per_s": agent_steps_per_s,
        "physics_steps_per_s": physics_steps_per_s,
        "agents": n,
        "scenario": scenario.config.name,
        "control_steps": a.steps,
        "physics_hz": scenario.config.physics_hz,
        "control_hz": scenario.config.control_hz,
        "episodes_restarted": episodes,
    });
    if let Some(d) = &decision {
        out["agent_observation_us"] = d.observation_us.into();
        out["agent_policy_us"] = d.policy_us.into();
        out["agent_decision_us"] = (d.observation_us + d.policy_us).into();
        out["agent_decisions"] = d.decisions.into();
    }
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
        if let Some(d) = &decision {
            println!(
                "  agent decision ({} decisions): observation {:.2} µs + policy {:.2} µs = {:.2} µs",
                d.decisions,
                d.observation_us,
                d.policy_us,
                d.observation_us + d.policy_us
            );
        }
    }
    Ok(())
}

/// Mean time of one agent decision, split into its two parts.
struct DecisionTime {
    observation_us: f64,
    policy_us: f64,
    decisions: u64,
}

/// Times what one agent does per tick for each flying drone while the policy at
/// `path` flies `scenario` for `steps` ticks: turn the heard states into model states,
/// build the observation ([`HeardObserver`], as `agent` does; every drone's state is
/// heard, the scan is the environment's rays), and run the forward pass
/// (`PolicyController::decide`). The flight itself is the controller's (held and
/// smoothed decisions, untimed).
fn decision_time(
    scenario: &Scenario,
    path: &std::path::Path,
    steps: u64,
) -> anyhow::Result<DecisionTime> {
    let n = scenario.config.agents;
    let mut decider = policy::PolicyController::load(path, scenario)
        .map_err(|e| anyhow::anyhow!("--policy {}: {e}", path.display()))?;
    let mut pilot = decider.clone();
    let mut episodes = 0u64;
    let mut env = Env::new(scenario, episode_seed(0, episodes));
    let mut observers: Vec<HeardObserver> = (0..n)
        .map(|i| HeardObserver::new(i, scenario, env.seed()))
        .collect();
    let mut actions = vec![Action::default(); n];
    let (mut t_obs, mut t_pol, mut decisions) = (0.0f64, 0.0f64, 0u64);
    let mut sink = Vector3::zeros();
    for _ in 0..steps {
        if env.done() {
            episodes += 1;
            env = Env::new(scenario, episode_seed(0, episodes));
            observers = (0..n)
                .map(|i| HeardObserver::new(i, scenario, env.seed()))
                .collect();
            pilot = decider.clone();
        }
        for (i, o_env) in env.observations().iter().enumerate() {
            if !o_env.active {
                continue;
            }
            let t = Instant::now();
            let heard: Vec<KnownState> = env
                .states()
                .iter()
                .zip(env.status())
                .enumerate()
                .map(|(j, (s, st))| KnownState {
                    id: j,
                    position_enu: s.position_enu,
                    velocity_enu: s.velocity_enu,
                    flying: *st == Status::Flying,
                })
                .collect();
            let own = env.states()[i];
            let o = observers[i].observe(env.tick(), &own, &heard, Some(&o_env.rays_m));
            let t1 = Instant::now();
            sink += decider.decide(&o).velocity_enu;
            t_pol += t1.elapsed().as_secs_f64();
            t_obs += (t1 - t).as_secs_f64();
            decisions += 1;
        }
        pilot.act(env.observations(), &mut actions);
        env.step(&actions);
    }
    std::hint::black_box(sink);
    let per = |t: f64| t * 1e6 / decisions.max(1) as f64;
    Ok(DecisionTime {
        observation_us: per(t_obs),
        policy_us: per(t_pol),
        decisions,
    })
}
