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

use crate::{EvalArgs, ReplayArgs};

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

/// One episode as [`episode::run`] flies it, recorded every tick.
fn run_recorded(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    index: usize,
    seed: u64,
    every: u64,
) -> (EpisodeResult, record::EpisodeRec) {
    let mut env = flock::env::Env::new(scenario, seed);
    let mut rec = record::EpisodeRec::new(
        scenario,
        index,
        record::EpisodeRec::sim_t0_ns(scenario, index),
        false,
        every,
    );
    rec.start(&env, &[], None);
    let mut actions = vec![controllers::Action::default(); scenario.config.agents];
    let mut setpoints = vec![nalgebra::Vector3::zeros(); scenario.config.agents];
    let mut traj =
        (index == 0).then(|| flock::episode::Trajectory::new(5, scenario.control_dt_s()));
    if let Some(t) = traj.as_mut() {
        t.observe(&env);
    }
    while !env.done() {
        controller.act(env.observations(), &mut actions);
        for (s, a) in setpoints.iter_mut().zip(&actions) {
            *s = a.velocity_enu;
        }
        env.step(&actions);
        rec.tick(&env, None, &[], &[], Some(&setpoints));
        if let Some(t) = traj.as_mut() {
            t.observe(&env);
        }
    }
    let r = EpisodeResult::from_env(index, &env, traj, &[]);
    rec.end(&env, &r.metrics);
    (r, rec)
}

/// [`evaluate`] with every episode recorded into `path`: episodes fly in parallel, a
/// batch of one per core at a time, and are written in order.
pub fn evaluate_recorded(
    scenario: &Scenario,
    controller: &str,
    episodes: usize,
    seed: u64,
    path: &Path,
    every: u64,
) -> anyhow::Result<(Vec<EpisodeResult>, Summary)> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let maker = Maker::new(controller, scenario)?;
    let mut recorder = record::Recorder::create(
        path,
        scenario,
        &record::RunMeta {
            source: "trainer eval".to_string(),
            controller: controller.to_string(),
            seed,
        },
    )?;
    let batch = rayon::current_num_threads().max(1);
    let mut results = Vec::with_capacity(episodes);
    // A writer thread compresses and writes each batch, in episode order, while the next
    // batch flies (at most one batch waits for it).
    let (tx, rx) = std::sync::mpsc::sync_channel::<record::EpisodeRec>(batch);
    std::thread::scope(|scope| -> anyhow::Result<()> {
        let writer = scope.spawn(move || -> anyhow::Result<record::Recorder> {
            for rec in rx {
                recorder.write(rec)?;
            }
            Ok(recorder)
        });
        let flown = (|| -> anyhow::Result<()> {
            for first in (0..episodes).step_by(batch) {
                let done: Vec<anyhow::Result<(EpisodeResult, record::EpisodeRec)>> = (first
                    ..(first + batch).min(episodes))
                    .into_par_iter()
                    .map(|k| {
                        let mut c = maker.make(controller, scenario)?;
                        Ok(run_recorded(
                            scenario,
                            c.as_mut(),
                            k,
                            episode_seed(seed, k as u64),
                            every,
                        ))
                    })
                    .collect();
                for d in done {
                    let (r, rec) = d?;
                    if tx.send(rec).is_err() {
                        // The writer stopped on an error, which its join reports.
                        return Ok(());
                    }
                    results.push(r);
                }
            }
            Ok(())
        })();
        drop(tx);
        let recorder = writer
            .join()
            .map_err(|_| anyhow::anyhow!("--record: the writer thread panicked"))??;
        flown?;
        recorder.finish()?;
        Ok(())
    })?;
    let summary = Summary::of(&results.iter().map(|r| r.metrics).collect::<Vec<_>>());
    Ok((results, summary))
}

/// `trainer replay`: a recording's metrics, recomputed and checked.
pub fn replay(a: &ReplayArgs) -> anyhow::Result<()> {
    let rec = record::Recording::open(&a.file)?;
    if rec.episodes.is_empty() {
        bail!("{}: no episodes recorded", a.file.display());
    }
    let results =
        record::replay(&rec).with_context(|| format!("replaying {}", a.file.display()))?;
    let summary = Summary::of(&results.iter().map(|r| r.metrics).collect::<Vec<_>>());
    let info = report::RunInfo {
        controller: rec.meta.controller.clone(),
        seed: rec.meta.seed,
    };
    if let Some(dir) = &a.out {
        report::write_outputs(dir, &rec.scenario, &info, &results, &summary)?;
    }
    if a.json {
        let json = report::summary_json(&summary, &rec.scenario, &info);
        println!("{}", serde_json::to_string(&json)?);
    } else {
        println!(
            "{}: {} episodes recorded by {}, replayed: the metrics equal the recorded ones",
            a.file.display(),
            results.len(),
            rec.meta.source
        );
        report::print_table(&summary, &rec.scenario, &info);
    }
    Ok(())
}

/// Runs the evaluation.
pub fn run(a: &EvalArgs) -> anyhow::Result<()> {
    let scenario = load_scenario(&a.scenario, a.agents)?;
    let (results, summary) = match &a.record {
        Some(path) => evaluate_recorded(
            &scenario,
            &a.controller,
            a.episodes,
            a.seed,
            path,
            a.record_every,
        )?,
        None => evaluate(
            &scenario,
            &a.controller,
            a.episodes,
            a.seed,
            a.out.is_some(),
        )?,
    };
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
