//! Recordings (`--record FILE.mcap`) against an independent reader and against the run
//! they record: the Python `mcap` package reads the channels, schemas and message
//! counts and decodes the final poses, which must equal `final_positions.csv`; `trainer
//! replay` recomputes the metrics and outputs of the run exactly.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, csv_rows, fresh_dir, python, root, run_bounded};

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
    let file = dir.join("run.mcap");
    let out = dir.join("eval");
    let (ok, stdout, stderr) = trainer(&[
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
    ]);
    assert!(ok, "eval --record failed: {stderr}");
    let json = serde_json::from_str(stdout.trim()).expect("eval JSON");
    (file, out, json)
}

#[test]
fn an_independent_reader_sees_foxglove_channels_and_the_run_s_final_poses() {
    let dir = fresh_dir("recording", "reader");
    let (file, out, _) = recorded_eval(&dir);
    assert!(file.is_file());
    assert!(
        !dir.join("run.mcap.partial").exists(),
        "the partial file is renamed when finished"
    );
    let py = python(&["mcap"]);
    let o = Command::new(py)
        .arg(root().join("tests/python/read_mcap.py"))
        .arg(&file)
        .output()
        .expect("run python");
    assert!(
        o.status.success(),
        "read_mcap.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("reader JSON");
    let ch = &r["channels"];
    for (topic, schema) in [
        ("/world", "foxglove.SceneUpdate"),
        ("/drones", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/events", "foxglove.Log"),
        ("/starling/episode", "starling.Episode"),
        ("/starling/input", "starling.TickInput"),
        ("/starling/metrics", "starling.EpisodeMetrics"),
    ] {
        assert_eq!(ch[topic]["schema"], schema, "{topic}: {ch}");
        assert_eq!(ch[topic]["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(ch[topic]["message_encoding"], "json", "{topic}");
        assert_eq!(
            ch[topic]["count"], ch[topic]["summary_count"],
            "{topic}: the summary's statistics count what is there"
        );
    }
    assert_eq!(r["metadata"]["controller"], "vasarhelyi");
    assert_eq!(r["metadata"]["seed"], "3");
    assert_eq!(r["metadata"]["source"], "trainer eval");
    // Message counts: one input per tick; one scene and one transform set per episode
    // start, every 5th tick (the default `--record-every`) and the last tick; one
    // world scene per episode, one log line per event.
    let episodes = csv_rows(&out.join("episodes.csv"));
    let ticks: Vec<u64> = episodes
        .iter()
        .map(|e| e[3].parse::<u64>().expect("ticks"))
        .collect();
    let frames: u64 = ticks
        .iter()
        .map(|t| 1 + t / 5 + u64::from(t % 5 != 0))
        .sum();
    let events = csv_rows(&out.join("events.csv")).len() as u64;
    let count = |t: &str| ch[t]["count"].as_u64().expect("count");
    assert_eq!(count("/starling/input"), ticks.iter().sum::<u64>());
    assert_eq!(count("/drones"), frames);
    assert_eq!(count("/tf"), frames);
    assert_eq!(count("/world"), 2);
    assert_eq!(count("/starling/episode"), 2);
    assert_eq!(count("/starling/metrics"), 2);
    assert_eq!(count("/events"), events);
    assert!(events > 0, "the episodes logged events (arrivals at least)");
    // Final poses, decoded by the independent reader, equal final_positions.csv: the
    // recorded states bit for bit, the /tf translations to their 0.1 mm.
    for row in csv_rows(&out.join("final_positions.csv")) {
        let (e, i) = (&row[0], row[1].parse::<usize>().expect("agent"));
        let want: Vec<f64> = row[2..5]
            .iter()
            .map(|x| x.parse().expect("number"))
            .collect();
        let got: Vec<f64> = r["final_positions"][e][i]
            .as_array()
            .expect("position")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect();
        assert_eq!(got, want, "episode {e} drone {i}");
        let tf: Vec<f64> = r["final_tf"][e][format!("drone_{i}")]
            .as_array()
            .expect("tf")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect();
        assert!(
            tf.iter().zip(&want).all(|(a, b)| (a - b).abs() <= 0.5e-4),
            "episode {e} drone {i} (/tf): {tf:?} vs {want:?}"
        );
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

    // A truncated recording (a run killed mid-write) is refused, naming the file.
    let bytes = std::fs::read(&file).expect("read");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let (ok, _, stderr) = trainer(&["replay", cut.to_str().expect("utf8")]);
    assert!(!ok, "a truncated recording must be refused");
    assert!(stderr.contains("cut.mcap"), "{stderr}");
}

/// `sim-server --record` belongs to the world server of real vehicles; elsewhere it is
/// refused with the reason, not ignored.
#[test]
fn sim_server_refuses_record_where_it_does_not_record() {
    let mut c = Command::new(bin("sim-server", "sim-server"));
    c.current_dir(root()).args([
        "--scenario",
        "configs/scenarios/open-5.toml",
        "--record",
        "/nonexistent/never.mcap",
    ]);
    let out = run_bounded(c, LIMIT);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--vehicles external"), "{err}");
}
