//! The HIL path end to end, with real processes on 127.0.0.1: five `agent`s → Zenoh →
//! five `bridge-mavlink`s → MAVLink 2 over UDP → the sim-server's simulated PX4-style
//! vehicles (`--mavlink-base-port`), flying `obstacles-5` in real time.
//!
//! Nothing is scripted: each bridge streams setpoints, arms and switches its vehicle to
//! OFFBOARD (`--arm`), the episode starts once every vehicle is armed in OFFBOARD,
//! the bridges publish their vehicles' states on the cell keys, the agents decide on
//! them (real-time mission: newest fresh state of each drone) and the bridges forward
//! their velocity setpoints as SET_POSITION_TARGET_LOCAL_NED. The test checks the
//! sim-server's metrics: the swarm reaches the goal without collisions and no drone
//! fell to a failsafe.
//!
//! Topology: the sim-server is a Zenoh router and every agent and bridge a client of
//! it. Agents and bridges must hear each other (states one way, setpoints the other);
//! peers connected only to a peer sim-server don't (a peer does not route for others).

use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, fresh_dir, Proc};

const N: u16 = 5;
const SWARM: &str = "hil";
/// An obstacles-5 episode takes about a minute of real time.
const LIMIT: Duration = Duration::from_secs(240);

#[test]
fn agents_fly_simulated_px4_vehicles_through_bridges() {
    let dir = fresh_dir("mavlink-hil", "obstacles-5");
    // Build everything first: the vehicles wait only so long for their bridges.
    let (sim_bin, agent_bin, bridge_bin) = (
        bin("sim-server", "sim-server"),
        bin("agent", "agent"),
        bin("bridge-mavlink", "bridge-mavlink"),
    );
    let ep = format!("tcp/127.0.0.1:{}", wire::free_tcp_port());
    let base = wire::free_udp_ports(N); // udp 127.0.0.1:base..base+N (the bridges listen there)

    let mut sim = Command::new(sim_bin);
    sim.args([
        "--scenario",
        "configs/scenarios/obstacles-5.toml",
        "--swarm",
        SWARM,
    ])
    .args(["--listen", &ep, "--mavlink-base-port", &base.to_string()])
    .args([
        "--episodes",
        "1",
        "--seed",
        "3",
        "--json",
        "--wait-agents-s",
        "60",
    ])
    .arg("--out")
    .arg(dir.join("out"))
    .arg("--record")
    .arg(dir.join("hil.mcap"));
    let mut sim = Proc::start(sim, &dir, "sim-server");
    let _agents: Vec<Proc> = (0..N)
        .map(|i| {
            let mut c = Command::new(&agent_bin);
            c.args(["--id", &i.to_string(), "--swarm", SWARM]).args([
                "--controller",
                "vasarhelyi",
                "--connect",
                &ep,
            ]);
            Proc::start(c, &dir, &format!("agent-{i}"))
        })
        .collect();
    let bridges: Vec<Proc> = (0..N)
        .map(|i| {
            let mut c = Command::new(&bridge_bin);
            c.args(["--uav", &i.to_string(), "--swarm", SWARM])
                .args(["--mavlink", &format!("udpin:127.0.0.1:{}", base + i)])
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

    let st = sim.wait(LIMIT);
    let bridge_logs: String = bridges
        .iter()
        .map(|b| format!("--- {}\n{}", b.name, b.stderr()))
        .collect();
    assert!(
        st.success(),
        "sim-server exited with {st}; stderr:\n{}\nbridges:\n{bridge_logs}",
        sim.stderr()
    );
    let out = sim.stdout();
    let j: serde_json::Value = serde_json::from_str(out.trim())
        .unwrap_or_else(|e| panic!("sim-server JSON ({e}): {out}\nbridges:\n{bridge_logs}"));
    let num = |k: &str| j[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {j}"));
    // 5 drones, one episode: at most one may miss the goal (the direct Zenoh run of
    // this seed gets all five there); none may collide or fall to a failsafe.
    assert!(
        num("success_rate") >= 0.8,
        "success: {j}\nbridges:\n{bridge_logs}"
    );
    assert_eq!(num("collision_rate"), 0.0, "{j}");
    assert_eq!(num("failsafe_events"), 0.0, "{j}\nbridges:\n{bridge_logs}");
    assert!(dir.join("out/trajectories.png").is_file());
    // The recording replays to the run's metrics (`trainer replay` recomputes them from
    // the recorded states).
    starling_tests::assert_replay_matches(&dir.join("hil.mcap"), &j);
}
