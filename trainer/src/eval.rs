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
    tx: std::sync::mpsc::Sender<record::Part>,
) -> EpisodeResult {
    let mut env = flock::env::Env::new(scenario, seed);
    let mut rec = record::EpisodeRec::new(
        scenario,
        index,
        record::EpisodeRec::sim_t0_ns(scenario, index),
        false,
        every,
    )
    .streamed(tx, record::PART_BYTES);
    rec.start(&env, &[], None);
    let mut actions = vec![controllers::Action::default(); scenario.config.agents];
    let mut traj =
        (index == 0).then(|| flock::episode::Trajectory::new(5, scenario.control_dt_s()));
    if let Some(t) = traj.as_mut() {
        t.observe(&env);
    }
    while !env.done() {
        controller.act(env.observations(), &mut actions);
        env.step(&actions);
        rec.tick_actions(&env, &actions);
        if let Some(t) = traj.as_mut() {
            t.observe(&env);
        }
    }
    let r = EpisodeResult::from_env(index, &env, traj, &[]);
    rec.end(&env, &r.metrics);
    rec.close();
    r
}

/// [`evaluate`] with every episode recorded into `path`: one worker per core takes the
/// next episode as it finishes one, and hands its messages to a writer thread as they are
/// made; the writer writes them as they come (episodes flying in parallel interleave in
/// the file, each in its own range of log times), so the file is written while the
/// episodes fly and nothing waits in memory for a slower episode.
pub fn evaluate_recorded(
    scenario: &Scenario,
    controller: &str,
    episodes: usize,
    seed: u64,
    path: &Path,
    every: u64,
    compression: record::ChunkCompression,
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
        compression,
    )?;
    let workers = rayon::current_num_threads().clamp(1, episodes);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel::<record::Part>();
    let mut results: Vec<(usize, EpisodeResult)> = std::thread::scope(|scope| {
        let writer = scope.spawn(move || -> anyhow::Result<record::Recorder> {
            recorder.write_parts(rx)?;
            Ok(recorder)
        });
        let flyers: Vec<_> = (0..workers)
            .map(|_| {
                let tx = tx.clone();
                let (next, maker) = (&next, &maker);
                scope.spawn(move || -> anyhow::Result<Vec<(usize, EpisodeResult)>> {
                    let mut done = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if k >= episodes {
                            return Ok(done);
                        }
                        let mut c = maker.make(controller, scenario)?;
                        let seed_k = episode_seed(seed, k as u64);
                        let r = run_recorded(scenario, c.as_mut(), k, seed_k, every, tx.clone());
                        done.push((k, r));
                    }
                })
            })
            .collect();
        drop(tx);
        let mut all = Vec::with_capacity(episodes);
        let mut failed = None;
        for f in flyers {
            match f.join() {
                Ok(Ok(d)) => all.extend(d),
                Ok(Err(e)) => failed = failed.or(Some(e)),
                Err(_) => failed = failed.or(Some(anyhow::anyhow!("an episode panicked"))),
            }
        }
        if let Some(e) = failed {
            // The writer then sees an episode that never ended; the flight's error is
            // the one to report.
            let _ = writer.join();
            return Err(e);
        }
        let recorder = writer
            .join()
            .map_err(|_| anyhow::anyhow!("--record: the writer thread panicked"))??;
        recorder.finish()?;
        Ok(all)
    })?;
    results.sort_by_key(|(k, _)| *k);
    let results: Vec<EpisodeResult> = results.into_iter().map(|(_, r)| r).collect();
    let summary = Summary::of(&results.iter().map(|r| r.metrics).collect::<Vec<_>>());
    Ok((results, summary))
}

/// `trainer replay`: a recording's metrics, recomputed and checked.
pub fn replay(a: &ReplayArgs) -> anyhow::Result<()> {
    let rec = record::Recording::open(&a.file)?;
    if rec.episodes.is_empty() {
        bail!("{}: no episodes recorded", a.file.display());
    }
    let replayed = match &a.record {
        Some(path) => record::replay_to(
            &rec,
            record::Rerecord {
                path,
                every: a.record_every,
                compression: a.record_compression,
            },
        )
        .map(|(r, p)| (r, Some(p))),
        None => record::replay(&rec).map(|r| (r, None)),
    };
    let (results, rerecorded) =
        replayed.with_context(|| format!("replaying {}", a.file.display()))?;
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
        if let Some(p) = rerecorded {
            println!("recorded again into {}", p.display());
        }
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
            a.record_compression,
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
