//! `trainer eval` and `trainer bench` as a user runs them.

use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, root, run_bounded};

const LIMIT: Duration = Duration::from_secs(300);

fn trainer() -> Command {
    let mut c = Command::new(bin("trainer", "trainer"));
    c.current_dir(root());
    c
}

fn eval_json(extra: &[&str], threads: &str) -> serde_json::Value {
    let mut c = trainer();
    c.env("RAYON_NUM_THREADS", threads)
        .args([
            "eval",
            "--scenario",
            "configs/scenarios/open-5.toml",
            "--controller",
            "reynolds",
            "--episodes",
            "3",
            "--seed",
            "4",
            "--json",
        ])
        .args(extra);
    let out = run_bounded(c, LIMIT);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).expect("utf8");
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "exactly one JSON line: {stdout}"
    );
    serde_json::from_str(stdout.trim()).expect("valid JSON")
}

#[test]
fn json_has_every_documented_field_and_is_thread_count_independent() {
    let one = eval_json(&[], "1");
    for k in [
        "success_rate",
        "collision_rate",
        "collision_obstacle_rate",
        "collision_drone_rate",
        "deconfliction_rate",
        "min_separation_m",
        "mean_separation_m",
        "order_parameter",
        "corridor_conformance",
        "mean_time_to_goal_s",
        "path_efficiency",
        "episodes",
        "agents",
        "seed",
        "controller",
        "scenario",
    ] {
        assert!(one.get(k).is_some(), "missing {k} in {one}");
    }
    assert_eq!(one["episodes"], 3);
    assert_eq!(one["agents"], 5);
    assert_eq!(one["seed"], 4);
    assert_eq!(one["controller"], "reynolds");
    assert_eq!(one["scenario"], "open-5");
    let sr = one["success_rate"].as_f64().expect("number");
    assert!((0.0..=1.0).contains(&sr));
    // Same seed on two threads: identical numbers.
    assert_eq!(one, eval_json(&[], "2"));
    // --agents overrides the drone count.
    assert_eq!(eval_json(&["--agents", "7"], "2")["agents"], 7);
}

#[test]
fn out_writes_csv_event_log_and_plots() {
    let dir = std::env::temp_dir().join(format!("starling-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut c = trainer();
    c.args([
        "eval",
        "--scenario",
        "configs/scenarios/demo.toml",
        "--controller",
        "vasarhelyi",
        "--episodes",
        "2",
        "--out",
    ])
    .arg(&dir);
    let out = run_bounded(c, LIMIT);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("| metric | value [95 % Wilson interval, episodes as clusters] |")
            && table
                .lines()
                .find(|l| l.starts_with("| success_rate | "))
                .is_some_and(|l| l.contains(" [") && l.ends_with("] |")),
        "{table}"
    );
    let episodes = std::fs::read_to_string(dir.join("episodes.csv")).expect("episodes.csv");
    assert_eq!(
        episodes.lines().count(),
        3,
        "header + 2 episodes:\n{episodes}"
    );
    assert!(episodes.starts_with("episode,seed,agents,ticks,success_rate"));
    let events = std::fs::read_to_string(dir.join("events.csv")).expect("events.csv");
    assert!(events.starts_with("episode,tick,time_s,agent,event,other,x_m,y_m,z_m"));
    // Every drone ends its episode with exactly one terminal event (arrival, collision or timeout).
    for ep in 0..2 {
        let terminal = events
            .lines()
            .skip(1)
            .filter(|l| l.starts_with(&format!("{ep},")))
            .filter(|l| {
                let kind = l.split(',').nth(4).unwrap_or("");
                kind == "arrival" || kind == "timeout" || kind.starts_with("collision")
            })
            .count();
        assert_eq!(terminal, 10, "episode {ep}:\n{events}");
    }
    for png in ["trajectories.png", "events.png"] {
        let bytes = std::fs::read(dir.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(
            bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"),
            "{png} is not a real PNG"
        );
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["episodes"], 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_inputs_fail_with_messages_naming_what_is_wrong() {
    let dir = std::env::temp_dir().join(format!("starling-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(root().join("configs/scenarios/demo.toml"))
        .expect("demo")
        .replace("rays = 18", "rays = 18\nrayz = 3");
    std::fs::write(&bad, text).expect("write");
    let mut c = trainer();
    c.args(["eval", "--controller", "reynolds", "--scenario"])
        .arg(&bad);
    let out = run_bounded(c, LIMIT);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("rayz"), "{err}");

    let mut c = trainer();
    c.args([
        "eval",
        "--scenario",
        "configs/scenarios/demo.toml",
        "--controller",
        "boids",
    ]);
    let out = run_bounded(c, LIMIT);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown controller `boids`"));

    let mut c = trainer();
    c.args([
        "eval",
        "--scenario",
        "configs/scenarios/demo.toml",
        "--controller",
        "reynolds",
        "--agents",
        "5000",
    ]);
    let out = run_bounded(c, LIMIT);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("agents"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_prints_throughput_json() {
    let mut c = trainer();
    c.args([
        "bench",
        "--scenario",
        "configs/scenarios/obstacles-5.toml",
        "--steps",
        "50",
        "--json",
    ]);
    let out = run_bounded(c, LIMIT);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).expect("json");
    assert_eq!(v["agents"], 5);
    assert!(v["agent_steps_per_s"].as_f64().expect("number") > 0.0);
    assert!(v["physics_steps_per_s"].as_f64().expect("number") > 0.0);
}

/// `trainer report` runs every (controller, scenario) cell with the same episode seeds
/// as `trainer eval --seed`, so each cell's summary equals the eval of that cell, and
/// it writes the table, the JSON and each cell's plots.
#[test]
fn report_cells_equal_eval_runs() {
    let dir = starling_tests::fresh_dir("trainer", "report");
    let mut c = trainer();
    c.args([
        "report",
        "--controllers",
        "reynolds,vasarhelyi",
        "--scenarios",
        "configs/scenarios/open-5.toml",
        "--episodes",
        "1",
        "--seed",
        "9",
        "--out",
    ])
    .arg(&dir);
    let out = run_bounded(c, LIMIT);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| controller"))
        .collect();
    assert_eq!(rows.len(), 2, "{md}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("json"))
            .expect("valid JSON");
    let cells = json.as_array().expect("array");
    assert_eq!(cells.len(), 2);
    for cell in cells {
        let (ctl, sc) = (
            cell["controller"].as_str().expect("controller"),
            cell["scenario"].as_str().expect("scenario"),
        );
        let mut e = trainer();
        e.args([
            "eval",
            "--scenario",
            &format!("configs/scenarios/{sc}.toml"),
            "--controller",
            ctl,
            "--episodes",
            "1",
            "--seed",
            "9",
            "--json",
        ]);
        let o = run_bounded(e, LIMIT);
        assert!(o.status.success());
        let ev: serde_json::Value = serde_json::from_slice(&o.stdout).expect("eval JSON");
        for k in [
            "success_rate",
            "collision_rate",
            "collision_obstacle_rate",
            "collision_drone_rate",
            "deconfliction_rate",
            "min_separation_m",
            "path_efficiency",
        ] {
            assert_eq!(cell[k], ev[k], "{ctl} on {sc}: {k}");
        }
        for f in ["trajectories.png", "events.png", "episodes.csv"] {
            assert!(
                dir.join(sc).join(ctl).join(f).is_file(),
                "{sc}/{ctl}/{f} missing"
            );
        }
    }
}
