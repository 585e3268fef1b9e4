//! A swarm on external vehicles, end to end with real processes on 127.0.0.1, exactly as a
//! flight on PX4 SITL runs (`scripts/px4-sitl-swarm.sh`):
//!
//! - `sim-server --vehicles sitl` plays N PX4 SITL instances: PX4-style MAVLink vehicles
//!   standing on the ground at scattered spawn points (each with its local origin there),
//!   physics only, no world; it writes their true states to `truth.csv`;
//! - `sim-server --vehicles external`, another process, is the world: it serves the
//!   mission, clock and scans of the virtual obstacles from the states the bridges publish,
//!   detects the events and writes the metrics;
//! - one `bridge-mavlink --arm --origin-enu <spawn>` and one `agent` per vehicle.
//!
//! Each bridge takes off, flies to its start pose from the mission, holds there and reports
//! ready; the episode starts on the world server's clock. The checks compare the world
//! server's measurements with the vehicle simulator's own ground truth: the same arrivals
//! per episode exactly, the same minimum separation within 5 cm.

use std::collections::BTreeSet;
use std::process::Command;
use std::sync::Mutex;
use std::time::Duration;

use starling_tests::{bin, csv_rows as csv, fresh_dir, Proc};

const N: usize = 5;
/// The rule-based flights' scenario.
const OBSTACLES_5: &str = "configs/scenarios/obstacles-5.toml";
/// The shipped policy's: the corridor-true task, as the README's main job flies it
/// (obstacles outside the corridor too, and the same filter as every controller: the
/// corridor guard, the shield, the corner detour, the drift estimate). The shield is
/// what makes a hit or not more than a matter of scheduling: without it the old
/// obstacles-5 policy's closest passes, 0.38 m of clearance in the model, shrank to 0.11 m
/// through bridges and PX4-style vehicles (`min_obstacle_clearance_m`, seed 6).
const CORRIDOR_TRUE_5: &str = "configs/scenarios/corridor-true-5.toml";
/// The shipped policy (seed 0 of `policies/flock-mappo-corridor-route/seeds/`).
const SHIPPED: &str = "policy:policies/flock-mappo-corridor-route";

/// One flight at a time: each is 12 real-time processes, and two at once on a 2-core
/// machine measure the machine's load, not the flight stack.
static ONE_FLIGHT: Mutex<()> = Mutex::new(());

/// Episodes of the two full flights: with two, the way from one episode to the next
/// (each bridge flies from where its drone ended to its next start pose, holds and
/// reports ready) is flown once per flight; a third would add a minute of real time per
/// flight and no code path of its own.
const FULL_EPISODES: usize = 2;

const GOAL: [f64; 3] = [80.0, 0.0, 6.0];
const GOAL_RADIUS_M: f64 = 4.0;
const D_COM_M: f64 = 8.0;

/// Scattered spawn points on the ground behind the start lattice (not on it), ≥ 3 m apart.
fn spawns() -> Vec<[f64; 3]> {
    vec![
        [-12.6, 5.3, 0.0],
        [-5.1, -6.8, 0.0],
        [-9.4, 0.7, 0.0],
        [-13.8, -3.9, 0.0],
        [-4.7, 3.2, 0.0],
    ]
}

struct Flight {
    json: serde_json::Value,
    out: std::path::PathBuf,
    world_log: String,
}

/// One run: vehicles, world, bridges, agents; `cut` = (drone, seconds after the first
/// episode started) whose bridge is killed then (its vehicle's link drops).
fn fly(
    name: &str,
    scenario: &str,
    controller: &str,
    episodes: usize,
    seed: u64,
    cut: Option<(usize, f64)>,
) -> Flight {
    let _one = ONE_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("external-vehicles", name);
    let (sim_bin, agent_bin, bridge_bin) = (
        bin("sim-server", "sim-server"),
        bin("agent", "agent"),
        bin("bridge-mavlink", "bridge-mavlink"),
    );
    let swarm = format!("ext-{name}");
    let ep = format!("tcp/127.0.0.1:{}", wire::free_tcp_port());
    let base = wire::free_udp_ports(N as u16);
    let out = dir.join("out");
    std::fs::create_dir_all(&out).expect("out dir");

    let mut vehicles = Command::new(&sim_bin);
    vehicles
        .args(["--vehicles", "sitl", "--scenario", scenario])
        .args(["--mavlink-base-port", &base.to_string()])
        .arg("--truth")
        .arg(out.join("truth.csv"));
    for s in spawns() {
        vehicles.arg(format!("--spawn-enu={},{},{}", s[0], s[1], s[2]));
    }
    let mut vehicles = Proc::start(vehicles, &dir, "vehicles");

    let mut world = Command::new(&sim_bin);
    world
        .args([
            "--vehicles",
            "external",
            "--scenario",
            scenario,
            "--swarm",
            &swarm,
        ])
        .args(["--mode", "router", "--listen", &ep])
        .args([
            "--episodes",
            &episodes.to_string(),
            "--seed",
            &seed.to_string(),
        ])
        .args([
            "--controller",
            controller,
            "--json",
            "--ready-timeout-s",
            "120",
        ])
        .arg("--out")
        .arg(&out)
        .arg("--record")
        .arg(out.join("flight.mcap"));
    let mut world = Proc::start(world, &dir, "world");
    let mut bridges: Vec<Proc> = spawns()
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut c = Command::new(&bridge_bin);
            c.args(["--uav", &i.to_string(), "--swarm", &swarm])
                .args(["--mavlink", &format!("udpin:127.0.0.1:{}", base + i as u16)])
                .arg(format!("--origin-enu={},{},{}", s[0], s[1], s[2]))
                .args([
                    "--arm",
                    "--takeoff-alt",
                    "5",
                    "--mode",
                    "client",
                    "--connect",
                    &ep,
                ]);
            Proc::start(c, &dir, &format!("bridge-{i}"))
        })
        .collect();
    let _agents: Vec<Proc> = (0..N)
        .map(|i| {
            let mut c = Command::new(&agent_bin);
            c.args(["--id", &i.to_string(), "--swarm", &swarm]).args([
                "--controller",
                controller,
                "--mode",
                "client",
                "--connect",
                &ep,
            ]);
            Proc::start(c, &dir, &format!("agent-{i}"))
        })
        .collect();

    let limit = Duration::from_secs(150 + 120 * episodes as u64);
    if let Some((id, after_s)) = cut {
        let t = std::time::Instant::now();
        while !world.stderr().contains("episode 0: starting") {
            assert!(world.running(), "world exited early: {}", world.stderr());
            assert!(
                t.elapsed() < limit,
                "episode 0 never started: {}",
                world.stderr()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_secs_f64(after_s));
        bridges[id].kill();
    }
    let st = world.wait(limit);
    let logs: String = bridges
        .iter()
        .map(|b| format!("--- {}\n{}", b.name, b.stderr()))
        .collect();
    assert!(
        st.success(),
        "world exited with {st}:\n{}\n{logs}",
        world.stderr()
    );
    let stdout = world.stdout();
    let json: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("world JSON ({e}): {stdout}\n{logs}"));
    // The bridges land their vehicles on the shutdown clock and exit.
    for b in bridges.iter_mut() {
        if b.running() {
            b.wait(Duration::from_secs(60));
        }
    }
    vehicles.kill();
    Flight {
        json,
        out,
        world_log: world.stderr(),
    }
}

/// Ground truth from the vehicle simulator: per episode window, which drones entered the
/// goal sphere, and the minimum distance between two drones both still flying to the goal
/// (a drone counts until it first enters the goal sphere).
fn truth(f: &Flight) -> (BTreeSet<(usize, usize)>, Vec<f64>) {
    let rows: Vec<(f64, usize, [f64; 3])> = csv(&f.out.join("truth.csv"))
        .iter()
        .map(|r| {
            let x = |k: usize| r[k].parse::<f64>().expect("number");
            (x(0), r[1].parse().expect("id"), [x(2), x(3), x(4)])
        })
        .collect();
    let windows = f.json["episode_windows_unix_s"]
        .as_array()
        .expect("windows");
    let mut arrivals = BTreeSet::new();
    let mut min_sep = Vec::new();
    for (e, w) in windows.iter().enumerate() {
        let (t0, t1) = (w[0].as_f64().expect("t0"), w[1].as_f64().expect("t1"));
        let mut arrived_at = [f64::INFINITY; N];
        let mut ticks: Vec<(f64, [Option<[f64; 3]>; N])> = Vec::new();
        for &(t, id, p) in rows.iter().filter(|r| r.0 >= t0 && r.0 <= t1) {
            if ticks.last().is_none_or(|x| x.0 != t) {
                ticks.push((t, [None; N]));
            }
            if let Some(last) = ticks.last_mut() {
                last.1[id] = Some(p);
            }
            let d =
                ((p[0] - GOAL[0]).powi(2) + (p[1] - GOAL[1]).powi(2) + (p[2] - GOAL[2]).powi(2))
                    .sqrt();
            if d <= GOAL_RADIUS_M && arrived_at[id].is_infinite() {
                arrived_at[id] = t;
                arrivals.insert((e, id));
            }
        }
        let mut m = f64::INFINITY;
        for (t, ps) in &ticks {
            for i in 0..N {
                for j in i + 1..N {
                    if *t >= arrived_at[i] || *t >= arrived_at[j] {
                        continue;
                    }
                    if let (Some(a), Some(b)) = (ps[i], ps[j]) {
                        let d =
                            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2))
                                .sqrt();
                        if d <= D_COM_M {
                            m = m.min(d);
                        }
                    }
                }
            }
        }
        min_sep.push(m);
    }
    (arrivals, min_sep)
}

/// What the world server measured: arrivals per episode (events.csv) and each episode's
/// minimum separation (episodes.csv).
fn measured(f: &Flight) -> (BTreeSet<(usize, usize)>, Vec<f64>) {
    let arrivals = csv(&f.out.join("events.csv"))
        .iter()
        .filter(|r| r[4] == "arrival")
        .map(|r| (r[0].parse().expect("episode"), r[3].parse().expect("agent")))
        .collect();
    let min_sep = csv(&f.out.join("episodes.csv"))
        .iter()
        .map(|r| r[9].parse().expect("min_separation_m"))
        .collect();
    (arrivals, min_sep)
}

/// `trainer replay` of the world server's recording prints the metrics the world server
/// printed: every field of its JSON equals the world's.
fn check_replay(f: &Flight) {
    starling_tests::assert_replay_matches(&f.out.join("flight.mcap"), &f.json);
}

fn check_full_flight(f: &Flight, episodes: usize) {
    let j = &f.json;
    let num = |k: &str| j[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {j}"));
    assert_eq!(j["mode"], "external", "{j}");
    assert_eq!(
        j["not_ready"].as_array().map(Vec::len),
        Some(0),
        "every vehicle reached its start pose from its scattered spawn point: {j}\n{}",
        f.world_log
    );
    assert_eq!(num("collision_rate"), 0.0, "{j}");
    assert_eq!(
        num("success_rate"),
        1.0,
        "every readied drone arrives: {j}\n{}",
        f.world_log
    );
    assert_eq!(num("failsafe_events"), 0.0, "{j}");
    let (true_arrivals, true_sep) = truth(f);
    let (arrivals, sep) = measured(f);
    assert_eq!(arrivals.len(), N * episodes);
    assert_eq!(
        arrivals, true_arrivals,
        "arrivals: world vs the vehicles' ground truth"
    );
    assert_eq!(sep.len(), episodes);
    for (e, (m, t)) in sep.iter().zip(&true_sep).enumerate() {
        assert!(
            (m - t).abs() <= 0.05,
            "episode {e}: minimum separation {m:.3} m measured, {t:.3} m true"
        );
    }
    assert!(f.out.join("trajectories.png").is_file());
    check_replay(f);
}

#[test]
fn a_rule_based_swarm_flies_sitl_vehicles_from_scattered_spawns() {
    let f = fly(
        "vasarhelyi",
        OBSTACLES_5,
        "vasarhelyi",
        FULL_EPISODES,
        5,
        None,
    );
    check_full_flight(&f, FULL_EPISODES);
}

#[test]
fn the_shipped_policy_flies_sitl_vehicles_from_scattered_spawns() {
    let f = fly("policy", CORRIDOR_TRUE_5, SHIPPED, FULL_EPISODES, 6, None);
    check_full_flight(&f, FULL_EPISODES);
}

#[test]
fn a_vehicle_whose_link_drops_is_a_failsafe_and_the_others_arrive() {
    let f = fly("link-drop", OBSTACLES_5, "vasarhelyi", 1, 7, Some((2, 5.0)));
    let j = &f.json;
    let num = |k: &str| j[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {j}"));
    assert_eq!(num("failsafe_events"), 1.0, "{j}\n{}", f.world_log);
    assert_eq!(num("collision_rate"), 0.0, "{j}");
    assert_eq!(
        num("success_rate"),
        0.8,
        "the four others arrive: {j}\n{}",
        f.world_log
    );
    let events = csv(&f.out.join("events.csv"));
    assert!(
        events.iter().any(|r| r[3] == "2" && r[4] == "failsafe"),
        "drone 2's failsafe is on disk: {events:?}"
    );
    let arrived: BTreeSet<String> = events
        .iter()
        .filter(|r| r[4] == "arrival")
        .map(|r| r[3].clone())
        .collect();
    assert_eq!(arrived, ["0", "1", "3", "4"].map(String::from).into());
    assert!(f.out.join("episodes.csv").is_file());
    check_replay(&f);
}
