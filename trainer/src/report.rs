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
//!
//! `--suite DIR` adds every scenario file of DIR (sorted by name: the
//! out-of-distribution suite is `configs/suites/ood/`). `--seeds LABEL=DIR` evaluates
//! every training seed of one recipe (each subdirectory of DIR holding a
//! `policy.safetensors`, in name order) as its own controller, and adds a table across
//! the seeds: per scenario, the interquartile mean over seeds of each headline rate and
//! its min–max (rliable's IQM; every seed's row stays in the main table, so no seed is
//! hidden behind the best one).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context};
use flock::metrics::Summary;

use crate::eval::{evaluate, load_scenario};

/// `trainer report --title`'s default.
const DEFAULT_TITLE: &str = "Controllers on scenarios";

/// Arguments of `trainer report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Controllers, comma-separated: reynolds, olfati-saber, vasarhelyi, policy:PATH.
    #[arg(long, value_delimiter = ',')]
    pub controllers: Vec<String>,
    /// Training seeds of one recipe, `LABEL=DIR`: every subdirectory of DIR with a
    /// `policy.safetensors` is one seed's policy (repeatable, or comma-separated like
    /// the other lists).
    #[arg(long = "seeds", value_delimiter = ',')]
    pub seeds: Vec<String>,
    /// Scenario TOML files, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub scenarios: Vec<PathBuf>,
    /// A directory of scenario files flown after `--scenarios` (every `*.toml`, by name).
    #[arg(long)]
    pub suite: Option<PathBuf>,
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
    #[arg(long, default_value = DEFAULT_TITLE)]
    pub title: String,
}

fn f(v: Option<f64>, d: usize) -> String {
    v.map_or_else(|| "n/a".into(), |x| format!("{x:.d$}"))
}

/// One markdown table row (DESIGN.md §6 metrics).
pub fn row(controller: &str, scenario: &str, s: &Summary) -> String {
    let cells = [
        controller.to_string(),
        scenario.to_string(),
        s.success.show(),
        s.corridor.show(),
        format!("{:.2}", s.corridor_exits_per_agent),
        s.collision.show(),
        format!(
            "{:.3} / {:.3}",
            s.collision_obstacle.rate, s.collision_drone.rate
        ),
        s.deconfliction.show(),
        f(s.min_separation_m, 2),
        f(s.mean_separation_m, 2),
        f(s.order_parameter, 3),
        f(s.mean_time_to_goal_s, 1),
        f(s.path_efficiency, 3),
    ];
    format!("| {} |", cells.join(" | "))
}

/// The table header.
pub const HEADER: &str = "| controller | scenario | success | corridor | exits/agent | collision | of which obstacle / drone | deconfliction | min sep (m) | mean sep (m) | order | time to goal (s) | path eff. |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|";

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

/// One recipe's training seeds: a label and one `policy:DIR` controller per seed.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedGroup {
    /// The recipe's name in the tables.
    pub label: String,
    /// `policy:<seed dir>`, in name order.
    pub controllers: Vec<String>,
}

/// Parses `LABEL=DIR` and lists DIR's seed policies.
pub fn seed_group(spec: &str) -> anyhow::Result<SeedGroup> {
    let Some((label, dir)) = spec.split_once('=') else {
        bail!("--seeds {spec}: expected LABEL=DIR");
    };
    if label.is_empty() {
        bail!("--seeds {spec}: the label is empty");
    }
    let seeds = sorted_entries(std::path::Path::new(dir), |p| {
        p.join("policy.safetensors").is_file()
    })
    .with_context(|| format!("--seeds {spec}: reading {dir}"))?;
    if seeds.is_empty() {
        bail!("--seeds {spec}: no subdirectory of {dir} holds a policy.safetensors");
    }
    Ok(SeedGroup {
        label: label.to_string(),
        controllers: seeds
            .iter()
            .map(|p| format!("policy:{}", p.display()))
            .collect(),
    })
}

/// The entries of `dir` that pass `keep`, sorted by path.
fn sorted_entries(
    dir: &std::path::Path,
    keep: impl Fn(&std::path::Path) -> bool,
) -> std::io::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| keep(p))
        .collect();
    v.sort();
    Ok(v)
}

/// The scenario files of a suite directory (every `*.toml`, by name).
pub fn suite_files(dir: &std::path::Path) -> anyhow::Result<Vec<PathBuf>> {
    let v = sorted_entries(dir, |p| p.extension().is_some_and(|x| x == "toml"))
        .with_context(|| format!("--suite {}: reading the directory", dir.display()))?;
    if v.is_empty() {
        bail!("--suite {}: no .toml scenario files in it", dir.display());
    }
    Ok(v)
}

/// The header of the across-seeds table.
pub const SEEDS_HEADER: &str = "| recipe | scenario | seeds | success IQM (min–max) | corridor IQM (min–max) | collision IQM (min–max) | deconfliction IQM (min–max) |\n|---|---|---|---|---|---|---|";

/// One row of the across-seeds table from the seeds' summaries.
pub fn seeds_row(label: &str, scenario: &str, per_seed: &[&Summary]) -> String {
    let cell = |f: fn(&Summary) -> f64| {
        let v: Vec<f64> = per_seed.iter().map(|s| f(s)).collect();
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        match flock::metrics::iqm(&v) {
            Some(m) => format!("{m:.3} ({lo:.3}–{hi:.3})"),
            None => "n/a".into(),
        }
    };
    format!(
        "| {label} | {scenario} | {} | {} | {} | {} | {} |",
        per_seed.len(),
        cell(|s| s.success_rate),
        cell(|s| s.corridor_conformance),
        cell(|s| s.collision_rate),
        cell(|s| s.deconfliction_rate),
    )
}

/// Runs the report.
pub fn run(a: &ReportArgs) -> anyhow::Result<PathBuf> {
    let groups: Vec<SeedGroup> = a
        .seeds
        .iter()
        .map(|s| seed_group(s))
        .collect::<anyhow::Result<_>>()?;
    let mut controllers = a.controllers.clone();
    for g in &groups {
        controllers.extend(g.controllers.iter().cloned());
    }
    let mut scenarios = a.scenarios.clone();
    if let Some(d) = &a.suite {
        scenarios.extend(suite_files(d)?);
    }
    if controllers.is_empty() || scenarios.is_empty() {
        bail!("need at least one controller (--controllers or --seeds) and one scenario (--scenarios or --suite)");
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("creating the output directory {}", a.out.display()))?;
    let mut md = String::new();
    let _ = writeln!(md, "# {}\n", a.title);
    let _ = writeln!(md, "{HEADER}");
    let mut json = Vec::new();
    let mut seeds_md = Vec::new();
    for path in &scenarios {
        let scenario = load_scenario(path, a.agents)
            .with_context(|| format!("scenario {}", path.display()))?;
        let mut by_controller: Vec<(String, Summary)> = Vec::new();
        for c in &controllers {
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
            by_controller.push((c.clone(), summary));
        }
        for g in &groups {
            let per: Vec<&Summary> = by_controller
                .iter()
                .filter(|(c, _)| g.controllers.contains(c))
                .map(|(_, s)| s)
                .collect();
            seeds_md.push(seeds_row(&g.label, &scenario.config.name, &per));
        }
    }
    if !seeds_md.is_empty() {
        let _ = writeln!(md, "\n## Across training seeds\n\n{SEEDS_HEADER}");
        for l in &seeds_md {
            let _ = writeln!(md, "{l}");
        }
    }
    let _ = writeln!(
        md,
        "\n{} episodes per cell, evaluation root seed {} (episode k: `episode_seed({}, k)`); \
         [lo, hi] is the 95 % Wilson interval with the episode as the cluster (design \
         effect).{}\n\nCommand: `{}`\n\nPer-cell \
         outputs (CSVs, trajectories.png, events.png): `<scenario>/<controller>/`.",
        a.episodes,
        a.seed,
        a.seed,
        a.agents.map_or(String::new(), |n| format!(
            " Every scenario flown with {n} drones."
        )),
        command_line(a),
    );
    report::write_atomic(&a.out.join("report.md"), md.as_bytes())?;
    report::write_atomic(
        &a.out.join("report.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    print!("{md}");
    Ok(a.out.join("report.md"))
}

/// The `trainer report` command line that writes the same report (without `--out`):
/// every option that shapes it, the title only when it is not the default, quoted for a
/// POSIX shell.
fn command_line(a: &ReportArgs) -> String {
    let mut c = String::from("trainer report");
    if !a.controllers.is_empty() {
        let _ = write!(c, " --controllers {}", a.controllers.join(","));
    }
    for s in &a.seeds {
        let _ = write!(c, " --seeds {s}");
    }
    if !a.scenarios.is_empty() {
        let scen: Vec<String> = a
            .scenarios
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        let _ = write!(c, " --scenarios {}", scen.join(","));
    }
    if let Some(d) = &a.suite {
        let _ = write!(c, " --suite {}", d.display());
    }
    let _ = write!(c, " --episodes {} --seed {}", a.episodes, a.seed);
    if let Some(n) = a.agents {
        let _ = write!(c, " --agents {n}");
    }
    if a.title != DEFAULT_TITLE {
        let _ = write!(c, " --title '{}'", a.title.replace('\'', r"'\''"));
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        report: ReportArgs,
    }

    fn parsed(args: &[&str]) -> ReportArgs {
        use clap::Parser as _;
        Cli::parse_from(std::iter::once("report").chain(args.iter().copied())).report
    }

    #[test]
    fn the_printed_command_has_every_option_given_and_a_title_quoted_for_the_shell() {
        let a = parsed(&[
            "--seeds",
            "r=policies/x",
            "--controllers",
            "vasarhelyi,policy:p",
            "--scenarios",
            "a.toml,b.toml",
            "--episodes",
            "7",
            "--seed",
            "3",
            "--agents",
            "9",
            "--out",
            "o",
            "--title",
            "It's one table",
        ]);
        assert_eq!(
            command_line(&a),
            "trainer report --controllers vasarhelyi,policy:p --seeds r=policies/x \
             --scenarios a.toml,b.toml --episodes 7 --seed 3 --agents 9 \
             --title 'It'\\''s one table'"
        );
        // Recipes given comma-separated are the same as the flag repeated.
        let a = parsed(&["--seeds", "r=x,s=y", "--out", "o"]);
        let b = parsed(&["--seeds", "r=x", "--seeds", "s=y", "--out", "o"]);
        assert_eq!(a.seeds, ["r=x", "s=y"]);
        assert_eq!(command_line(&a), command_line(&b));
        // The default title is left out, as are options not given.
        let a = parsed(&["--suite", "configs/suites/ood", "--out", "o"]);
        assert_eq!(
            command_line(&a),
            "trainer report --suite configs/suites/ood --episodes 100 --seed 1592649633"
        );
    }

    #[test]
    fn row_formats_every_metric() {
        let e = |success: f64| flock::metrics::EpisodeMetrics {
            success_rate: success,
            collision_rate: 0.0,
            collision_obstacle_rate: 0.0,
            collision_drone_rate: 0.0,
            deconfliction_rate: 0.0,
            collision_step_rate: 0.0,
            deconfliction_step_rate: 0.0,
            min_separation_m: Some(1.234),
            min_obstacle_clearance_m: None,
            mean_separation_m: None,
            order_parameter: Some(0.9),
            corridor_conformance: 0.875,
            corridor_exits_per_agent: 1.25,
            mean_time_to_goal_s: Some(31.25),
            path_efficiency: Some(0.95),
            mean_return: 0.0,
            agents: 10,
            agent_steps: 1000,
            ticks: 100,
        };
        let s = Summary::of(&[e(1.0), e(1.0)]);
        // 20 of 20 arrived: Wilson lower bound 1 − z²/(20 + z²) = 0.839; 0 of 20 collided:
        // upper bound 0.161; 1750 of 2000 steps inside: Wilson [0.860, 0.889].
        assert_eq!(
            row("vasarhelyi", "obstacles-5", &s),
            "| vasarhelyi | obstacles-5 | 1.000 [0.839, 1.000] | 0.875 [0.860, 0.889] | 1.25 | 0.000 [0.000, 0.161] | 0.000 / 0.000 | 0.000 [0.000, 0.161] | 1.23 | n/a | 0.900 | 31.2 | 0.950 |"
        );
        assert_eq!(
            HEADER.lines().next().map(|l| l.matches('|').count()),
            Some(14)
        );
        // 3 of 10 collided, 2 with obstacles and 1 with a drone, in each episode: the
        // split is the pooled share of agents, 4/20 and 2/20.
        let mut hit = e(0.7);
        hit.collision_rate = 0.3;
        hit.collision_obstacle_rate = 0.2;
        hit.collision_drone_rate = 0.1;
        let s = Summary::of(&[hit, hit]);
        assert!(
            row("x", "y", &s).contains(" | 0.200 / 0.100 | "),
            "{}",
            row("x", "y", &s)
        );
    }

    #[test]
    fn seed_groups_and_suites_list_their_files_in_name_order() -> anyhow::Result<()> {
        let d = std::env::temp_dir().join(format!("starling-report-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        for s in ["seed-2", "seed-0", "seed-1"] {
            std::fs::create_dir_all(d.join("runs").join(s))?;
            std::fs::write(d.join("runs").join(s).join("policy.safetensors"), b"x")?;
        }
        std::fs::create_dir_all(d.join("runs/notes"))?; // no policy: not a seed
        let g = seed_group(&format!("mappo={}", d.join("runs").display()))?;
        assert_eq!(g.label, "mappo");
        let names: Vec<&str> = g
            .controllers
            .iter()
            .map(|c| c.rsplit('/').next().unwrap_or(""))
            .collect();
        assert_eq!(names, ["seed-0", "seed-1", "seed-2"]);
        assert!(g.controllers[0].starts_with("policy:"));
        assert!(seed_group("no-equals-sign").is_err());
        let e = seed_group(&format!("x={}", d.join("runs/notes").display()));
        assert!(e.is_err_and(|e| format!("{e:#}").contains("no subdirectory")));
        std::fs::create_dir_all(d.join("suite"))?;
        for f in ["b.toml", "a.toml", "readme.md"] {
            std::fs::write(d.join("suite").join(f), "")?;
        }
        let v = suite_files(&d.join("suite"))?;
        assert_eq!(v, vec![d.join("suite/a.toml"), d.join("suite/b.toml")]);
        std::fs::remove_dir_all(&d)?;
        Ok(())
    }

    #[test]
    fn seeds_row_gives_the_iqm_and_the_range() {
        let e = |success: f64, collision: f64| flock::metrics::EpisodeMetrics {
            success_rate: success,
            collision_rate: collision,
            collision_obstacle_rate: collision,
            collision_drone_rate: 0.0,
            deconfliction_rate: 0.0,
            collision_step_rate: 0.0,
            deconfliction_step_rate: 0.0,
            min_separation_m: None,
            min_obstacle_clearance_m: None,
            mean_separation_m: None,
            order_parameter: None,
            corridor_conformance: 0.5,
            corridor_exits_per_agent: 0.0,
            mean_time_to_goal_s: None,
            path_efficiency: None,
            mean_return: 0.0,
            agents: 10,
            agent_steps: 1000,
            ticks: 100,
        };
        let s: Vec<Summary> = [(1.0, 0.0), (0.9, 0.1), (0.8, 0.0), (0.5, 0.3)]
            .iter()
            .map(|&(a, c)| Summary::of(&[e(a, c)]))
            .collect();
        let refs: Vec<&Summary> = s.iter().collect();
        // Success IQM of {0.5, 0.8, 0.9, 1.0} = (0.8 + 0.9) / 2; collision of
        // {0, 0, 0.1, 0.3} = (0 + 0.1) / 2.
        assert_eq!(
            seeds_row("mappo", "obstacles-5", &refs),
            "| mappo | obstacles-5 | 4 | 0.850 (0.500–1.000) | 0.500 (0.500–0.500) | 0.050 (0.000–0.300) | 0.000 (0.000–0.000) |"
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
