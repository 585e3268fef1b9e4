//! Faults in the distributed loop, end to end with real processes on 127.0.0.1:
//! agents killed mid-run (failsafe, then rejoin), garbage on the setpoint keys
//! (rejected and counted, metrics unchanged), and a sim-server restart (the agents
//! wait and resume).
//!
//! The sim-server is started without `--spawn-agents` on an explicit free port and the
//! agents are started by the test, so it can kill them. The test also opens its own
//! Zenoh session (through the `wire` crate) to watch the clock and events and to
//! publish garbage. Every child is killed when its guard drops, so a failing test
//! leaves nothing behind; every wait has a hard limit.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use starling_tests::{bin, fresh_dir, root, run_bounded, Proc};
use wire::{
    ClockMsg, ClockPhase, EventKindMsg, EventMsg, Keys, SessionOptions, SetpointKindMsg,
    SetpointMsg, WireMsg, YawMsg,
};
use zenoh::Wait;

/// Hard limit of any single wait in these tests.
const LIMIT: Duration = Duration::from_secs(120);

fn endpoint() -> String {
    format!("tcp/127.0.0.1:{}", wire::free_tcp_port())
}

fn sim_server(scenario: &str, swarm: &str, ep: &str, out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(bin("sim-server", "sim-server"));
    c.args(["--scenario", scenario, "--swarm", swarm, "--listen", ep])
        .args(["--json", "--episodes", "1", "--wait-agents-s", "120"])
        .arg("--out")
        .arg(out)
        .args(extra);
    c
}

fn agent(id: u32, swarm: &str, ep: &str) -> Command {
    let mut c = Command::new(bin("agent", "agent"));
    c.args(["--id", &id.to_string(), "--swarm", swarm]).args([
        "--controller",
        "reynolds",
        "--connect",
        ep,
    ]);
    c
}

fn json_line(p: &Proc) -> serde_json::Value {
    let s = p.stdout();
    serde_json::from_str(s.trim()).unwrap_or_else(|e| panic!("{}: bad JSON ({e}): {s}", p.name))
}

/// Rows of events.csv as (episode, tick, agent, event).
fn events(dir: &Path) -> Vec<(u32, u64, u32, String)> {
    let text = std::fs::read_to_string(dir.join("events.csv")).expect("events.csv");
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("episode,tick,time_s,agent,event,other,x_m,y_m,z_m")
    );
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().expect("episode"),
                f[1].parse().expect("tick"),
                f[3].parse().expect("agent"),
                f[4].to_string(),
            )
        })
        .collect()
}

/// What the test's own session hears.
enum Heard {
    Clock(ClockMsg),
    Event(EventMsg),
}

/// The test's own Zenoh peer, connected to the sim-server, watching clock and events.
/// (Fields drop in order: subscribers, session, then the runtime.)
struct Observer {
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    session: zenoh::Session,
    rx: mpsc::Receiver<Heard>,
    _rt: tokio::runtime::Runtime,
}

impl Observer {
    fn connect(ep: &str, keys: &Keys) -> Observer {
        // zenoh needs a multi-thread tokio runtime.
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("tokio runtime");
        let session = rt
            .block_on(SessionOptions::connecting(ep).open())
            .expect("open the test's zenoh session");
        let (tx, rx) = mpsc::channel();
        let t = tx.clone();
        let clock = session
            .declare_subscriber(keys.clock())
            .callback(move |s| {
                if let Ok(m) = ClockMsg::decode(&s.payload().to_bytes()) {
                    let _ = t.send(Heard::Clock(m));
                }
            })
            .wait()
            .expect("clock subscriber");
        let events = session
            .declare_subscriber(keys.event_all())
            .callback(move |s| {
                if let Ok(m) = EventMsg::decode(&s.payload().to_bytes()) {
                    let _ = tx.send(Heard::Event(m));
                }
            })
            .wait()
            .expect("event subscriber");
        Observer {
            _subs: vec![clock, events],
            session,
            rx,
            _rt: rt,
        }
    }

    /// Waits until `pred` holds for something heard; panics past `limit`, or at once
    /// if the episode ends first (nothing awaited here can happen after that).
    fn until(&self, limit: Duration, what: &str, mut pred: impl FnMut(&Heard) -> bool) {
        let deadline = Instant::now() + limit;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok(h) if pred(&h) => return,
                Ok(Heard::Clock(c)) if c.phase != ClockPhase::Running => {
                    panic!("the episode ended (clock {c:?}) before {what}")
                }
                Ok(_) => {}
                Err(_) => panic!("waited {limit:?} for {what}"),
            }
        }
    }

    fn until_tick(&self, limit: Duration, tick: u64) {
        self.until(
            limit,
            &format!("clock tick {tick}"),
            |h| matches!(h, Heard::Clock(c) if c.phase == ClockPhase::Running && c.tick >= tick),
        );
    }
}

/// A copy of a scenario with `from` replaced by `to`, written into `dir`.
fn scenario_copy(dir: &Path, base: &str, from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(root().join(base)).expect("scenario");
    let changed = text.replace(from, to);
    assert_ne!(changed, text, "{base} has no `{from}`");
    let p = dir.join("scenario.toml");
    std::fs::write(&p, changed).expect("write scenario");
    p.to_str().expect("utf-8 path").to_string()
}

/// The two drones that start furthest from the goal (episode 0 of root seed `seed`).
/// Killed, they hold behind the flock, which flies away from them: killing drones in
/// its path would make whether one is rammed before its agent is back depend on when
/// the kill lands (a wall-clock race), and a rammed drone can never rejoin.
fn rearmost_two(scenario: &str, agents: usize, seed: u64) -> [u32; 2] {
    let s = flock::scenario::Scenario::load(Path::new(scenario))
        .and_then(|s| s.with_agents(agents))
        .expect("scenario");
    let world = flock::env::Env::world_of(&s, flock::rng::episode_seed(seed, 0));
    let goal = nalgebra::Vector3::from(s.config.goal.position_enu_m);
    let mut by_distance: Vec<(f64, u32)> = world
        .starts
        .iter()
        .enumerate()
        .map(|(i, p)| ((goal - p).norm(), i as u32))
        .collect();
    by_distance.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut two = [by_distance[0].1, by_distance[1].1];
    two.sort_unstable();
    two
}

#[test]
fn killed_agents_fall_to_failsafe_the_rest_fly_on_and_a_restarted_one_rejoins() {
    let dir = fresh_dir("zenoh-faults", "kill");
    let out = dir.join("out");
    let swarm = "faults-kill";
    let keys = Keys::with_default_prefix(swarm).expect("keys");
    let ep = endpoint();
    // A longer episode: the drone whose agent never comes back holds until the time limit.
    let scenario = scenario_copy(
        &dir,
        "configs/scenarios/open-5.toml",
        "max_time_s = 90.0",
        "max_time_s = 150.0",
    );
    let n = 10u32;
    let killed = rearmost_two(&scenario, n as usize, 5);
    bin("agent", "agent"); // built before the sim-server starts waiting for agents
                           // A generous agent timeout: in lockstep a killed agent is noticed through its
                           // liveliness token at once; the timeout only guards against a stalled machine.
    let mut sim = Proc::start(
        sim_server(
            &scenario,
            swarm,
            &ep,
            &out,
            &[
                "--agents",
                "10",
                "--seed",
                "5",
                "--lockstep",
                "--agent-timeout-s",
                "10",
                // Lockstep runs at whatever pace the agents allow (a few thousand
                // ticks/s here); capped at 10× real time, the restarted agent has
                // about 14 s of episode to start and rejoin in, not 2.
                "--max-speed",
                "10",
            ],
        ),
        &dir,
        "sim-server",
    );
    let obs = Observer::connect(&ep, &keys);
    let mut agents: Vec<Proc> = (0..n)
        .map(|i| Proc::start(agent(i, swarm, &ep), &dir, &format!("agent-{i}")))
        .collect();
    obs.until_tick(LIMIT, 100);
    for &i in &killed {
        agents[i as usize].kill();
    }
    let mut failsafe: BTreeSet<u32> = BTreeSet::new();
    obs.until(LIMIT, "failsafe events of the killed drones", |h| {
        if let Heard::Event(e) = h {
            if e.kind == EventKindMsg::Failsafe {
                failsafe.insert(e.id);
            }
        }
        killed.iter().all(|i| failsafe.contains(i))
    });
    assert!(sim.running(), "the episode ended before the restart");
    let back = killed[0];
    agents[back as usize] = Proc::start(agent(back, swarm, &ep), &dir, "agent-restarted");
    obs.until(
        LIMIT,
        "the agent_rejoined event",
        |h| matches!(h, Heard::Event(e) if e.kind == EventKindMsg::AgentRejoined && e.id == back),
    );
    sim.wait_ok(LIMIT);
    for (i, a) in agents.iter_mut().enumerate() {
        if !killed[1..].contains(&(i as u32)) {
            a.wait_ok(Duration::from_secs(30)); // exits on the shutdown clock
        }
    }

    let j = json_line(&sim);
    assert_eq!(j["agents"], 10, "{j}");
    assert_eq!(j["failsafe_events"], 2, "{j}");
    // The cap held: 50 Hz ticks at no more than 10× real time.
    let ticks = j["ticks"].as_f64().expect("ticks");
    let wall = j["wall_s"].as_f64().expect("wall_s");
    assert!(
        wall >= ticks / 50.0 / 10.0,
        "{ticks} ticks in {wall} s is faster than --max-speed 10: {j}"
    );
    let ev = events(&out);
    let of_kind = |k: &str| -> Vec<u32> {
        ev.iter()
            .filter(|e| e.3 == k)
            .map(|e| e.2)
            .collect::<Vec<_>>()
    };
    let mut fs = of_kind("failsafe");
    fs.sort_unstable();
    assert_eq!(
        fs, killed,
        "failsafe exactly once for each killed drone: {ev:?}"
    );
    assert_eq!(of_kind("agent_rejoined"), [back], "{ev:?}");
    // The others flew on: each ended its episode normally, by arriving or by one of
    // the model's own terminal events, never by the failsafe or the time limit.
    for i in (0..n).filter(|i| !killed.contains(i)) {
        let mine: Vec<&str> = ev
            .iter()
            .filter(|e| e.2 == i)
            .map(|e| e.3.as_str())
            .collect();
        assert!(
            mine.contains(&"arrival"),
            "drone {i} did not arrive: {mine:?} (all events: {ev:?})"
        );
    }
    // The drone that never came back held its position until the time limit.
    assert!(
        !of_kind("arrival").contains(&killed[1]),
        "drone {} arrived without an agent",
        killed[1]
    );
}

/// Bad payloads for the setpoint keys: (key id, payload). None of them may be applied.
fn garbage(keys: &Keys) -> Vec<(String, Vec<u8>)> {
    let good = |id: u32, setpoint: SetpointKindMsg| SetpointMsg {
        episode: 0,
        tick: 0,
        id,
        setpoint,
    };
    let vel = SetpointKindMsg::Velocity {
        velocity_enu_m_s: [3.0, 0.0, 0.0],
        yaw: YawMsg::FollowVelocity,
    };
    let valid = good(0, vel).to_bytes();
    let mut wrong_version = valid.clone();
    wrong_version[2] = wire::WIRE_VERSION + 1;
    let mut bad_magic = valid.clone();
    bad_magic[0] = b'X';
    let mut unknown_tag = valid.clone();
    unknown_tag[20] = 7;
    let mut trailing = valid.clone();
    trailing.push(0);
    let wrong_kind = ClockMsg {
        episode: 0,
        tick: 0,
        time_s: 0.0,
        phase: ClockPhase::Running,
    }
    .to_bytes();
    let nan = good(
        1,
        SetpointKindMsg::Velocity {
            velocity_enu_m_s: [f64::NAN, 0.0, 0.0],
            yaw: YawMsg::FollowVelocity,
        },
    )
    .to_bytes();
    let attitude = good(
        2,
        SetpointKindMsg::Attitude {
            attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
            thrust_normalised: 0.5,
        },
    )
    .to_bytes();
    let yaw_angle = good(
        3,
        SetpointKindMsg::Velocity {
            velocity_enu_m_s: [1.0, 0.0, 0.0],
            yaw: YawMsg::Angle(1.0),
        },
    )
    .to_bytes();
    let k = |id: u32| keys.setpoint(id);
    vec![
        (k(0), b"\x00\xffgarbage, not a setpoint".to_vec()),
        (k(0), Vec::new()),
        (k(0), wrong_version),
        (k(1), wrong_kind),
        (k(2), bad_magic),
        (k(3), valid[..valid.len() - 3].to_vec()),
        (k(4), trailing),
        (k(4), unknown_tag),
        (k(1), nan),
        (k(2), attitude),
        (k(3), yaw_angle),
        (k(4), valid.clone()),             // id 0 on drone 4's key
        (k(99), good(99, vel).to_bytes()), // no such drone
    ]
}

#[test]
fn garbage_on_setpoint_keys_is_rejected_and_changes_nothing() {
    let dir = fresh_dir("zenoh-faults", "garbage");
    let out = dir.join("out");
    let swarm = "faults-garbage";
    let keys = Keys::with_default_prefix(swarm).expect("keys");
    let ep = endpoint();
    let scenario = "configs/scenarios/obstacles-5.toml";
    bin("agent", "agent"); // spawned from beside sim-server
    bin("trainer", "trainer");
    let mut sim = Proc::start(
        sim_server(
            scenario,
            swarm,
            &ep,
            &out,
            &[
                "--seed",
                "9",
                "--lockstep",
                // Paced, so the observer is subscribed before the episode ends (at full
                // speed on an idle machine it ran 2,012 ticks in 0.36 s, before tick 1
                // was seen); the trajectory is the same.
                "--max-speed",
                "10",
                "--spawn-agents",
                "--controller",
                "reynolds",
                "--agent-timeout-s",
                "30",
            ],
        ),
        &dir,
        "sim-server",
    );
    let obs = Observer::connect(&ep, &keys);
    obs.until_tick(LIMIT, 1);
    let bad = garbage(&keys);
    let t = Instant::now();
    let mut sent = 0u64;
    while sim.running() {
        assert!(t.elapsed() < LIMIT, "sim-server ran past {LIMIT:?}");
        for (key, payload) in &bad {
            obs.session
                .put(key.clone(), payload.clone())
                .encoding(wire::encoding())
                .wait()
                .expect("put garbage");
            sent += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    sim.wait_ok(LIMIT);
    let j = json_line(&sim);
    let rejected = j["rejected_setpoints"]
        .as_u64()
        .expect("rejected_setpoints");
    assert!(rejected > 0, "no garbage rejected (sent {sent}): {j}");
    assert!(rejected <= sent, "{rejected} rejected but {sent} sent");
    assert_eq!(j["failsafe_events"], 0, "{j}");

    // The same run in-process: identical files and metrics.
    let ref_out = dir.join("reference");
    let mut eval = Command::new(bin("trainer", "trainer"));
    eval.current_dir(root())
        .args(["eval", "--scenario", scenario, "--controller", "reynolds"])
        .args(["--episodes", "1", "--seed", "9", "--json", "--out"])
        .arg(&ref_out);
    let r = run_bounded(eval, LIMIT);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let e: serde_json::Value = serde_json::from_slice(&r.stdout).expect("trainer eval JSON");
    for f in ["episodes.csv", "final_positions.csv", "events.csv"] {
        let a = std::fs::read_to_string(out.join(f)).expect(f);
        let b = std::fs::read_to_string(ref_out.join(f)).expect(f);
        assert!(
            a == b,
            "{f} differs:\n--- with garbage\n{a}\n--- clean\n{b}"
        );
    }
    for k in [
        "success_rate",
        "collision_rate",
        "min_separation_m",
        "mean_return",
    ] {
        assert_eq!(j[k], e[k], "{k}");
    }
}

#[test]
fn agents_wait_for_a_restarted_sim_server_and_resume() {
    let dir = fresh_dir("zenoh-faults", "restart");
    let swarm = "faults-restart";
    let keys = Keys::with_default_prefix(swarm).expect("keys");
    let ep = endpoint();
    let scenario = "configs/scenarios/open-5.toml";
    let common = ["--seed", "2", "--lockstep", "--agent-timeout-s", "30"];
    bin("sim-server", "sim-server"); // built before the agents start
    bin("trainer", "trainer");
    // Agents first: nobody listens yet, they keep trying.
    let mut agents: Vec<Proc> = (0..5)
        .map(|i| Proc::start(agent(i, swarm, &ep), &dir, &format!("agent-{i}")))
        .collect();
    // The first server is capped at 10× real time so that it is still running when the
    // test kills it at tick 100 (uncapped it may finish the episode in 2 s).
    let first_args = [&common[..], &["--max-speed", "10"]].concat();
    let mut first = Proc::start(
        sim_server(scenario, swarm, &ep, &dir.join("first"), &first_args),
        &dir,
        "sim-server-1",
    );
    {
        let obs = Observer::connect(&ep, &keys);
        obs.until_tick(LIMIT, 100);
    }
    assert!(first.running(), "the first sim-server finished too early");
    first.kill();
    for a in &mut agents {
        assert!(
            a.running(),
            "{} died with the sim-server: {}",
            a.name,
            a.stderr()
        );
    }
    let out = dir.join("second");
    let mut second = Proc::start(
        sim_server(scenario, swarm, &ep, &out, &common),
        &dir,
        "sim-server-2",
    );
    second.wait_ok(LIMIT);
    for a in &mut agents {
        a.wait_ok(Duration::from_secs(30)); // exit on the second server's shutdown clock
    }
    let j = json_line(&second);
    assert_eq!(j["failsafe_events"], 0, "every agent came back: {j}");
    assert_eq!(j["agents"], 5);
    let ev = events(&out);
    assert!(
        ev.iter()
            .all(|e| e.3 != "failsafe" && e.3 != "agent_rejoined"),
        "{ev:?}"
    );
    // A clean episode: the same as in-process with the same seed.
    let ref_out = dir.join("reference");
    let mut eval = Command::new(bin("trainer", "trainer"));
    eval.current_dir(root())
        .args(["eval", "--scenario", scenario, "--controller", "reynolds"])
        .args(["--episodes", "1", "--seed", "2", "--json", "--out"])
        .arg(&ref_out);
    let r = run_bounded(eval, LIMIT);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for f in ["episodes.csv", "final_positions.csv"] {
        let a = std::fs::read_to_string(out.join(f)).expect(f);
        let b = std::fs::read_to_string(ref_out.join(f)).expect(f);
        assert!(
            a == b,
            "{f} differs:\n--- after restart\n{a}\n--- in-process\n{b}"
        );
    }
}

#[test]
fn bad_pacing_flags_are_refused_with_their_names() {
    let scenario = "configs/scenarios/open-5.toml";
    for (extra, says) in [
        (
            &["--max-speed", "0"][..],
            "--max-speed must be a positive number, got 0",
        ),
        (
            &["--max-speed", "nan"][..],
            "--max-speed must be a positive number",
        ),
        (&["--realtime", "--max-speed", "2"][..], "--max-speed"),
        (
            &["--speed=-1", "--realtime"][..],
            "--speed must be a positive number",
        ),
    ] {
        let mut c = Command::new(bin("sim-server", "sim-server"));
        c.current_dir(root())
            .args(["--scenario", scenario, "--listen", "tcp/127.0.0.1:9"])
            .args(extra);
        let r = run_bounded(c, LIMIT);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success(), "{extra:?} was accepted");
        assert!(err.contains(says), "{extra:?}: {err}");
    }
}
