//! `trainer eval`: episodes in parallel (rayon), metrics table or JSON, CSV and plots.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{bail, Context};
use flock::controllers::{self, Controller};
use flock::episode::{self, EpisodeResult};
use flock::metrics::Summary;
use flock::rng::episode_seed;
use flock::scenario::Scenario;
use rayon::prelude::*;

use crate::EvalArgs;

/// Loads the scenario with the `--agents` override applied.
pub fn load_scenario(path: &Path, agents: Option<usize>) -> anyhow::Result<Scenario> {
    let s = Scenario::load(path).map_err(anyhow::Error::new)?;
    match agents {
        Some(n) => s
            .with_agents(n)
            .map_err(|e| anyhow::anyhow!("--agents {n}: {e}")),
        None => Ok(s),
    }
}

/// A controller by name: a rule-based baseline, or `policy:PATH` (a checkpoint,
/// loaded once by the caller and cloned per episode).
enum Maker {
    Baseline,
    Policy(Box<policy::PolicyController>),
}

impl Maker {
    fn new(name: &str, scenario: &Scenario) -> anyhow::Result<Self> {
        match name.strip_prefix("policy:") {
            Some(path) => Ok(Maker::Policy(Box::new(
                policy::PolicyController::load(Path::new(path), scenario)
                    .with_context(|| format!("--controller {name}"))?,
            ))),
            None => {
                // Fail early on a bad controller name.
                controllers::by_name(name, scenario)?;
                Ok(Maker::Baseline)
            }
        }
    }

    fn make(&self, name: &str, scenario: &Scenario) -> anyhow::Result<Box<dyn Controller>> {
        Ok(match self {
            Maker::Baseline => controllers::by_name(name, scenario)?,
            Maker::Policy(p) => Box::new(p.as_ref().clone()),
        })
    }
}

/// Flies `controller` on `scenario` for `episodes` episodes (seeds
/// `episode_seed(seed, k)`, in parallel on all cores), with a progress bar; episode 0's
/// trajectory is recorded when `record`.
pub fn evaluate(
    scenario: &Scenario,
    controller: &str,
    episodes: usize,
    seed: u64,
    record: bool,
) -> anyhow::Result<(Vec<EpisodeResult>, Summary)> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let maker = Maker::new(controller, scenario)?;
    let bar = indicatif::ProgressBar::new(episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} eval {msg} [{bar:30}] {pos}/{len} episodes, {per_sec}, ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(format!("{controller} on {}", scenario.config.name));
    let done = AtomicUsize::new(0);
    let results: Vec<anyhow::Result<EpisodeResult>> = (0..episodes)
        .into_par_iter()
        .map(|k| {
            let mut c = maker.make(controller, scenario)?;
            let r = episode::run(
                scenario,
                c.as_mut(),
                k,
                episode_seed(seed, k as u64),
                (record && k == 0).then_some(5),
            );
            done.fetch_add(1, Ordering::Relaxed);
            bar.inc(1);
            Ok(r)
        })
        .collect();
    bar.finish_and_clear();
    let results: Vec<EpisodeResult> = results.into_iter().collect::<anyhow::Result<_>>()?;
    let summary = Summary::of(&results.iter().map(|r| r.metrics).collect::<Vec<_>>());
    Ok((results, summary))
}

/// Runs the evaluation.
pub fn run(a: &EvalArgs) -> anyhow::Result<()> {
    let scenario = load_scenario(&a.scenario, a.agents)?;
    let (results, summary) = evaluate(
        &scenario,
        &a.controller,
        a.episodes,
        a.seed,
        a.out.is_some(),
    )?;
    let info = report::RunInfo {
        controller: a.controller.clone(),
        seed: a.seed,
    };
    if let Some(dir) = &a.out {
        report::write_outputs(dir, &scenario, &info, &results, &summary)?;
    }
    if a.json {
        let json = report::summary_json(&summary, &scenario, &info);
        println!("{}", serde_json::to_string(&json)?);
    } else {
        report::print_table(&summary, &scenario, &info);
        if let Some(dir) = &a.out {
            println!("wrote {}", dir.display());
        }
    }
    Ok(())
}
