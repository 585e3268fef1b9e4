//! `trainer report`: every controller on every scenario, one markdown table.
//!
//! The thesis's Table 6 (baseline vs MAPPO) and Table 7 (MAPPO vs MADDPG) are this
//! command with different `--controllers`. Each cell is `--episodes` episodes (100 by
//! default) with episode seeds `episode_seed(--seed, k)` (default root 0x5EED_E7A1);
//! training episodes derive their seeds from (train seed, stream, k) through a
//! different hash, so evaluation episodes are unseen by the policy.
//! The directory gets `report.md` (the table, the commands, the seeds), `report.json`
//! (every summary) and, per scenario and controller, the outputs of `trainer eval
//! --out` (episodes.csv, events.csv, final_positions.csv, summary.json,
//! trajectories.png, events.png).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context};
use flock::metrics::Summary;

use crate::eval::{evaluate, load_scenario};

/// Arguments of `trainer report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Controllers, comma-separated: reynolds, olfati-saber, vasarhelyi, policy:PATH.
    #[arg(long, value_delimiter = ',', required = true)]
    pub controllers: Vec<String>,
    /// Scenario TOML files, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub scenarios: Vec<PathBuf>,
    /// Episodes per (controller, scenario).
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Root seed of the evaluation episodes.
    #[arg(long, default_value_t = 0x5EED_E7A1)]
    pub seed: u64,
    /// Override every scenario's drone count.
    #[arg(long)]
    pub agents: Option<usize>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Title of the table.
    #[arg(long, default_value = "Controllers on scenarios")]
    pub title: String,
}

fn f(v: Option<f64>, d: usize) -> String {
    v.map_or_else(|| "n/a".into(), |x| format!("{x:.d$}"))
}

fn ci(v: f64, c: f64) -> String {
    format!("{v:.3} ± {c:.3}")
}

/// One markdown table row (DESIGN.md §6 metrics).
pub fn row(controller: &str, scenario: &str, s: &Summary) -> String {
    let cells = [
        controller.to_string(),
        scenario.to_string(),
        ci(s.success_rate, s.success_rate_ci95),
        format!("{:.3}", s.corridor_conformance),
        format!("{:.2}", s.corridor_exits_per_agent),
        ci(s.collision_rate, s.collision_rate_ci95),
        ci(s.deconfliction_rate, s.deconfliction_rate_ci95),
        f(s.min_separation_m, 2),
        f(s.mean_separation_m, 2),
        f(s.order_parameter, 3),
        f(s.mean_time_to_goal_s, 1),
        f(s.path_efficiency, 3),
    ];
    format!("| {} |", cells.join(" | "))
}

/// The table header.
pub const HEADER: &str = "| controller | scenario | success | corridor | exits/agent | collision | deconfliction | min sep (m) | mean sep (m) | order | time to goal (s) | path eff. |\n|---|---|---|---|---|---|---|---|---|---|---|---|";

fn safe_name(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Runs the report.
pub fn run(a: &ReportArgs) -> anyhow::Result<PathBuf> {
    if a.controllers.is_empty() || a.scenarios.is_empty() {
        bail!("--controllers and --scenarios need at least one entry each");
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("creating the output directory {}", a.out.display()))?;
    let mut md = String::new();
    let _ = writeln!(md, "# {}\n", a.title);
    let _ = writeln!(md, "{HEADER}");
    let mut json = Vec::new();
    for path in &a.scenarios {
        let scenario = load_scenario(path, a.agents)
            .with_context(|| format!("scenario {}", path.display()))?;
        for c in &a.controllers {
            let (results, summary) = evaluate(&scenario, c, a.episodes, a.seed, true)?;
            let info = report::RunInfo {
                controller: c.clone(),
                seed: a.seed,
            };
            let dir = a
                .out
                .join(safe_name(&scenario.config.name))
                .join(safe_name(c));
            report::write_outputs(&dir, &scenario, &info, &results, &summary)?;
            let line = row(c, &scenario.config.name, &summary);
            eprintln!("{line}");
            let _ = writeln!(md, "{line}");
            json.push(report::summary_json(&summary, &scenario, &info));
        }
    }
    let scen: Vec<String> = a
        .scenarios
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let _ = writeln!(
        md,
        "\n{} episodes per cell, evaluation root seed {} (episode k: `episode_seed({}, k)`); \
         ± is the 95 % interval over episodes.{}\n\nCommand: `trainer report --controllers {} \
         --scenarios {} --episodes {} --seed {}{}`\n\nPer-cell outputs (CSVs, trajectories.png, \
         events.png): `<scenario>/<controller>/`.",
        a.episodes,
        a.seed,
        a.seed,
        a.agents.map_or(String::new(), |n| format!(
            " Every scenario flown with {n} drones."
        )),
        a.controllers.join(","),
        scen.join(","),
        a.episodes,
        a.seed,
        a.agents.map_or(String::new(), |n| format!(" --agents {n}")),
    );
    report::write_atomic(&a.out.join("report.md"), md.as_bytes())?;
    report::write_atomic(
        &a.out.join("report.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    print!("{md}");
    Ok(a.out.join("report.md"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_formats_every_metric() {
        let s = Summary {
            success_rate: 0.98,
            collision_rate: 0.01,
            deconfliction_rate: 0.0,
            collision_step_rate: 0.0,
            deconfliction_step_rate: 0.0,
            min_separation_m: Some(1.234),
            mean_separation_m: None,
            order_parameter: Some(0.9),
            corridor_conformance: 0.875,
            corridor_exits_per_agent: 1.25,
            mean_time_to_goal_s: Some(31.25),
            path_efficiency: Some(0.95),
            mean_return: 0.0,
            success_rate_ci95: 0.01,
            collision_rate_ci95: 0.02,
            deconfliction_rate_ci95: 0.0,
            episodes: 3,
        };
        assert_eq!(
            row("vasarhelyi", "obstacles-5", &s),
            "| vasarhelyi | obstacles-5 | 0.980 ± 0.010 | 0.875 | 1.25 | 0.010 ± 0.020 | 0.000 ± 0.000 | 1.23 | n/a | 0.900 | 31.2 | 0.950 |"
        );
        assert_eq!(
            HEADER.lines().next().map(|l| l.matches('|').count()),
            Some(13)
        );
    }

    #[test]
    fn names_are_path_safe() {
        assert_eq!(
            safe_name("policy:policies/flock-mappo"),
            "policy_policies_flock-mappo"
        );
    }
}
