//! The flight stack across "machines" (network namespaces, `starling_tests::netns`):
//! the sim-server on machine 0, agents split across machines 1 and 2, each machine's
//! traffic to the sim-server through a relay that delays every byte by 2 ms ± 1 ms, with 1 % of chunks held 200 ms more (TCP's loss).
//! Lockstep still reproduces `trainer eval` bit for bit; a machine whose link is cut for
//! 2 s has its drones fall to failsafe, and they rejoin when the link returns, with
//! every event on disk; a real-time run (at 2× the control rate) reaches the success of
//! `trainer eval` on the same seed within one drone. Skipped with a message where
//! namespaces cannot be made.

use std::path::Path;
use std::process::Command;
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::time::{Duration, Instant};

use starling_tests::netns::{Link, Net};
use starling_tests::{bin, fresh_dir, root, run_bounded, Proc};

const LIMIT: Duration = Duration::from_secs(300);

/// The real-time run flies alone: beside the other two tests' swarms (two more
/// sim-servers, twelve more debug agents and their relays on two cores) an agent was
/// starved past the 3 s timeout (CI saw one failsafe, every drone arriving), which says
/// nothing about the links. The lockstep runs wait for every setpoint, so they share.
static MACHINE: RwLock<()> = RwLock::new(());

fn share_machine() -> RwLockReadGuard<'static, ()> {
    MACHINE.read().unwrap_or_else(|e| e.into_inner())
}

fn machine_alone() -> RwLockWriteGuard<'static, ()> {
    MACHINE.write().unwrap_or_else(|e| e.into_inner())
}

/// Machines 1 and 2 with a delayed relay each to the sim-server's `port` on machine 0.
fn relays(net: &mut Net, port: u16) -> [String; 2] {
    [1usize, 2].map(|k| {
        net.relay(k, 17000 + k as u16, 0, port, Link::WAN)
            .expect("relay")
    })
}

/// Agents `ids` on machine `k`, connecting through `relay`.
fn agents(net: &Net, dir: &Path, k: usize, relay: &str, ids: &[u32], swarm: &str) -> Vec<Proc> {
    ids.iter()
        .map(|i| {
            let mut c = net.command(k, &bin("agent", "agent"));
            c.args(["--id", &i.to_string(), "--swarm", swarm])
                .args(["--controller", "reynolds"])
                .args(["--connect", &format!("tcp/{relay}")]);
            Proc::start(c, dir, &format!("agent-{i}"))
        })
        .collect()
}

fn sim_server(net: &Net, port: u16, swarm: &str, out: &Path, args: &[&str]) -> Command {
    let mut c = net.command(0, &bin("sim-server", "sim-server"));
    c.args(["--listen", &format!("tcp/{}:{port}", net.addr(0))])
        .args(["--swarm", swarm, "--json", "--wait-agents-s", "120"])
        .args(args)
        .arg("--out")
        .arg(out);
    c
}

/// The sim-server (with `args`) on machine 0 and agents 0–2 on machine 1, 3–5 on
/// machine 2, each machine reaching it through its relay.
fn start_split(
    net: &mut Net,
    dir: &Path,
    swarm: &str,
    out: &Path,
    args: &[&str],
) -> (Proc, Vec<Proc>) {
    let port = wire::free_tcp_port();
    let [r1, r2] = relays(net, port);
    let sim = Proc::start(sim_server(net, port, swarm, out, args), dir, "sim-server");
    let mut all = agents(net, dir, 1, &r1, &[0, 1, 2], swarm);
    all.extend(agents(net, dir, 2, &r2, &[3, 4, 5], swarm));
    (sim, all)
}

/// `trainer eval` with `common --json --out out`; its JSON.
fn trainer_eval(common: &[&str], out: &Path) -> serde_json::Value {
    let mut eval = Command::new(bin("trainer", "trainer"));
    eval.current_dir(root())
        .arg("eval")
        .args(common)
        .arg("--json")
        .arg("--out")
        .arg(out);
    let o = run_bounded(eval, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).expect("eval JSON")
}

fn json_line(p: &Proc) -> serde_json::Value {
    let s = p.stdout();
    serde_json::from_str(s.trim()).unwrap_or_else(|e| panic!("{}: bad JSON ({e}): {s}", p.name))
}

fn make_net() -> Option<Net> {
    match Net::create(3) {
        Ok(n) => Some(n),
        Err(why) => {
            eprintln!("skipped: {why} (network namespaces need root and `ip`)");
            None
        }
    }
}

#[test]
fn lockstep_across_delayed_links_matches_trainer_eval_bit_for_bit() {
    let _machine = share_machine();
    let Some(mut net) = make_net() else { return };
    let dir = fresh_dir("netns-flight", "parity");
    let (sim_out, eval_out) = (dir.join("sim"), dir.join("eval"));
    let common = [
        "--scenario",
        "configs/scenarios/obstacles-5.toml",
        "--agents",
        "6",
        "--controller",
        "reynolds",
        "--episodes",
        "1",
        "--seed",
        "7",
    ];
    let (mut sim, _agents) = start_split(
        &mut net,
        &dir,
        "netns-parity",
        &sim_out,
        &[&common[..], &["--lockstep", "--agent-timeout-s", "30"]].concat(),
    );
    sim.wait_ok(LIMIT);
    let s = json_line(&sim);

    trainer_eval(&common, &eval_out);
    for f in ["episodes.csv", "final_positions.csv", "events.csv"] {
        let a = std::fs::read_to_string(sim_out.join(f)).expect(f);
        let b = std::fs::read_to_string(eval_out.join(f)).expect(f);
        assert!(
            a == b,
            "{f} differs:\n--- sim-server\n{a}\n--- trainer eval\n{b}"
        );
    }
    assert_eq!(s["failsafe_events"], 0, "{s}");
    assert_eq!(s["agents"], 6, "{s}");
    // Every tick waited for setpoints that crossed two delayed hops each way.
    let (ticks, wall) = (
        s["ticks"].as_f64().expect("ticks"),
        s["wall_s"].as_f64().expect("wall_s"),
    );
    assert!(
        wall / ticks > 0.004,
        "{ticks} ticks in {wall} s: faster than the relays' delay allows: {s}"
    );
    eprintln!(
        "lockstep across 2 ± 1 ms links: {ticks} ticks in {wall:.1} s ({:.0} ticks/s), latency p50 {} ms, p99 {} ms",
        ticks / wall,
        s["latency_p50_ms"],
        s["latency_p99_ms"]
    );
}

/// Rows of events.csv as (tick, agent, event).
fn events(dir: &Path) -> Vec<(u64, u32, String)> {
    let text = std::fs::read_to_string(dir.join("events.csv")).expect("events.csv");
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[1].parse().expect("tick"),
                f[3].parse().expect("agent"),
                f[4].to_string(),
            )
        })
        .collect()
}

#[test]
fn a_machine_cut_off_for_two_seconds_falls_to_failsafe_and_rejoins() {
    let _machine = share_machine();
    let Some(mut net) = make_net() else { return };
    let dir = fresh_dir("netns-flight", "cut");
    let out = dir.join("sim");
    let (mut sim, mut all) = start_split(
        &mut net,
        &dir,
        "netns-cut",
        &out,
        &[
            "--scenario",
            "configs/scenarios/open-5.toml",
            "--agents",
            "6",
            "--controller",
            "reynolds",
            "--episodes",
            "1",
            "--seed",
            "3",
            "--lockstep",
            "--agent-timeout-s",
            "0.5",
            "--max-speed",
            "5",
        ],
    );
    // Let the swarm fly for a few seconds of wall time, then cut machine 1 for 2 s.
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(5) {
        assert!(sim.running(), "the episode ended early: {}", sim.stderr());
        std::thread::sleep(Duration::from_millis(50));
    }
    net.cut(1).expect("cut");
    std::thread::sleep(Duration::from_secs(2));
    net.restore(1).expect("restore");
    sim.wait_ok(LIMIT);
    for a in &mut all {
        a.wait_ok(Duration::from_secs(60));
    }
    let s = json_line(&sim);
    let ev = events(&out);
    let of = |kind: &str, id: u32| ev.iter().filter(|e| e.2 == kind && e.1 == id).count();
    for i in 0..3 {
        assert_eq!(of("failsafe", i), 1, "drone {i} (cut off): {ev:?}");
        assert_eq!(of("agent_rejoined", i), 1, "drone {i} (cut off): {ev:?}");
        let fs = ev
            .iter()
            .find(|e| e.2 == "failsafe" && e.1 == i)
            .map(|e| e.0);
        let back = ev
            .iter()
            .find(|e| e.2 == "agent_rejoined" && e.1 == i)
            .map(|e| e.0);
        assert!(
            fs < back,
            "drone {i}: failsafe at {fs:?}, rejoined at {back:?}"
        );
    }
    for i in 3..6 {
        assert_eq!(of("failsafe", i), 0, "drone {i} (not cut off): {ev:?}");
    }
    assert_eq!(s["failsafe_events"], 3, "{s}");
    eprintln!(
        "cut: failsafe and rejoin of drones 0–2 at ticks {:?}",
        ev.iter()
            .filter(|e| e.2 == "failsafe" || e.2 == "agent_rejoined")
            .map(|e| (e.0, e.1, e.2.as_str()))
            .collect::<Vec<_>>()
    );
}

#[test]
fn real_time_across_delayed_links_reaches_trainer_eval_s_success() {
    let _machine = machine_alone();
    let Some(mut net) = make_net() else { return };
    let dir = fresh_dir("netns-flight", "realtime");
    let (sim_out, eval_out) = (dir.join("sim"), dir.join("eval"));
    let common = [
        "--scenario",
        "configs/scenarios/obstacles-5.toml",
        "--agents",
        "6",
        "--controller",
        "reynolds",
        "--episodes",
        "1",
        "--seed",
        "11",
    ];
    let (mut sim, _agents) = start_split(
        &mut net,
        &dir,
        "netns-realtime",
        &sim_out,
        &[
            &common[..],
            // An agent silent for 3 s is down; 1 s was within what a loaded 2-core
            // machine stalls a process (CI saw 3 failsafes, every drone arriving).
            &["--realtime", "--speed", "2", "--agent-timeout-s", "3"],
        ]
        .concat(),
    );
    sim.wait_ok(LIMIT);
    let s = json_line(&sim);
    let e = trainer_eval(&common, &eval_out);
    let (rt, ev) = (
        s["success_rate"].as_f64().expect("success_rate"),
        e["success_rate"].as_f64().expect("success_rate"),
    );
    eprintln!(
        "real time ×2 across 2 ± 1 ms links: success {rt} (trainer eval {ev}), latency p50 {} ms, p99 {} ms, missed deadlines {}, failsafe {}",
        s["latency_p50_ms"], s["latency_p99_ms"], s["missed_deadlines"], s["failsafe_events"]
    );
    assert_eq!(s["mode"], "realtime", "{s}");
    assert_eq!(
        s["failsafe_events"], 0,
        "no drone may fall to failsafe: {s}"
    );
    assert!(
        rt >= ev - 1.0 / 6.0 - 1e-9,
        "real-time success {rt} is more than one drone below trainer eval's {ev}: {s}"
    );
}
