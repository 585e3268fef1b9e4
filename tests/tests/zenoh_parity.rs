//! Lockstep parity: `sim-server --spawn-agents` (one `agent` process per drone, talking
//! Zenoh on 127.0.0.1) reproduces `trainer eval` in-process byte for byte — the same
//! `episodes.csv`, `final_positions.csv` and `events.csv`, and the same JSON metrics.

use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, fresh_dir, root, run_bounded};

const LIMIT: Duration = Duration::from_secs(300);

/// The runtime fields only the sim-server reports (timing, transport counters).
const RUNTIME_FIELDS: &[&str] = &[
    "mode",
    "ticks",
    "wall_s",
    "ticks_per_s",
    "latency_p50_ms",
    "latency_p99_ms",
    "latency_samples",
    "missed_deadlines",
    "failsafe_events",
    "rejected_setpoints",
];

fn json_of(out: &std::process::Output, what: &str) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{what} failed ({}); stderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "{what}: one JSON line: {stdout}"
    );
    serde_json::from_str(stdout.trim()).expect("valid JSON")
}

/// Runs both and checks parity. `common` are the arguments both take.
fn assert_parity(name: &str, common: &[&str], agents: usize) {
    let dir = fresh_dir("zenoh-parity", name);
    let (sim_out, eval_out) = (dir.join("sim"), dir.join("eval"));
    let swarm = format!("parity-{name}");

    // The agent binary must sit beside sim-server; build all three first.
    bin("agent", "agent");
    bin("trainer", "trainer");
    let mut sim = Command::new(bin("sim-server", "sim-server"));
    sim.current_dir(root())
        .args(common)
        .args(["--spawn-agents", "--lockstep", "--json", "--swarm", &swarm])
        .args(["--agent-timeout-s", "30"])
        .arg("--out")
        .arg(&sim_out);
    let s = json_of(&run_bounded(sim, LIMIT), "sim-server");

    let mut eval = Command::new(bin("trainer", "trainer"));
    eval.current_dir(root())
        .arg("eval")
        .args(common)
        .arg("--json")
        .arg("--out")
        .arg(&eval_out);
    let e = json_of(&run_bounded(eval, LIMIT), "trainer eval");

    for f in ["episodes.csv", "final_positions.csv", "events.csv"] {
        let a = std::fs::read_to_string(sim_out.join(f)).expect(f);
        let b = std::fs::read_to_string(eval_out.join(f)).expect(f);
        assert!(
            a == b,
            "{f} differs:\n--- sim-server\n{a}\n--- trainer eval\n{b}"
        );
    }
    // Equal metrics: the sim-server's JSON is trainer eval's plus the runtime fields.
    let mut s_metrics = s.as_object().expect("object").clone();
    for k in RUNTIME_FIELDS {
        assert!(
            s_metrics.remove(*k).is_some(),
            "sim-server JSON lacks {k}: {s}"
        );
    }
    assert_eq!(serde_json::Value::Object(s_metrics), e);
    assert_eq!(s["mode"], "lockstep");
    assert_eq!(s["agents"], agents);
    assert_eq!(
        s["failsafe_events"], 0,
        "no drone may fall to failsafe: {s}"
    );
    assert_eq!(s["rejected_setpoints"], 0, "{s}");
    assert!(s["ticks"].as_u64().is_some_and(|t| t > 0), "{s}");
}

#[test]
fn lockstep_obstacles_5_matches_trainer_eval() {
    assert_parity(
        "obstacles5",
        &[
            "--scenario",
            "configs/scenarios/obstacles-5.toml",
            "--controller",
            "reynolds",
            "--episodes",
            "2",
            "--seed",
            "7",
        ],
        5,
    );
}

#[test]
fn lockstep_8_agents_with_packet_loss_matches_trainer_eval() {
    // The loss model is a seeded hash both sides share: parity holds with loss too.
    let dir = fresh_dir("zenoh-parity", "loss-scenario");
    let text =
        std::fs::read_to_string(root().join("configs/scenarios/open-5.toml")).expect("open-5.toml");
    let lossy = text.replace("packet_loss = 0.0", "packet_loss = 0.2");
    assert_ne!(
        lossy, text,
        "open-5.toml has no `packet_loss = 0.0` line to replace"
    );
    let scenario = dir.join("open-5-loss.toml");
    std::fs::write(&scenario, lossy).expect("write scenario");
    let scenario = scenario.to_str().expect("utf-8 path").to_string();
    assert_parity(
        "loss8",
        &[
            "--scenario",
            &scenario,
            "--agents",
            "8",
            "--controller",
            "olfati-saber",
            "--episodes",
            "2",
            "--seed",
            "11",
        ],
        8,
    );
}

#[test]
fn lockstep_shipped_policy_matches_trainer_eval() {
    // The learned policy flies as one agent process per drone, each loading the
    // checkpoint; the decisions (held for the checkpoint's action_repeat, smoothed)
    // must be those of the in-process evaluation, bit for bit.
    assert_parity(
        "policy",
        &[
            "--scenario",
            "configs/scenarios/obstacles-5.toml",
            "--controller",
            "policy:policies/flock-mappo",
            "--episodes",
            "1",
            "--seed",
            "3",
        ],
        5,
    );
}

#[test]
fn lockstep_with_the_corridor_guard_matches_trainer_eval() {
    // corridor-true-5 has the corridor guard and the shield on: each agent process must
    // limit its policy's setpoints exactly as the in-process evaluation does, from its own
    // rays and the neighbours it heard (the shipped policy presses against the walls and
    // flies close to obstacles, so both act on many ticks).
    assert_parity(
        "guard",
        &[
            "--scenario",
            "configs/scenarios/corridor-true-5.toml",
            "--controller",
            "policy:policies/flock-mappo",
            "--episodes",
            "1",
            "--seed",
            "3",
        ],
        5,
    );
}

#[test]
fn lockstep_route_policy_on_a_bent_corridor_matches_trainer_eval() {
    // Observation layout 5 (the route's direction in the goal slice, the distance to the
    // bend) on a 90° turn under the guard: each agent builds that observation from its
    // own view of the polyline and must decide exactly as the in-process evaluation.
    assert_parity(
        "route",
        &[
            "--scenario",
            "configs/training/corridor-bent/bent-b-5.toml",
            "--controller",
            "policy:policies/flock-mappo-corridor-route",
            "--episodes",
            "1",
            "--seed",
            "7001",
        ],
        5,
    );
}

#[test]
fn lockstep_with_realism_matches_trainer_eval() {
    // Wind, gusts and airframe variation live in the sim-server's physics; the agents
    // apply the same own-state and neighbour noise as the in-process env (pure functions
    // of episode seed, tick and ids) and receive the scan noise in the scans; every key
    // of the randomized training mixture is a range drawn per episode, packet loss and
    // delay included. The noise is turned up to the ood-lossy-5 levels so it matters.
    let dir = fresh_dir("zenoh-parity", "realism-scenario");
    let base = root().join("configs/training/randomized/obstacles-5.toml");
    let text = format!(
        "base = {:?}\n[sensing]\npacket_loss = [0.1, 0.3]\ndelay_ticks = [1, 3]\n\
         [realism.noise]\nposition_std_m = [0.1, 0.2]\nposition_bias_std_m = 0.3\n\
         velocity_std_m_s = 0.1\nneighbour_position_std_m = 0.2\n\
         [realism.scan]\nrange_std_m = 0.1\ndropout = 0.1\n",
        base.to_str().expect("utf-8 path")
    );
    let scenario = dir.join("realism.toml");
    std::fs::write(&scenario, text).expect("write scenario");
    let scenario = scenario.to_str().expect("utf-8 path").to_string();
    assert_parity(
        "realism",
        &[
            "--scenario",
            &scenario,
            "--controller",
            "vasarhelyi",
            "--episodes",
            "2",
            "--seed",
            "5",
        ],
        5,
    );
}
