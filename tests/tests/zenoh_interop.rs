//! Interop with an independent Zenoh peer: a Python subscriber
//! (`tests/python/decode_states.py`, the eclipse-zenoh package and `struct`, written
//! from the layout documented in `wire::codec`) decodes the state batches and the
//! drones' views a live lockstep sim-server publishes; this test checks them against
//! what the sim must have published, recomputed in-process with the model crate.
//!
//! The interpreter is `$STARLING_PYTHON` if set, else `.venv/bin/python` in the
//! repository root. If it cannot `import zenoh`, the test fails and says how to
//! install it (`.ci/run` does).

use std::collections::BTreeMap;
use std::process::Command;
use std::time::{Duration, Instant};

use flock::controllers::{self, Action};
use flock::env::{Env, Status};
use flock::rng::episode_seed;
use flock::scenario::Scenario;
use serde_json::Value;
use starling_tests::{bin, fresh_dir, python, root, Proc};

const LIMIT: Duration = Duration::from_secs(120);
const AGENTS: usize = 8;
const TICKS: u64 = 30;
const SEED: u64 = 4;
const SWARM: &str = "interop";
const SCENARIO: &str = "configs/scenarios/open-5.toml";

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= 1e-9, "{what}: got {got:?}, want {want:?}");
    }
}

#[test]
fn python_subscriber_decodes_live_state_batches() {
    let py = python(&["zenoh"]);
    let dir = fresh_dir("zenoh-interop", "states");
    let ep = format!("tcp/127.0.0.1:{}", wire::free_tcp_port());
    // Build everything first: the sim-server waits only so long for its agents.
    let agent = bin("agent", "agent");

    let mut sim = Command::new(bin("sim-server", "sim-server"));
    sim.args(["--scenario", SCENARIO, "--swarm", SWARM, "--listen", &ep])
        .args(["--agents", &AGENTS.to_string(), "--seed", &SEED.to_string()])
        .args(["--episodes", "1", "--lockstep", "--json"])
        .args(["--agent-timeout-s", "30", "--wait-agents-s", "120"]);
    let mut sim = Proc::start(sim, &dir, "sim-server");

    let mut sub = Command::new(&py);
    sub.arg(root().join("tests/python/decode_states.py"))
        .args(["--connect", &ep, "--swarm", SWARM])
        .args(["--ticks", &TICKS.to_string(), "--timeout-s", "100"]);
    let mut sub = Proc::start(sub, &dir, "decode_states");
    // The agents start only once the subscriber is in place, so it sees tick 0.
    let t = Instant::now();
    while !sub.stderr().contains("READY") {
        if let Ok(Some(st)) = sub.child.try_wait() {
            panic!("decode_states.py exited early ({st}):\n{}", sub.stderr());
        }
        assert!(t.elapsed() < LIMIT, "decode_states.py never got ready");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut agents: Vec<Proc> = (0..AGENTS)
        .map(|i| {
            let mut c = Command::new(&agent);
            c.args(["--id", &i.to_string(), "--swarm", SWARM]).args([
                "--controller",
                "reynolds",
                "--connect",
                &ep,
            ]);
            Proc::start(c, &dir, &format!("agent-{i}"))
        })
        .collect();
    sub.wait_ok(LIMIT);
    sim.wait_ok(LIMIT);
    for a in &mut agents {
        a.wait_ok(Duration::from_secs(30));
    }
    let out: Value = serde_json::from_str(sub.stdout().trim()).expect("decode_states.py JSON");

    assert_eq!(
        out["encodings"],
        serde_json::json!([wire::ENCODING]),
        "every put carries the wire encoding"
    );
    // What the sim published: the in-process model with the same seed and controller.
    let scenario = Scenario::load(&root().join(SCENARIO))
        .expect("scenario")
        .with_agents(AGENTS)
        .expect("agents");
    let side = scenario.config.sensing.d_com_m;
    let dt = scenario.control_dt_s();
    let mut env = Env::new(&scenario, episode_seed(SEED, 0));
    let starts = env.world().starts.clone();
    let mut ctrl = controllers::by_name("reynolds", &scenario).expect("controller");
    let mut actions = vec![Action::default(); AGENTS];

    let mut by_tick: BTreeMap<u64, Vec<&Value>> = BTreeMap::new();
    for b in out["batches"].as_array().expect("batches") {
        by_tick
            .entry(b["tick"].as_u64().expect("tick"))
            .or_default()
            .push(b);
    }
    assert_eq!(
        by_tick.keys().copied().collect::<Vec<_>>(),
        (0..TICKS).collect::<Vec<_>>(),
        "every tick 0..{TICKS} seen"
    );
    let mut views_by_tick: BTreeMap<u64, Vec<&Value>> = BTreeMap::new();
    for v in out["views"].as_array().expect("views") {
        views_by_tick
            .entry(v["tick"].as_u64().expect("tick"))
            .or_default()
            .push(v);
    }
    let c = &scenario.config.start;
    for (tick, batches) in &by_tick {
        assert_eq!(env.tick(), *tick);
        let mut seen = vec![0usize; AGENTS];
        for b in batches {
            assert_eq!(b["episode"], 0);
            let t = b["time_s"].as_f64().expect("time_s");
            assert!(
                (t - *tick as f64 * dt).abs() < 1e-9,
                "time_s {t} at tick {tick}"
            );
            let cell = (
                b["cell"][0].as_i64().expect("cx") as i32,
                b["cell"][1].as_i64().expect("cy") as i32,
            );
            let key = b["key"].as_str().expect("key");
            assert_eq!(
                key,
                format!("starling/{SWARM}/cell/{}/{}/state", cell.0, cell.1)
            );
            for s in b["states"].as_array().expect("states") {
                let id = s["id"].as_u64().expect("id") as usize;
                assert!(id < AGENTS, "id {id}");
                seen[id] += 1;
                let p = f64s(&s["position_enu_m"]);
                assert_eq!(
                    wire::cells::cell_of(p[0], p[1], side),
                    cell,
                    "drone {id} at {p:?} in the batch of cell {cell:?}"
                );
                let q = f64s(&s["attitude_wxyz"]);
                let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                assert!((norm - 1.0).abs() < 1e-6, "quaternion norm {norm}");
                if *tick == 0 {
                    // In the start box around the start centre.
                    let half_xy = AGENTS as f64 * c.spacing_m;
                    let half_z = c.height_m / 2.0 + c.spacing_m;
                    for (k, half) in [(0, half_xy), (1, half_xy), (2, half_z)] {
                        let d = (p[k] - c.center_enu_m[k]).abs();
                        assert!(d <= half, "drone {id} starts at {p:?}, outside the box");
                    }
                    let st = starts[id];
                    assert_close("start position", &p, &[st.x, st.y, st.z]);
                }
                let want = &env.states()[id];
                assert_eq!(
                    s["flying"].as_bool().expect("flying"),
                    env.status()[id] == Status::Flying
                );
                let (wp, wv) = (want.position_enu, want.velocity_enu);
                let wq = want.attitude.quaternion();
                let ww = want.angular_velocity_flu;
                let what = format!("drone {id} at tick {tick}");
                assert_close(&what, &p, &[wp.x, wp.y, wp.z]);
                assert_close(&what, &f64s(&s["velocity_enu_m_s"]), &[wv.x, wv.y, wv.z]);
                assert_close(&what, &q, &[wq.w, wq.i, wq.j, wq.k]);
                assert_close(
                    &what,
                    &f64s(&s["angular_velocity_flu_rad_s"]),
                    &[ww.x, ww.y, ww.z],
                );
            }
        }
        assert_eq!(seen, vec![1; AGENTS], "each id exactly once at tick {tick}");
        // Each flying drone's view: the drones of the 3 × 3 cells around its own, by
        // cell then id, as the model has them, and its own scan.
        let views = views_by_tick.get(tick).map_or(&[][..], Vec::as_slice);
        let mut ids: Vec<u64> = views
            .iter()
            .map(|v| v["id"].as_u64().expect("id"))
            .collect();
        ids.sort_unstable();
        let flying: Vec<u64> = (0..AGENTS)
            .filter(|&i| env.status()[i] == Status::Flying)
            .map(|i| i as u64)
            .collect();
        assert_eq!(ids, flying, "one view per flying drone at tick {tick}");
        let cell_of = |i: usize| {
            let p = env.states()[i].position_enu;
            wire::cells::cell_of(p.x, p.y, side)
        };
        for v in views {
            let id = v["id"].as_u64().expect("id") as usize;
            assert_eq!(v["key"], format!("starling/{SWARM}/uav/{id}/view"));
            let cell = cell_of(id);
            assert_eq!(v["cell"], serde_json::json!([cell.0, cell.1]), "drone {id}");
            let mut want: Vec<((i32, i32), usize)> = (0..AGENTS)
                .map(|j| (cell_of(j), j))
                .filter(|(c, _)| (c.0 - cell.0).abs() <= 1 && (c.1 - cell.1).abs() <= 1)
                .collect();
            want.sort_unstable();
            let got: Vec<usize> = v["states"]
                .as_array()
                .expect("states")
                .iter()
                .map(|s| s["id"].as_u64().expect("id") as usize)
                .collect();
            assert_eq!(
                got,
                want.iter().map(|w| w.1).collect::<Vec<_>>(),
                "the drones of drone {id}'s view at tick {tick}"
            );
            for s in v["states"].as_array().expect("states") {
                let j = s["id"].as_u64().expect("id") as usize;
                let wp = env.states()[j].position_enu;
                assert_close(
                    &format!("drone {j} in drone {id}'s view"),
                    &f64s(&s["position_enu_m"]),
                    &[wp.x, wp.y, wp.z],
                );
            }
            assert_eq!(
                f64s(&v["rays_m"]),
                env.observations()[id].rays_m,
                "drone {id}'s rays at tick {tick}"
            );
        }
        ctrl.act(env.observations(), &mut actions);
        env.step(&actions);
    }
}
