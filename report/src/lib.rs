//! # report — Starling's evaluation outputs
//!
//! One implementation of what an evaluation prints and writes, used by
//! `trainer eval` (in-process) and `sim-server` (distributed), so both report the
//! same metrics the same way: the readable table, the `--json` object, and with an
//! output directory `episodes.csv`, `events.csv`, `final_positions.csv`,
//! `summary.json`, `trajectories.png` and `events.png`.

use std::path::Path;

use anyhow::Context;
use flock::episode::EpisodeResult;
use flock::metrics::Summary;
use flock::scenario::Scenario;

pub mod plot;

/// Who produced the results (names the run in the table, JSON and plots).
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// Controller name (`reynolds`, `policy:PATH`, ...).
    pub controller: String,
    /// Root seed.
    pub seed: u64,
}

/// The `--json` object.
pub fn summary_json(s: &Summary, scenario: &Scenario, a: &RunInfo) -> serde_json::Value {
    serde_json::json!({
        "success_rate": s.success_rate,
        "collision_rate": s.collision_rate,
        "collision_obstacle_rate": s.collision_obstacle.rate,
        "collision_drone_rate": s.collision_drone.rate,
        "deconfliction_rate": s.deconfliction_rate,
        "min_separation_m": s.min_separation_m,
        "min_obstacle_clearance_m": s.min_obstacle_clearance_m,
        "mean_separation_m": s.mean_separation_m,
        "order_parameter": s.order_parameter,
        "corridor_conformance": s.corridor_conformance,
        "corridor_exits_per_agent": s.corridor_exits_per_agent,
        "mean_time_to_goal_s": s.mean_time_to_goal_s,
        "path_efficiency": s.path_efficiency,
        "episodes": s.episodes,
        "agents": scenario.config.agents,
        "seed": a.seed,
        "controller": a.controller,
        "scenario": scenario.config.name,
        "success_rate_ci95": [s.success.lo, s.success.hi],
        "collision_rate_ci95": [s.collision.lo, s.collision.hi],
        "collision_obstacle_rate_ci95": [s.collision_obstacle.lo, s.collision_obstacle.hi],
        "collision_drone_rate_ci95": [s.collision_drone.lo, s.collision_drone.hi],
        "deconfliction_rate_ci95": [s.deconfliction.lo, s.deconfliction.hi],
        "corridor_conformance_ci95": [s.corridor.lo, s.corridor.hi],
        "interval": "95 % Wilson, episodes as clusters (design effect)",
        "collision_step_rate": s.collision_step_rate,
        "deconfliction_step_rate": s.deconfliction_step_rate,
        "mean_return": s.mean_return,
    })
}

fn fmt_opt(v: Option<f64>, unit: &str) -> String {
    v.map_or_else(|| "n/a".to_string(), |x| format!("{x:.3}{unit}"))
}

/// Prints the readable metrics table on stdout.
pub fn print_table(s: &Summary, scenario: &Scenario, a: &RunInfo) {
    println!(
        "{} on {} ({} drones, {} episodes, seed {})",
        a.controller, scenario.config.name, scenario.config.agents, s.episodes, a.seed
    );
    let rows: Vec<(&str, String)> = vec![
        ("success_rate", s.success.show()),
        ("corridor_conformance", s.corridor.show()),
        (
            "corridor_exits_per_agent",
            format!("{:.3}", s.corridor_exits_per_agent),
        ),
        ("collision_rate", s.collision.show()),
        ("collision_obstacle_rate", s.collision_obstacle.show()),
        ("collision_drone_rate", s.collision_drone.show()),
        ("deconfliction_rate", s.deconfliction.show()),
        (
            "collision_step_rate",
            format!("{:.2e}", s.collision_step_rate),
        ),
        (
            "deconfliction_step_rate",
            format!("{:.2e}", s.deconfliction_step_rate),
        ),
        ("min_separation_m", fmt_opt(s.min_separation_m, " m")),
        (
            "min_obstacle_clearance_m",
            fmt_opt(s.min_obstacle_clearance_m, " m"),
        ),
        ("mean_separation_m", fmt_opt(s.mean_separation_m, " m")),
        ("order_parameter", fmt_opt(s.order_parameter, "")),
        ("mean_time_to_goal_s", fmt_opt(s.mean_time_to_goal_s, " s")),
        ("path_efficiency", fmt_opt(s.path_efficiency, "")),
        ("mean_return", format!("{:.2}", s.mean_return)),
    ];
    println!("| metric | value [95 % Wilson interval, episodes as clusters] |\n|---|---|");
    for (k, v) in rows {
        println!("| {k} | {v} |");
    }
}

/// Writes every output file into `dir` (created if needed); plots show the first
/// episode (the one with a recorded trajectory).
pub fn write_outputs(
    dir: &Path,
    scenario: &Scenario,
    a: &RunInfo,
    results: &[EpisodeResult],
    s: &Summary,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // Per-episode CSV.
    let mut csv = String::from(
        "episode,seed,agents,ticks,success_rate,collision_rate,deconfliction_rate,collision_step_rate,deconfliction_step_rate,min_separation_m,mean_separation_m,order_parameter,corridor_conformance,mean_time_to_goal_s,path_efficiency,mean_return,corridor_exits_per_agent,min_obstacle_clearance_m,collision_obstacle_rate,collision_drone_rate\n",
    );
    let o = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
    for r in results {
        let m = &r.metrics;
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.index,
            r.seed,
            m.agents,
            m.ticks,
            m.success_rate,
            m.collision_rate,
            m.deconfliction_rate,
            m.collision_step_rate,
            m.deconfliction_step_rate,
            o(m.min_separation_m),
            o(m.mean_separation_m),
            o(m.order_parameter),
            m.corridor_conformance,
            o(m.mean_time_to_goal_s),
            o(m.path_efficiency),
            m.mean_return,
            m.corridor_exits_per_agent,
            o(m.min_obstacle_clearance_m),
            m.collision_obstacle_rate,
            m.collision_drone_rate
        ));
    }
    write_atomic(&dir.join("episodes.csv"), csv.as_bytes())?;
    // Event log.
    let dt = scenario.control_dt_s();
    let mut ev = String::from("episode,tick,time_s,agent,event,other,x_m,y_m,z_m\n");
    for r in results {
        for e in &r.events {
            ev.push_str(&format!(
                "{},{},{:.3},{},{},{},{:.3},{:.3},{:.3}\n",
                r.index,
                e.tick,
                e.tick as f64 * dt,
                e.agent,
                e.kind.name(),
                e.kind.other().map_or(String::new(), |j| j.to_string()),
                e.position_enu[0],
                e.position_enu[1],
                e.position_enu[2]
            ));
        }
    }
    write_atomic(&dir.join("events.csv"), ev.as_bytes())?;
    // Final positions (bit-exact decimal: Rust's shortest round-trip formatting).
    let mut fp = String::from("episode,agent,x_m,y_m,z_m\n");
    for r in results {
        for (i, p) in r.final_positions.iter().enumerate() {
            fp.push_str(&format!("{},{},{},{},{}\n", r.index, i, p[0], p[1], p[2]));
        }
    }
    write_atomic(&dir.join("final_positions.csv"), fp.as_bytes())?;
    write_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(&summary_json(s, scenario, a))?.as_bytes(),
    )?;
    if let Some(first) = results.first() {
        plot::trajectories(
            &dir.join("trajectories.png"),
            scenario,
            first,
            &a.controller,
        )?;
        plot::events(&dir.join("events.png"), scenario, first, &a.controller)?;
    }
    Ok(())
}

/// Writes a file atomically (temporary file `<path>.tmp` in the same directory, fsync, then
/// rename): [`starling_util::write_atomic`]; the error names the step and the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(starling_util::write_atomic(path, bytes)?)
}
