//! `bridge-mavlink` end to end, against an independent PX4-like autopilot
//! (`tests/python/px4_like_autopilot.py`, pymavlink with MAVLINK20=1) on 127.0.0.1 and a real
//! Zenoh session opened here (a router listening on a free port, so the bridge and the
//! `bridge-mavlink command` tool reach each other through it).
//!
//! The autopilot records every MAVLink frame it receives as JSON lines; the test asserts on
//! those (ids, frame, type_mask, units and frames of the velocities, stream rate, command order
//! and retries, signing) and on what the bridge publishes on Zenoh, decoded with `wire`.
//!
//! Every child is killed when its guard drops; every wait has a hard limit.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde_json::Value;
use starling_tests::{bin, fresh_dir, python, root, run_bounded, Proc};
use wire::{
    cells, EventKindMsg, EventMsg, Keys, Mode, SessionOptions, SetpointKindMsg, SetpointMsg,
    StateBatchMsg, WireMsg, YawMsg,
};
use zenoh::Wait;

const LIMIT: Duration = Duration::from_secs(30);

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Samples received on one key expression: (key, payload, Unix time).
type Samples = Arc<Mutex<Vec<(String, Vec<u8>, f64)>>>;

/// The test's own Zenoh session: a router on 127.0.0.1.
struct Hub {
    rt: tokio::runtime::Runtime,
    session: zenoh::Session,
    endpoint: String,
    subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Hub {
    fn new() -> Hub {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("tokio runtime");
        let endpoint = format!("tcp/127.0.0.1:{}", wire::free_tcp_port());
        let opts = SessionOptions {
            mode: Mode::Router,
            ..SessionOptions::listening(&endpoint)
        };
        let session = rt.block_on(opts.open()).expect("zenoh session");
        Hub {
            rt,
            session,
            endpoint,
            subs: Vec::new(),
        }
    }

    fn collect(&mut self, key: String) -> Samples {
        let out: Samples = Arc::new(Mutex::new(Vec::new()));
        let o = Arc::clone(&out);
        let sub = self
            .session
            .declare_subscriber(key)
            .callback(move |s| {
                o.lock().expect("samples").push((
                    s.key_expr().as_str().to_string(),
                    s.payload().to_bytes().to_vec(),
                    unix_now(),
                ))
            })
            .wait()
            .expect("subscriber");
        self.subs.push(sub);
        out
    }

    fn put(&self, key: String, bytes: Vec<u8>) {
        self.session
            .put(key, bytes)
            .encoding(wire::encoding())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .expect("put");
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        self.subs.clear();
        let s = self.session.clone();
        let _ = self.rt.block_on(async move { s.close().await });
    }
}

fn autopilot(dir: &Path, name: &str, port: u16, extra: &[&str]) -> (Proc, PathBuf) {
    let py = python(&["pymavlink"]);
    let out = dir.join(format!("{name}.jsonl"));
    let mut c = Command::new(py);
    c.env("MAVLINK20", "1")
        .arg(root().join("tests/python/px4_like_autopilot.py"))
        .args(["--port", &port.to_string(), "--duration-s", "300"])
        .arg("--out")
        .arg(&out)
        .args(extra);
    let mut p = Proc::start(c, dir, name);
    wait_for(&mut p, "READY", |p| p.stderr().contains("READY"));
    (p, out)
}

fn bridge(dir: &Path, name: &str, args: &[&str]) -> Proc {
    let mut c = Command::new(bin("bridge-mavlink", "bridge-mavlink"));
    c.args(args);
    Proc::start(c, dir, name)
}

/// Waits (bounded) until `cond` holds for `p`, failing early if it exits.
fn wait_for(p: &mut Proc, what: &str, cond: impl Fn(&Proc) -> bool) {
    let t = Instant::now();
    while !cond(p) {
        if !p.running() {
            panic!(
                "{} exited while waiting for {what}; stderr:\n{}",
                p.name,
                p.stderr()
            );
        }
        assert!(
            t.elapsed() < LIMIT,
            "{}: no {what} within {LIMIT:?}; stderr:\n{}",
            p.name,
            p.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_until(what: &str, cond: impl Fn() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < LIMIT, "no {what} within {LIMIT:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn records(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn of<'a>(recs: &'a [Value], msg: &str) -> Vec<&'a Value> {
    recs.iter().filter(|r| r["msg"] == msg).collect()
}

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

fn commands(recs: &[Value], command: u64) -> Vec<&Value> {
    of(recs, "COMMAND_LONG")
        .into_iter()
        .filter(|r| r["command"].as_u64() == Some(command))
        .collect()
}

/// SIGTERM, then wait for a clean exit (the bridge prints its summary).
fn terminate(p: &mut Proc) {
    let st = Command::new("kill")
        .args(["-TERM", &p.child.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success());
    p.wait_ok(Duration::from_secs(10));
}

fn setpoint(id: u32, tick: u64, v: [f64; 3], yaw: YawMsg) -> Vec<u8> {
    SetpointMsg {
        episode: 0,
        tick,
        id,
        setpoint: SetpointKindMsg::Velocity {
            velocity_enu_m_s: v,
            yaw,
        },
    }
    .to_bytes()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-5
}

/// The PX4 sequence, the setpoint stream and the state publication, with one rejected ARM.
#[test]
fn px4_offboard_sequence_setpoints_and_states() {
    let dir = fresh_dir("mavlink-bridge", "sequence");
    bin("bridge-mavlink", "bridge-mavlink"); // built before any autopilot clock starts
    let keys = Keys::new("starling", "mb-seq").expect("keys");
    let mut hub = Hub::new();
    let states = hub.collect(keys.cell_state_all());
    let events = hub.collect(keys.event_all());
    let port = wire::free_udp_ports(1);
    let (_ap, log) = autopilot(
        &dir,
        "autopilot",
        port,
        &[
            "--reject-arms",
            "1",
            "--start-ned",
            "3,4,0",
            "--yaw-deg",
            "30",
        ],
    );
    let udpin = format!("udpin:127.0.0.1:{port}");
    let mcap = dir.join("uav2.mcap");
    let mut br = bridge(
        &dir,
        "bridge",
        &[
            "--record",
            mcap.to_str().expect("utf-8 path"),
            "--uav",
            "2",
            "--swarm",
            "mb-seq",
            "--mavlink",
            &udpin,
            "--connect",
            &hub.endpoint,
            "--cell-side",
            "10",
            "--arm",
            "--takeoff-alt",
            "1",
            "--origin-enu",
            "100,-50,0",
            "--agent-land-s",
            "2",
        ],
    );
    wait_for(&mut br, "the start of the mission", |p| {
        p.stderr().contains("started")
    });

    // The agent: 1.5 s of setpoints at 10 Hz, plus garbage that must be rejected.
    let good = [1.0, 2.0, 0.5];
    let sk = keys.setpoint(2);
    hub.put(
        sk.clone(),
        setpoint(2, wire::READY_TICK, [0.0; 3], YawMsg::FollowVelocity),
    );
    hub.put(
        sk.clone(),
        setpoint(2, 1, [50.0, 0.0, 0.0], YawMsg::Rate(0.0)),
    );
    hub.put(
        sk.clone(),
        setpoint(3, 1, [3.0, 0.0, 0.0], YawMsg::Rate(0.0)),
    );
    hub.put(sk.clone(), vec![0x53, 0x54, 1, 3, 0]);
    let t_agent0 = unix_now();
    for k in 0..15 {
        hub.put(sk.clone(), setpoint(2, k + 2, good, YawMsg::Rate(0.2)));
        std::thread::sleep(Duration::from_millis(100));
    }
    let t_agent_end = unix_now();
    // Silent agent: hold after 0.5 s, land after 2 s.
    wait_until("NAV_LAND at the autopilot", || {
        !commands(&records(&log), 21).is_empty()
    });
    std::thread::sleep(Duration::from_millis(300));
    terminate(&mut br);
    let summary = br.stdout();
    assert!(
        summary.contains("bridge-mavlink uav 2: setpoints sent"),
        "{summary}"
    );
    assert!(summary.contains("rejected setpoints 3"), "{summary}");

    let recs = records(&log);
    // The bridge's heartbeat: onboard controller, no autopilot, system 245, component 191.
    let hbs = of(&recs, "HEARTBEAT");
    assert!(hbs.len() >= 2, "{} heartbeats", hbs.len());
    for h in &hbs {
        assert_eq!(
            (h["src_sys"].as_u64(), h["src_comp"].as_u64()),
            (Some(245), Some(191))
        );
        assert_eq!(
            (h["type"].as_u64(), h["autopilot"].as_u64()),
            (Some(18), Some(8))
        );
    }
    let sps = of(&recs, "SET_POSITION_TARGET_LOCAL_NED");
    assert!(sps.len() > 60, "{} setpoints", sps.len());
    for s in &sps {
        assert_eq!(
            (s["src_sys"].as_u64(), s["src_comp"].as_u64()),
            (Some(245), Some(191))
        );
        assert_eq!(
            (s["target_system"].as_u64(), s["target_component"].as_u64()),
            (Some(1), Some(1))
        );
        assert_eq!(
            s["coordinate_frame"].as_u64(),
            Some(1),
            "MAV_FRAME_LOCAL_NED"
        );
        // Velocity + yaw rate (the agent's setpoints), velocity + the followed yaw (the
        // pre-stream and the climb, which follow the velocity), or a position hold (position +
        // yaw: before the agent's first setpoint).
        match s["type_mask"].as_u64() {
            Some(0x05C7) | Some(0x09C7) => {
                let v = (f(s, "vx").powi(2) + f(s, "vy").powi(2) + f(s, "vz").powi(2)).sqrt();
                assert!(v <= 15.0, "a rejected setpoint was sent: {s}");
                assert!(f(s, "yaw").is_finite(), "{s}");
            }
            Some(0x09F8) => assert!(f(s, "z") < -0.5, "a hold in the air: {s}"),
            m => panic!("type_mask {m:?}: {s}"),
        }
    }
    // Order: ARM rejected, retried with confirmation 1 and accepted, then OFFBOARD once the
    // stream has run for more than 1 s.
    let arms = commands(&recs, 400);
    assert!(arms.len() >= 2, "{arms:?}");
    assert_eq!(
        arms[0]["answered"].as_u64(),
        Some(1),
        "first ARM TEMPORARILY_REJECTED"
    );
    assert_eq!(
        (
            arms[1]["answered"].as_u64(),
            arms[1]["confirmation"].as_u64()
        ),
        (Some(0), Some(1))
    );
    assert_eq!(f(arms[1], "param1"), 1.0);
    let modes = commands(&recs, 176);
    assert!(!modes.is_empty());
    let m = modes[0];
    assert_eq!(
        (f(m, "param1"), f(m, "param2"), f(m, "param3")),
        (1.0, 6.0, 0.0)
    );
    assert_eq!(
        m["answered"].as_u64(),
        Some(0),
        "OFFBOARD accepted at the first request"
    );
    assert_eq!(
        (m["target_system"].as_u64(), m["target_component"].as_u64()),
        (Some(1), Some(1))
    );
    let t_first_sp = f(sps[0], "t");
    assert!(
        f(m, "t") - t_first_sp > 1.0,
        "setpoints streamed only {:.2} s before OFFBOARD",
        f(m, "t") - t_first_sp
    );
    assert!(f(arms[0], "t") - t_first_sp > 1.0);
    assert!(
        f(arms[1], "t") < f(m, "t"),
        "ARM accepted before the mode request"
    );
    // Rate: ≥ 20 Hz, no gap, from the first setpoint to the landing.
    let land = commands(&recs, 21)[0];
    let t_land = f(land, "t");
    let streamed: Vec<f64> = sps
        .iter()
        .map(|s| f(s, "t"))
        .filter(|t| *t <= t_land)
        .collect();
    let rate = (streamed.len() - 1) as f64 / (streamed[streamed.len() - 1] - streamed[0]);
    assert!(rate >= 20.0, "stream rate {rate:.1} Hz");
    let gap = streamed.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(gap < 0.25, "a {gap:.3} s gap in the stream");
    assert!(
        sps.iter().all(|s| f(s, "t") <= t_land + 0.1),
        "streaming stopped when landing"
    );
    // The climb (1 m/s up = vz −1 NED) after OFFBOARD, before the agent.
    let climb: Vec<&&Value> = sps
        .iter()
        .filter(|s| close(f(s, "vz"), -1.0) && f(s, "vx") == 0.0)
        .collect();
    assert!(!climb.is_empty(), "no climb setpoint");
    assert!(f(climb[0], "t") > f(m, "t"));
    // The agent's ENU (1, 2, 0.5) m/s, 0.2 rad/s CCW = NED (2, 1, −0.5), yaw rate −0.2.
    let agent: Vec<&&Value> = sps
        .iter()
        .filter(|s| close(f(s, "vx"), 2.0) && close(f(s, "vy"), 1.0) && close(f(s, "vz"), -0.5))
        .collect();
    assert!(
        agent.len() > 20,
        "{} agent setpoints forwarded",
        agent.len()
    );
    for s in &agent {
        assert!(close(f(s, "yaw_rate"), -0.2), "{s}");
        assert!(
            f(s, "t") >= t_agent0 && f(s, "t") <= t_agent_end + 0.8,
            "{s}"
        );
    }
    // Agent silence: a position hold (position + yaw) after the hold timeout, one point
    // for the whole hold, then NAV_LAND.
    let t_last_agent = f(agent[agent.len() - 1], "t");
    let after: Vec<&&Value> = sps.iter().filter(|s| f(s, "t") > t_last_agent).collect();
    assert!(!after.is_empty());
    let held: Vec<&&&Value> = after
        .iter()
        .filter(|s| s["type_mask"].as_u64() == Some(0x09F8))
        .collect();
    assert!(
        !held.is_empty(),
        "a position hold after the agent went silent"
    );
    let p0 = (f(held[0], "x"), f(held[0], "y"), f(held[0], "z"));
    assert!(held.iter().all(|s| (f(s, "x"), f(s, "y"), f(s, "z")) == p0));
    assert!(after.iter().all(|s| s["type_mask"].as_u64() == Some(0x09F8)
        || (f(s, "vx") == 0.0 && f(s, "vy") == 0.0 && f(s, "vz") == 0.0)));
    let silent = t_land - t_agent_end;
    assert!(
        (1.5..3.5).contains(&silent),
        "landed {silent:.2} s after the agent went silent"
    );
    assert_eq!(
        (land["src_sys"].as_u64(), land["target_system"].as_u64()),
        (Some(245), Some(1))
    );

    // States: ENU batches of one on the right cell key.
    let states = states.lock().expect("states").clone();
    assert!(states.len() > 50, "{} states", states.len());
    let mut flying = false;
    for (key, bytes, _) in &states {
        let b = StateBatchMsg::decode(bytes).expect("state batch");
        assert_eq!(b.states.len(), 1);
        let s = &b.states[0];
        assert_eq!(s.id, 2);
        assert_eq!(
            b.cell,
            cells::cell_of(s.position_enu_m[0], s.position_enu_m[1], 10.0)
        );
        assert_eq!(*key, keys.cell_state(b.cell.0, b.cell.1));
        flying |= s.flying;
    }
    assert!(flying, "never flying although armed and in the air");
    let first = StateBatchMsg::decode(&states[0].1).expect("state");
    let s = &first.states[0];
    // NED (3, 4, 0) from the origin ENU (100, −50, 0) = ENU (104, −47, 0), cell (10, −5).
    assert_eq!(s.position_enu_m, [104.0, -47.0, 0.0]);
    assert_eq!(first.cell, (10, -5));
    assert!(!s.flying);
    // NED yaw 30° (clockwise from north) = ENU yaw 60°: q = (cos 30°, 0, 0, sin 30°).
    let (c30, s30) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    for (g, w) in s.attitude_wxyz.iter().zip([c30, 0.0, 0.0, s30]) {
        assert!((g - w).abs() < 1e-6, "{:?}", s.attitude_wxyz);
    }
    // FRD rates (0.1, 0.2, 0.3) = FLU (0.1, −0.2, −0.3).
    for (g, w) in s.angular_velocity_flu_rad_s.iter().zip([0.1, -0.2, -0.3]) {
        assert!((g - w).abs() < 1e-6, "{:?}", s.angular_velocity_flu_rad_s);
    }
    // Events.
    let kinds: Vec<EventKindMsg> = events
        .lock()
        .expect("events")
        .iter()
        .map(|(k, b, _)| {
            assert_eq!(*k, keys.event(2));
            EventMsg::decode(b).expect("event").kind
        })
        .collect();
    for k in [
        EventKindMsg::ModeChanged,
        EventKindMsg::Armed,
        EventKindMsg::Failsafe,
    ] {
        assert!(kinds.contains(&k), "no {k:?} in {kinds:?}");
    }

    // The vehicle's recording (`--record uav2.mcap`), read by the Python `mcap` package:
    // every state published on Zenoh, every setpoint the autopilot received, the log.
    let rec = read_vehicle_mcap(&mcap);
    for (topic, schema) in [
        ("/vehicles", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/bridge/log", "foxglove.Log"),
        ("/starling/vehicle/state", "starling.VehicleState"),
        ("/starling/vehicle/setpoint", "starling.VehicleSetpoint"),
    ] {
        let ch = &rec["channels"][topic];
        assert_eq!(ch["schema"], schema, "{topic}: {ch}");
        // Foxglove's schemas in protobuf (decoded through the file's descriptors),
        // Starling's own in JSON.
        let (msg, sch) = if schema.starts_with("foxglove.") {
            ("protobuf", "protobuf")
        } else {
            ("json", "jsonschema")
        };
        assert_eq!(ch["message_encoding"], msg, "{topic}");
        assert_eq!(ch["schema_encoding"], sch, "{topic}");
        assert_eq!(ch["count"], ch["summary_count"], "{topic}");
    }
    assert_eq!(rec["metadata"]["uav"], "2");
    assert_eq!(rec["metadata"]["mavlink"], udpin.as_str());
    let rstates = rec["states"].as_array().expect("states");
    let arr = |v: &Value| -> Vec<f64> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect()
    };
    // Exactly the published states (stamp and position bit for bit), in order; the
    // recording may hold a few more (a state the bridge made while a put was dropped).
    let mut at = 0;
    for (_, bytes, _) in &states {
        let b = StateBatchMsg::decode(bytes).expect("state batch");
        let s = &b.states[0];
        let found = rstates[at..].iter().position(|r| {
            r["stamp_s"].as_f64() == Some(s.stamp_s)
                && arr(&r["position_enu_m"]) == s.position_enu_m
                && arr(&r["attitude_wxyz"]) == s.attitude_wxyz
                && r["flying"].as_bool() == Some(s.flying)
                && r["tick"].as_u64() == Some(b.tick)
        });
        let k = found.unwrap_or_else(|| panic!("published state {s:?} not recorded after #{at}"));
        at += k + 1;
    }
    assert!(
        rstates.len() <= states.len() + 5,
        "{} recorded, {} published",
        rstates.len(),
        states.len()
    );
    // Every setpoint the autopilot received (UDP on loopback: none lost), in ENU.
    let rsps = rec["setpoints"].as_array().expect("setpoints");
    let n_sps = sps.len() as i64;
    assert!(
        (rsps.len() as i64 - n_sps).abs() <= 1,
        "{} recorded, {n_sps} received",
        rsps.len()
    );
    let agent_rec = rsps
        .iter()
        .filter(|r| {
            r["kind"] == "velocity"
                && arr(&r["velocity_enu_m_s"])
                    .iter()
                    .zip([1.0, 2.0, 0.5])
                    .all(|(a, b)| close(*a, b))
                && r["yaw_rate_rad_s"].as_f64().is_some_and(|y| close(y, 0.2))
        })
        .count();
    assert_eq!(agent_rec, agent.len(), "the agent's setpoints, ENU");
    // The hold, in the swarm frame: local NED (x, y, z) from the origin (100, −50, 0).
    let holds: Vec<&Value> = rsps.iter().filter(|r| r["kind"] == "position").collect();
    assert!(!holds.is_empty());
    let hp = arr(&holds[holds.len() - 1]["position_enu_m"]);
    let want = [100.0 + p0.1, -50.0 + p0.0, -p0.2];
    for (g, w) in hp.iter().zip(want) {
        assert!((g - w).abs() < 1e-4, "hold {hp:?}, autopilot's {p0:?}");
    }
    let logs = rec["logs"].as_array().expect("logs");
    assert!(
        logs.iter()
            .any(|l| l["message"] == "event Armed" && l["level"] == 2 && l["name"] == "uav2"),
        "{logs:?}"
    );
    assert!(
        logs.iter()
            .any(|l| l["message"] == "event Failsafe" && l["level"] == 3),
        "the agent-silence failsafe as a warning: {logs:?}"
    );
    let tf = &rec["last_tf"];
    assert_eq!(tf["child_frame_id"], "uav2");
    assert_eq!(tf["parent_frame_id"], "world");
    // ... and the telemetry log beside it.
    let frames = read_tlog(&dir.join("uav2.tlog"), None);
    assert!(
        of(&frames, "SET_POSITION_TARGET_LOCAL_NED").len() as i64 >= n_sps - 1,
        "tlog"
    );
    assert!(
        br.stderr().contains(&format!(
            "recorded {} states, {} setpoints",
            rstates.len(),
            rsps.len()
        )),
        "{}",
        br.stderr()
    );
}

/// A vehicle's MCAP recording as the Python `mcap` package reads it
/// (`tests/python/read_vehicle_mcap.py`).
fn read_vehicle_mcap(path: &Path) -> Value {
    assert!(path.exists(), "no {}", path.display());
    let mut c = Command::new(python(&["mcap", "mcap_protobuf", "cbor2"]));
    c.arg(root().join("tests/python/read_vehicle_mcap.py"))
        .arg(path);
    let out = run_bounded(c, LIMIT);
    assert!(
        out.status.success(),
        "read_vehicle_mcap.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

/// Two vehicles in one process (`--vehicles`); one `bridge-mavlink command land` for the
/// whole swarm reaches both autopilots while the command tool is still running.
#[test]
fn land_command_reaches_every_bridge_of_the_swarm() {
    let dir = fresh_dir("mavlink-bridge", "land");
    bin("bridge-mavlink", "bridge-mavlink"); // built before any autopilot clock starts
    let hub = Hub::new();
    let (p0, p1) = (wire::free_udp_ports(1), wire::free_udp_ports(1));
    let (_a0, log0) = autopilot(&dir, "ap0", p0, &["--sysid", "1", "--start-ned", "0,0,-6"]);
    let (_a1, log1) = autopilot(&dir, "ap1", p1, &["--sysid", "2", "--start-ned", "0,0,-6"]);
    let vehicles = dir.join("vehicles.toml");
    std::fs::write(
        &vehicles,
        format!(
            "[[vehicle]]\nuav = 0\nmavlink = \"udpin:127.0.0.1:{p0}\"\n\n\
             [[vehicle]]\nuav = 1\nmavlink = \"udpin:127.0.0.1:{p1}\"\norigin_enu = [4.0, 0.0, 0.0]\n"
        ),
    )
    .expect("vehicles file");
    let v = vehicles.to_string_lossy().to_string();
    // The bridge process also listens, and the command tool connects to it directly: a
    // peer → router → peer path (the hub, gossip off) did not deliver the command here.
    let direct = format!("tcp/127.0.0.1:{}", wire::free_tcp_port());
    let mut br = bridge(
        &dir,
        "bridge",
        &[
            "--vehicles",
            &v,
            "--swarm",
            "mb-land",
            "--connect",
            &hub.endpoint,
            "--listen",
            &direct,
            "--cell-side",
            "10",
            "--arm",
            "--takeoff-alt",
            "5",
        ],
    );
    wait_for(&mut br, "both missions", |p| {
        let e = p.stderr();
        e.contains("uav 0: started: forwarding") && e.contains("uav 1: started: forwarding")
    });
    let t0 = unix_now();
    let mut cmd = Command::new(bin("bridge-mavlink", "bridge-mavlink"));
    cmd.args([
        "command",
        "land",
        "--swarm",
        "mb-land",
        "--connect",
        &direct,
    ]);
    let out = run_bounded(cmd, LIMIT);
    let t1 = unix_now();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    wait_until("NAV_LAND at both autopilots", || {
        !commands(&records(&log0), 21).is_empty() && !commands(&records(&log1), 21).is_empty()
    });
    for (log, sys) in [(&log0, 1), (&log1, 2)] {
        let recs = records(log);
        let land = commands(&recs, 21)[0];
        let t = f(land, "t");
        assert!(
            t >= t0 && t <= t1 + 0.2,
            "NAV_LAND at {:.3} s, command tool ran {:.3}..{:.3} s",
            t - t0,
            0.0,
            t1 - t0
        );
        assert_eq!(land["target_system"].as_u64(), Some(sys));
        assert_eq!(land["answered"].as_u64(), Some(0));
        let sps = of(&recs, "SET_POSITION_TARGET_LOCAL_NED");
        assert!(sps.iter().all(|s| s["target_system"].as_u64() == Some(sys)));
    }
    terminate(&mut br);
    let summary = br.stdout();
    assert!(
        summary.contains("uav 0: setpoints sent") && summary.contains("uav 1: setpoints sent"),
        "{summary}"
    );
}

/// MAVLink 2 signing: the right key flies, a wrong key is never accepted; a key file of the
/// wrong length is refused.
#[test]
fn signing_right_key_flies_wrong_key_is_ignored() {
    let dir = fresh_dir("mavlink-bridge", "signing");
    bin("bridge-mavlink", "bridge-mavlink"); // built before any autopilot clock starts
    let keys = Keys::new("starling", "mb-sign").expect("keys");
    let mut hub = Hub::new();
    let states = hub.collect(keys.cell_state_all());
    let (k1, k2, short) = (
        dir.join("k1.key"),
        dir.join("k2.key"),
        dir.join("short.key"),
    );
    std::fs::write(&k1, (0u8..32).collect::<Vec<u8>>()).expect("key");
    std::fs::write(&k2, (100u8..132).collect::<Vec<u8>>()).expect("key");
    std::fs::write(&short, [1u8; 31]).expect("key");
    let s = |p: &PathBuf| p.to_string_lossy().to_string();

    // A 31-byte key: a clear error naming the file.
    let mut c = Command::new(bin("bridge-mavlink", "bridge-mavlink"));
    c.args([
        "--uav",
        "0",
        "--mavlink",
        "udpin:127.0.0.1:9",
        "--signing-key",
        &s(&short),
    ]);
    let out = run_bounded(c, LIMIT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("short.key") && err.contains("31 bytes") && err.contains("32"),
        "{err}"
    );

    let (p0, p1) = (wire::free_udp_ports(1), wire::free_udp_ports(1));
    let (good_sent, tlog0, tlog1) = (
        dir.join("ap-good-sent.jsonl"),
        dir.join("uav0.tlog"),
        dir.join("uav1.tlog"),
    );
    let (_a0, good_log) = autopilot(
        &dir,
        "ap-good",
        p0,
        &[
            "--signing-key",
            &s(&k1),
            "--start-ned",
            "0,0,-6",
            "--sent-out",
            &s(&good_sent),
        ],
    );
    let (_a1, bad_log) = autopilot(
        &dir,
        "ap-bad",
        p1,
        &["--signing-key", &s(&k2), "--start-ned", "0,0,-6"],
    );
    let vehicles = dir.join("vehicles.toml");
    std::fs::write(
        &vehicles,
        format!(
            "[[vehicle]]\nuav = 0\nmavlink = \"udpin:127.0.0.1:{p0}\"\nrecord = {:?}\n\n\
             [[vehicle]]\nuav = 1\nmavlink = \"udpin:127.0.0.1:{p1}\"\nrecord = {:?}\n",
            s(&tlog0),
            s(&tlog1)
        ),
    )
    .expect("vehicles file");
    let t_start = unix_now();
    let mut br = bridge(
        &dir,
        "bridge",
        &[
            "--vehicles",
            &s(&vehicles),
            "--signing-key",
            &s(&k1),
            "--swarm",
            "mb-sign",
            "--connect",
            &hub.endpoint,
            "--cell-side",
            "10",
            "--arm",
            "--takeoff-alt",
            "5",
        ],
    );
    wait_for(&mut br, "the signed mission", |p| {
        p.stderr().contains("uav 0: started: forwarding")
    });
    std::thread::sleep(Duration::from_secs(2));
    terminate(&mut br);
    let window = unix_now() - t_start;

    // Right key: every frame from the bridge signed and verified; it armed and streamed.
    let good = records(&good_log);
    assert!(of(&good, "BAD_SIGNATURE").is_empty());
    let from_bridge: Vec<&Value> = good
        .iter()
        .filter(|r| r["src_sys"].as_u64() == Some(245))
        .collect();
    assert!(from_bridge.len() > 30);
    assert!(
        from_bridge.iter().all(|r| r["signed"] == true),
        "an unsigned frame"
    );
    assert!(
        !commands(&good, 400).is_empty(),
        "no ARM with the right key"
    );
    assert!(of(&good, "SET_POSITION_TARGET_LOCAL_NED").len() > 30);
    // The bridge accepted the autopilot's signed frames: states of uav 0 on Zenoh.
    let ids: Vec<u32> = states
        .lock()
        .expect("states")
        .iter()
        .map(|(_, b, _)| StateBatchMsg::decode(b).expect("batch").states[0].id)
        .collect();
    assert!(
        ids.iter().filter(|i| **i == 0).count() > 20,
        "no states from the signed vehicle"
    );

    // Wrong key: the bridge never learned that autopilot — no state, no stream (only its 1 Hz
    // heartbeat arrives, and fails the autopilot's signature check).
    assert!(
        !ids.contains(&1),
        "states published from a vehicle with the wrong key"
    );
    let bad = records(&bad_log);
    assert!(
        bad.iter().all(|r| r["src_sys"].as_u64() != Some(245)),
        "a frame passed with the wrong key"
    );
    let n_bad = of(&bad, "BAD_SIGNATURE").len();
    assert!(
        n_bad >= 1,
        "the bridge's frames never reached the wrong-key autopilot"
    );
    assert!(
        (n_bad as f64) <= window + 2.0,
        "{n_bad} frames in {window:.1} s: the bridge streamed setpoints"
    );
    assert!(
        !br.stderr().contains("uav 1: autopilot found"),
        "{}",
        br.stderr()
    );

    // The telemetry logs, read by pymavlink's own tlog reader, which verifies every
    // signature with the right key.
    let t_end = unix_now();
    let log0 = read_tlog(&tlog0, Some(&k1));
    assert!(!log0.is_empty() && of(&log0, "BAD_DATA").is_empty());
    assert!(
        log0.iter().all(|r| r["signed"] == true),
        "an unsigned frame"
    );
    let stamps: Vec<f64> = log0.iter().map(|r| f(r, "t")).collect();
    assert!(
        stamps.windows(2).all(|w| w[0] <= w[1]),
        "stamps out of order"
    );
    assert!(t_start - 1.0 <= stamps[0] && stamps[stamps.len() - 1] <= t_end);
    let key = |r: &Value| {
        (
            r["msg"].as_str().unwrap_or("").to_owned(),
            r["seq"].as_u64(),
        )
    };
    // What the bridge sent is exactly what the autopilot received from it, in order.
    let logged_sent: Vec<_> = log0
        .iter()
        .filter(|r| r["src_sys"].as_u64() == Some(245))
        .map(key)
        .collect();
    // (Read again: the autopilot may have taken the last frames after the first read.)
    let received: Vec<_> = records(&good_log)
        .iter()
        .filter(|r| r["src_sys"].as_u64() == Some(245))
        .map(key)
        .collect();
    assert!(received.len() > 30);
    assert_eq!(logged_sent, received, "the log's bridge frames");
    // What the bridge received is a contiguous run of what the autopilot sent (it sent
    // before the bridge listened and after it stopped).
    let logged_received: Vec<_> = log0
        .iter()
        .filter(|r| r["src_sys"].as_u64() == Some(1))
        .map(key)
        .collect();
    let sent: Vec<_> = records(&good_sent).iter().map(key).collect();
    assert!(logged_received.len() > 100, "{}", logged_received.len());
    assert!(
        sent.windows(logged_received.len())
            .any(|w| w == logged_received.as_slice()),
        "the log's autopilot frames are not a run of the {} it sent",
        sent.len()
    );
    for m in [
        "HEARTBEAT",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "COMMAND_ACK",
    ] {
        assert!(logged_received.iter().any(|(k, _)| k == m), "no {m} logged");
    }
    // Wrong key: every frame from that autopilot was dropped, so none is logged; what the
    // bridge sent it (heartbeats) is, one for each bad signature it counted.
    let log1 = read_tlog(&tlog1, None);
    assert!(log1.iter().all(|r| r["src_sys"].as_u64() == Some(245)));
    assert_eq!(of(&log1, "HEARTBEAT").len(), log1.len());
    let n_bad = of(&records(&bad_log), "BAD_SIGNATURE").len();
    assert_eq!(log1.len(), n_bad, "one logged heartbeat per bad signature");
    assert!(br.stderr().contains(&format!(
        "recorded {} MAVLink frames in {}",
        log0.len(),
        tlog0.display()
    )));
}

/// A telemetry log as pymavlink reads it (`tests/python/read_tlog.py`): one record a frame.
fn read_tlog(path: &Path, key: Option<&Path>) -> Vec<Value> {
    assert!(path.exists(), "no {}", path.display());
    let mut c = Command::new(python(&["pymavlink"]));
    c.arg(root().join("tests/python/read_tlog.py")).arg(path);
    if let Some(k) = key {
        c.arg("--signing-key").arg(k);
    }
    let out = run_bounded(c, LIMIT);
    assert!(
        out.status.success(),
        "read_tlog.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

/// Heartbeats stop: LinkLost, streaming stops; after the relink the old agent setpoint is
/// not replayed.
#[test]
fn link_loss_stops_streaming_and_never_replays_an_old_setpoint() {
    let dir = fresh_dir("mavlink-bridge", "linkloss");
    bin("bridge-mavlink", "bridge-mavlink"); // built before any autopilot clock starts
    let keys = Keys::new("starling", "mb-link").expect("keys");
    let mut hub = Hub::new();
    let events = hub.collect(keys.event_all());
    let port = wire::free_udp_ports(1);
    let (_ap, log) = autopilot(
        &dir,
        "autopilot",
        port,
        &[
            "--start-ned",
            "0,0,-6",
            "--silent-at",
            "6",
            "--silent-for",
            "3.5",
        ],
    );
    let t_ap = unix_now();
    let udpin = format!("udpin:127.0.0.1:{port}");
    let mut br = bridge(
        &dir,
        "bridge",
        &[
            "--uav",
            "0",
            "--swarm",
            "mb-link",
            "--mavlink",
            &udpin,
            "--connect",
            &hub.endpoint,
            "--cell-side",
            "10",
            "--arm",
            "--takeoff-alt",
            "5",
            "--link-timeout-s",
            "1.5",
            "--agent-hold-s",
            "30",
            "--agent-land-s",
            "60",
        ],
    );
    wait_for(&mut br, "the start of the mission", |p| {
        p.stderr().contains("started")
    });
    assert!(
        unix_now() - t_ap < 5.0,
        "too slow to start before the planned silence"
    );
    // 1 m/s east = NED vy 1.
    for k in 0..5 {
        hub.put(
            keys.setpoint(0),
            setpoint(0, k, [1.0, 0.0, 0.0], YawMsg::Rate(0.0)),
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let has_link_lost = || {
        events.lock().expect("events").iter().any(|(_, b, _)| {
            EventMsg::decode(b)
                .map(|e| e.kind == EventKindMsg::LinkLost)
                .unwrap_or(false)
        })
    };
    wait_until("LinkLost", has_link_lost);
    wait_for(&mut br, "the relink", |p| {
        p.stderr().matches("autopilot found").count() >= 2
    });
    std::thread::sleep(Duration::from_secs(2));
    terminate(&mut br);

    let recs = records(&log);
    let sps = of(&recs, "SET_POSITION_TARGET_LOCAL_NED");
    let silence_end = t_ap + 6.0 + 3.5;
    let east = |s: &&Value| close(f(s, "vy"), 1.0) && f(s, "vx") == 0.0;
    assert!(
        sps.iter().any(|s| f(s, "t") < silence_end - 3.5 && east(s)),
        "agent setpoint never forwarded"
    );
    let after: Vec<&&Value> = sps
        .iter()
        .filter(|s| f(s, "t") > silence_end + 0.1)
        .collect();
    assert!(
        after.len() > 20,
        "streaming did not resume after the relink"
    );
    assert!(
        !after.iter().any(|s| east(s)),
        "the setpoint from before the loss was replayed"
    );
    assert!(after
        .iter()
        .all(|s| f(s, "vx") == 0.0 && f(s, "vy") == 0.0 && f(s, "vz") == 0.0));
    let ts: Vec<f64> = sps.iter().map(|s| f(s, "t")).collect();
    let gap = ts.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(
        gap > 1.0,
        "streaming never stopped during the link loss (largest gap {gap:.2} s)"
    );
}

/// The vehicles file is strict: an unknown key fails with the file and the key named.
#[test]
fn vehicles_file_rejects_unknown_keys() {
    let dir = fresh_dir("mavlink-bridge", "config");
    bin("bridge-mavlink", "bridge-mavlink"); // built before any autopilot clock starts
    let path = dir.join("typo.toml");
    std::fs::write(
        &path,
        "[[vehicle]]\nuav = 0\nmavlink = \"udpin:127.0.0.1:14540\"\norign_enu = [0.0, 0.0, 0.0]\n",
    )
    .expect("file");
    let mut c = Command::new(bin("bridge-mavlink", "bridge-mavlink"));
    c.arg("--vehicles").arg(&path);
    let out = run_bounded(c, LIMIT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("typo.toml") && err.contains("orign_enu"),
        "{err}"
    );
    // The command tool: an unknown command is refused before anything is published.
    let mut c = Command::new(bin("bridge-mavlink", "bridge-mavlink"));
    c.args(["command", "explode", "--swarm", "x"]);
    let out = run_bounded(c, LIMIT);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("expected arm, takeoff, start, hold or land")
    );
}
