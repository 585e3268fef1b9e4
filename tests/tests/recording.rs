//! Recordings (`--record FILE.mcap`) against an independent reader and against the run
//! they record: the Python `mcap` package reads the channels, schemas and message
//! counts and decodes the final poses, which must equal `final_positions.csv`; `trainer
//! replay` recomputes the metrics and outputs of the run exactly.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, csv_rows, fresh_dir, python, root, run_bounded, Proc};

const LIMIT: Duration = Duration::from_secs(300);

fn trainer(args: &[&str]) -> (bool, String, String) {
    let mut c = Command::new(bin("trainer", "trainer"));
    c.current_dir(root()).args(args);
    let out = run_bounded(c, LIMIT);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `trainer eval --record` of 2 episodes of obstacles-5 (Vásárhelyi, seed 3), with its
/// outputs; returns (recording, output dir, the eval JSON).
fn recorded_eval(dir: &Path) -> (PathBuf, PathBuf, serde_json::Value) {
    recorded_eval_with(dir, &[])
}

/// [`recorded_eval`] with `extra` arguments.
fn recorded_eval_with(dir: &Path, extra: &[&str]) -> (PathBuf, PathBuf, serde_json::Value) {
    let file = dir.join("run.mcap");
    let out = dir.join("eval");
    let mut args = vec![
        "eval",
        "--scenario",
        "configs/scenarios/obstacles-5.toml",
        "--controller",
        "vasarhelyi",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--json",
        "--record",
        file.to_str().expect("utf8 path"),
        "--out",
        out.to_str().expect("utf8 path"),
    ];
    args.extend_from_slice(extra);
    let (ok, stdout, stderr) = trainer(&args);
    assert!(ok, "eval --record failed: {stderr}");
    let json = serde_json::from_str(stdout.trim()).expect("eval JSON");
    (file, out, json)
}

#[test]
fn an_independent_reader_sees_foxglove_channels_and_the_run_s_final_poses() {
    // lz4 chunks and a scene every 10 ticks (the defaults), then uncompressed chunks
    // and a scene every 3 ticks.
    for (name, extra, compression, every) in [
        ("reader", &[][..], "lz4", 10),
        (
            "reader-none",
            &["--record-compression", "none", "--record-every", "3"][..],
            "",
            3,
        ),
    ] {
        let dir = fresh_dir("recording", name);
        let (file, out, _) = recorded_eval_with(&dir, extra);
        read_back(&file, &out, compression, every, "trainer eval");
    }
}

/// The independent reader's view of `file` (a `trainer eval --record` of
/// [`recorded_eval`] with its outputs in `out`): channels, counts, chunks compressed as
/// `compression` says (MCAP's name: "" for none), a scene every `every` ticks, written
/// by `source`, and the final poses.
fn read_back(file: &Path, out: &Path, compression: &str, every: u64, source: &str) {
    assert!(file.is_file());
    let mut partial = file.as_os_str().to_owned();
    partial.push(".partial");
    assert!(
        !Path::new(&partial).exists(),
        "the partial file is renamed when finished"
    );
    let py = python(&["mcap", "mcap_protobuf", "cbor2"]);
    let o = Command::new(py)
        .arg(root().join("tests/python/read_mcap.py"))
        .arg(file)
        .output()
        .expect("run python");
    assert!(
        o.status.success(),
        "read_mcap.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("reader JSON");
    assert_eq!(
        r["compressions"],
        serde_json::json!([compression]),
        "chunks"
    );
    let ch = &r["channels"];
    for (topic, schema) in [
        ("/world", "foxglove.SceneUpdate"),
        ("/drones", "foxglove.SceneUpdate"),
        ("/drones/vectors", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/events", "foxglove.Log"),
        ("/starling/episode", "starling.Episode"),
        ("/starling/metrics", "starling.EpisodeMetrics"),
    ] {
        assert_eq!(ch[topic]["schema"], schema, "{topic}: {ch}");
        // Foxglove's schemas in protobuf (the reader decodes them through the file's
        // own FileDescriptorSet), Starling's own in JSON.
        let (msg, sch) = if schema.starts_with("foxglove.") {
            ("protobuf", "protobuf")
        } else {
            ("json", "jsonschema")
        };
        assert_eq!(ch[topic]["schema_encoding"], sch, "{topic}");
        assert_eq!(ch[topic]["message_encoding"], msg, "{topic}");
        assert_eq!(
            ch[topic]["count"], ch[topic]["summary_count"],
            "{topic}: the summary's statistics count what is there"
        );
    }
    // The per-tick inputs: CBOR, self-describing (no schema record), the type named in
    // the channel's metadata.
    let input = &ch["/starling/input"];
    assert_eq!(input["message_encoding"], "cbor", "{input}");
    assert!(input["schema"].is_null(), "{input}");
    assert_eq!(input["metadata"]["type"], "starling.TickInputs", "{input}");
    assert_eq!(input["count"], input["summary_count"]);
    assert_eq!(r["metadata"]["controller"], "vasarhelyi");
    assert_eq!(r["metadata"]["seed"], "3");
    assert_eq!(r["metadata"]["source"], source);
    // Message counts: one input per tick; one scene and one transform set per episode
    // start, every `every`-th tick (`--record-every`) and the last tick; one
    // world scene per episode, one log line per event.
    let episodes = csv_rows(&out.join("episodes.csv"));
    let ticks: Vec<u64> = episodes
        .iter()
        .map(|e| e[3].parse::<u64>().expect("ticks"))
        .collect();
    let frames: u64 = ticks
        .iter()
        .map(|t| 1 + t / every + u64::from(t % every != 0))
        .sum();
    let events = csv_rows(&out.join("events.csv")).len() as u64;
    let count = |t: &str| ch[t]["count"].as_u64().expect("count");
    // One input per tick, in a message at each scene but the first: the ticks since
    // the previous one.
    let inputs = &r["inputs"];
    assert_eq!(count("/starling/input"), frames - episodes.len() as u64);
    assert_eq!(inputs["messages"], count("/starling/input"));
    // The model's own physics: every tick's input is its actions, one per drone.
    assert_eq!(inputs["actions"], ticks.iter().sum::<u64>(), "{inputs}");
    assert_eq!(inputs["states"], 0, "{inputs}");
    assert_eq!(inputs["per_tick"], serde_json::json!([5]), "{inputs}");
    assert_eq!(count("/drones/vectors"), frames);
    assert_eq!(count("/tf"), frames);
    // The bodies: sent at each episode's start and at every tick at which a drone
    // arrived or collided (the run's events.csv); in the last one, each drone's status
    // is its arrival or collision with that tick, its sphere locked to its own frame.
    let mut changes: std::collections::BTreeMap<String, std::collections::BTreeSet<String>> =
        Default::default();
    let mut ended: std::collections::BTreeMap<(String, String), String> = Default::default();
    for e in csv_rows(&out.join("events.csv")) {
        let (ep, tick, agent, kind) = (&e[0], &e[1], &e[3], e[4].as_str());
        let status = match kind {
            "arrival" => "Arrived",
            k if k.starts_with("collision") => "Crashed",
            _ => continue,
        };
        changes.entry(ep.clone()).or_default().insert(tick.clone());
        ended
            .entry((ep.clone(), agent.clone()))
            .or_insert(format!("{status}({tick})"));
    }
    let final_positions = csv_rows(&out.join("final_positions.csv"));
    let bodies = &r["bodies"];
    assert_eq!(
        bodies.as_object().map(|b| b.len()),
        Some(episodes.len()),
        "{bodies}"
    );
    for (k, e) in episodes.iter().enumerate() {
        let ep = e[0].clone();
        let b = &bodies[&ep];
        let changed = changes.get(&ep).map_or(0, |c| c.len()) as u64;
        assert_eq!(b["sent"].as_u64(), Some(1 + changed), "episode {ep}: {b}");
        let agents: usize = e[2].parse().expect("agents");
        for i in 0..agents {
            let body = &b["last"][format!("drone_{i}")];
            let want = ended
                .get(&(ep.clone(), i.to_string()))
                .map_or("Flying", String::as_str);
            assert_eq!(body["status"], want, "episode {k} drone {i}");
            assert_eq!(body["spheres"], 1);
            if want == "Flying" {
                // Locked to its own frame, moved by /tf.
                assert_eq!(body["frame"], format!("drone_{i}"));
                assert_eq!(body["frame_locked"], true);
                assert_eq!(body["at"][0], serde_json::json!([0.0, 0.0, 0.0]));
            } else {
                // Standing where it stopped: its final position, bit for bit.
                assert_eq!(body["frame"], "world");
                assert_eq!(body["frame_locked"], false);
                let fin = final_positions
                    .iter()
                    .find(|r| r[0] == ep && r[1] == i.to_string())
                    .expect("final position");
                let want: Vec<f64> = fin[2..5]
                    .iter()
                    .map(|x| x.parse().expect("number"))
                    .collect();
                assert_eq!(
                    body["at"][0],
                    serde_json::json!(want),
                    "episode {k} drone {i}"
                );
            }
        }
    }
    assert_eq!(count("/world"), 2);
    assert_eq!(count("/starling/episode"), 2);
    assert_eq!(count("/starling/metrics"), 2);
    assert_eq!(count("/events"), events);
    assert!(events > 0, "the episodes logged events (arrivals at least)");
    // Final poses, decoded by the independent reader, equal final_positions.csv bit for
    // bit: the last tick's /tf translations (protobuf doubles).
    for row in csv_rows(&out.join("final_positions.csv")) {
        let (e, i) = (&row[0], row[1].parse::<usize>().expect("agent"));
        let want: Vec<f64> = row[2..5]
            .iter()
            .map(|x| x.parse().expect("number"))
            .collect();
        let tf: Vec<f64> = r["final_tf"][e][format!("drone_{i}")]
            .as_array()
            .expect("tf")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect();
        assert_eq!(tf, want, "episode {e} drone {i} (/tf)");
    }
}

#[test]
fn replay_recomputes_the_run_exactly_and_a_broken_file_is_refused() {
    let dir = fresh_dir("recording", "replay");
    let (file, out, eval) = recorded_eval(&dir);
    let f = file.to_str().expect("utf8");
    let (ok, stdout, stderr) = trainer(&["replay", f, "--json"]);
    assert!(ok, "replay failed: {stderr}");
    let replayed: serde_json::Value = serde_json::from_str(stdout.trim()).expect("replay JSON");
    assert_eq!(replayed, eval, "replay prints what eval printed");
    let again = dir.join("replayed");
    let (ok, _, stderr) = trainer(&["replay", f, "--out", again.to_str().expect("utf8")]);
    assert!(ok, "replay --out failed: {stderr}");
    for name in ["episodes.csv", "events.csv", "final_positions.csv"] {
        assert_eq!(
            std::fs::read_to_string(out.join(name)).expect("eval output"),
            std::fs::read_to_string(again.join(name)).expect("replay output"),
            "{name}"
        );
    }
    assert!(again.join("trajectories.png").is_file());

    // Recorded again at every tick from the inputs (the eval had a scene every 10):
    // the independent reader sees a scene and transforms at every tick, the final poses
    // of the run, and the new file replays to what eval printed.
    let every_tick = dir.join("every-tick.mcap");
    let (ok, stdout, stderr) =
        trainer(&["replay", f, "--record", every_tick.to_str().expect("utf8")]);
    assert!(ok, "replay --record failed: {stderr}");
    assert!(stdout.contains("recorded again into"), "{stdout}");
    read_back(
        &every_tick,
        &out,
        "lz4",
        1,
        "trainer replay (of trainer eval)",
    );
    let (ok, stdout, stderr) = trainer(&["replay", every_tick.to_str().expect("utf8"), "--json"]);
    assert!(ok, "replay of the re-recording failed: {stderr}");
    let again: serde_json::Value = serde_json::from_str(stdout.trim()).expect("replay JSON");
    assert_eq!(again, eval, "the re-recording replays to what eval printed");

    // A truncated recording (a run killed mid-write) is refused, naming the file.
    let bytes = std::fs::read(&file).expect("read");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let (ok, _, stderr) = trainer(&["replay", cut.to_str().expect("utf8")]);
    assert!(!ok, "a truncated recording must be refused");
    assert!(stderr.contains("cut.mcap"), "{stderr}");
}

/// `sim-server --record` and `--foxglove` show the world; `--vehicles sitl` has none and
/// refuses them with the reason, not silently.
#[test]
fn sim_server_refuses_record_where_it_has_no_world() {
    for args in [
        &["--vehicles", "sitl", "--record", "/nonexistent/never.mcap"][..],
        &["--vehicles", "sitl", "--foxglove", "8765"][..],
    ] {
        let mut c = Command::new(bin("sim-server", "sim-server"));
        c.current_dir(root())
            .args(["--scenario", "configs/scenarios/open-5.toml"])
            .args(args);
        let out = run_bounded(c, LIMIT);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("bridge-mavlink --record"), "{err}");
    }
    let mut c = Command::new(bin("sim-server", "sim-server"));
    c.current_dir(root()).args([
        "--scenario",
        "configs/scenarios/open-5.toml",
        "--foxglove",
        "localhost:x",
    ]);
    let out = run_bounded(c, LIMIT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--foxglove"), "{err}");
}

/// The live view, against a client written from the Foxglove WebSocket protocol's
/// specification (`tests/python/foxglove_client.py`): a lockstep sim-server run (5 agent
/// processes, paced to 4× real time) with `--foxglove` and `--record`, watched by one
/// client that reads everything and one that froze after subscribing, while a third,
/// offering no subprotocol, is refused. The reader gets ≥ 90 % of the ticks and the
/// final poses; the frozen one costs messages (dropped, counted), not the run: its
/// metrics are those of the recording's replay, and the trajectory is the lockstep one.
#[test]
fn a_live_foxglove_viewer_sees_the_run_and_a_frozen_one_does_not_stall_it() {
    let dir = fresh_dir("recording", "live");
    bin("agent", "agent");
    bin("trainer", "trainer");
    let sim_bin = bin("sim-server", "sim-server");
    let py = python(&["websockets", "mcap_protobuf", "cbor2"]);
    let port = wire::free_tcp_port();
    let client = |mode: &str| {
        let mut c = Command::new(&py);
        c.arg(root().join("tests/python/foxglove_client.py"))
            .args(["--port", &port.to_string(), "--mode", mode, "--out"])
            .arg(dir.join(format!("{mode}.json")));
        Proc::start(c, &dir, mode)
    };
    let mut reader = client("read");
    let mut frozen = client("stall");
    let mut refused = client("noproto");
    let file = dir.join("live.mcap");
    let out = dir.join("out");
    let mut sim = Command::new(&sim_bin);
    sim.current_dir(root())
        .args([
            "--scenario",
            "configs/scenarios/obstacles-5.toml",
            "--controller",
            "reynolds",
            "--episodes",
            "1",
            "--seed",
            "7",
            "--spawn-agents",
            "--lockstep",
            "--max-speed",
            "4",
            "--json",
            "--swarm",
            "live-view",
            "--foxglove",
            &port.to_string(),
            "--record",
        ])
        .arg(&file)
        .arg("--out")
        .arg(&out);
    let mut sim = Proc::start(sim, &dir, "sim-server");
    // Both viewers are subscribed before the first tick: the agents take longer to start.
    let t = std::time::Instant::now();
    while !(reader.stderr().contains("CONNECTED") && frozen.stderr().contains("CONNECTED")) {
        assert!(
            t.elapsed() < Duration::from_secs(60) && sim.running(),
            "viewers not connected; sim-server:\n{}\nread:\n{}\nstall:\n{}",
            sim.stderr(),
            reader.stderr(),
            frozen.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    sim.wait_ok(LIMIT);
    let s: serde_json::Value = serde_json::from_str(sim.stdout().trim()).expect("sim JSON");
    reader.wait_ok(Duration::from_secs(30));
    refused.wait_ok(Duration::from_secs(30));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("read.json")).expect("read.json"))
            .expect("reader JSON");

    // The protocol: every channel advertised with its schema; no error statuses.
    let channels: Vec<String> = r["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| c.to_string())
        .collect();
    for want in [
        r#"["/drones","foxglove.SceneUpdate","protobuf"]"#,
        r#"["/drones/vectors","foxglove.SceneUpdate","protobuf"]"#,
        r#"["/events","foxglove.Log","protobuf"]"#,
        r#"["/starling/input","starling.TickInput","json"]"#,
        r#"["/tf","foxglove.FrameTransforms","protobuf"]"#,
        r#"["/world","foxglove.SceneUpdate","protobuf"]"#,
    ] {
        assert!(channels.iter().any(|c| c == want), "{want} in {channels:?}");
    }
    assert_eq!(r["bad"].as_array().map(Vec::len), Some(0), "{}", r["bad"]);
    assert_eq!(r["world_obstacles"], true, "the scene reached the viewer");
    // ≥ 90 % of the ticks, while a frozen viewer was connected.
    let ticks = s["ticks"].as_u64().expect("ticks");
    let seen = r["ticks"].as_array().expect("ticks").len() as u64;
    assert!(
        seen * 10 >= ticks * 9,
        "the reader saw {seen} of {ticks} ticks"
    );
    // Its last /tf of drone 0 (protobuf, decoded through the advertised descriptors)
    // is drone 0's final position, bit for bit.
    let fin = csv_rows(&out.join("final_positions.csv"));
    let row = fin.iter().find(|row| row[1] == "0").expect("drone 0");
    let tf = &r["last_tf_drone_0"];
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        let want: f64 = row[2 + k].parse().expect("number");
        let got = tf[axis].as_f64().expect("tf");
        assert_eq!(got, want, "{axis}");
    }
    // The frozen viewer cost messages, counted, not the run.
    let err = sim.stderr();
    let dropped: u64 = err
        .lines()
        .find_map(|l| {
            l.strip_prefix("sim-server: Foxglove live view: ")?
                .split(' ')
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no drop count: {err}"));
    assert!(
        dropped > 0,
        "the frozen viewer's messages were dropped: {err}"
    );
    frozen.kill();
    // Refused without the subprotocol: HTTP 400.
    let n: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("noproto.json")).expect("noproto.json"),
    )
    .expect("JSON");
    assert_eq!(n["refused"], true, "{n}");
    assert_eq!(n["status"], 400, "{n}");

    // The recording of the same run replays to its metrics.
    starling_tests::assert_replay_matches(&file, &s);
    assert_eq!(s["failsafe_events"], 0, "{s}");
}
