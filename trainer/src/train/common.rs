//! What MAPPO and MADDPG share: the scenario mixture and its per-episode seeding,
//! metrics.csv's common columns, the progress bar, the checkpoint metadata and the
//! final evaluation. Both algorithms draw episode k's scenario, drone count and world
//! seed from the same streams, so under the same `--seed` they train on the same
//! sequence of worlds.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use anyhow::{bail, Context};
use flock::controllers::Action;
use flock::env::Env;
use flock::metrics::Summary;
use flock::obs::ObsLayout;
use flock::rng::{derive_seed, episode_seed, Rng};
use flock::scenario::Scenario;
use policy::checkpoint::{self, Checkpoint, Metadata};
use policy::controller::{action_to_velocity, smooth};
use policy::net::NetConfig;
use policy::PolicyController;
use rayon::prelude::*;

use super::rollout::{episode_out, EpisodeOut, EpisodeSpec, RolloutStats};
use super::{git_commit, parse_range, TrainArgs, EVAL_SEED};

pub(crate) const TRAIN_STREAM: u64 = 0x5452_4149; // "TRAI"
pub(crate) const AGENTS_STREAM: u64 = 0x4147_4E54; // "AGNT"
/// MAPPO's action sampling: one stream per training episode.
pub(crate) const SAMPLE_STREAM: u64 = 0x5341_4D50; // "SAMP"

/// Per scenario file: its scenarios by drone count.
pub(crate) type ScenarioSet = Vec<BTreeMap<usize, Arc<Scenario>>>;

/// The scenario files of `--scenario` (loaded), the drone-count range of each
/// (`--agents-range`), and the file names.
pub(crate) type Resolved = (Vec<Scenario>, Vec<[usize; 2]>, Vec<String>);

/// Resolves `--scenario` and `--agents-range` (see [`Resolved`]).
pub(crate) fn resolve_scenarios(a: &TrainArgs) -> anyhow::Result<Resolved> {
    let mut loaded = Vec::new();
    for f in &a.scenario {
        loaded.push(
            Scenario::load(f)
                .map_err(anyhow::Error::new)
                .with_context(|| format!("--scenario {}", f.display()))?,
        );
    }
    if loaded.is_empty() {
        bail!("--scenario: at least one is needed");
    }
    let ranges: Vec<[usize; 2]> = match a.agents_range.len() {
        0 => loaded
            .iter()
            .map(|s| [s.config.agents, s.config.agents])
            .collect(),
        1 => vec![parse_range(&a.agents_range[0])?; loaded.len()],
        n if n == loaded.len() => a
            .agents_range
            .iter()
            .map(|r| parse_range(r))
            .collect::<anyhow::Result<_>>()?,
        n => bail!(
            "--agents-range given {n} times for {} scenarios: give it once, or once per --scenario",
            loaded.len()
        ),
    };
    let files: Vec<String> = a.scenario.iter().map(|f| f.display().to_string()).collect();
    Ok((loaded, ranges, files))
}

/// The scenarios a resumed run trains on: those it started with (stored in its train
/// state), or with `--new-stage` those of `--scenario`/`--agents-range` now, which must
/// keep the checkpoint's v_max (the action bounds); the metadata then names them. Also
/// appends the commit the run resumes with to the metadata's `resumed_git_commits`.
pub(crate) fn resumed_scenarios(
    a: &TrainArgs,
    files: &mut Vec<String>,
    ranges: &mut Vec<[usize; 2]>,
    meta: &mut Metadata,
) -> anyhow::Result<()> {
    meta.resumed_git_commits.push(format!(
        "update {}: {}",
        meta.updates,
        git_commit().unwrap_or_else(|| "unknown".into())
    ));
    let asked: Vec<String> = a.scenario.iter().map(|f| f.display().to_string()).collect();
    if !a.new_stage {
        if asked != *files {
            eprintln!(
                "note: --resume continues on {} (the scenarios it started with), not {} (--new-stage switches)",
                files.join(", "),
                asked.join(", ")
            );
        }
        return Ok(());
    }
    let (loaded, new_ranges, new_files) = resolve_scenarios(a)?;
    for (s, f) in loaded.iter().zip(&new_files) {
        if s.config.v_max_m_s != meta.v_max_m_s {
            bail!(
                "--new-stage: {f} has v_max_m_s {} but the checkpoint's actions are scaled to {}",
                s.config.v_max_m_s,
                meta.v_max_m_s
            );
        }
    }
    eprintln!(
        "note: --new-stage: from update {} on {} (was {})",
        meta.updates,
        new_files.join(", "),
        files.join(", ")
    );
    meta.scenario = loaded
        .iter()
        .map(|s| s.config.name.as_str())
        .collect::<Vec<_>>()
        .join("+");
    meta.scenario_file = new_files.join(",");
    *files = new_files;
    *ranges = new_ranges;
    Ok(())
}

/// The observation layout a run writes for `s`: the version its checkpoint records
/// (a fresh run records `--obs-layout`, by default [`flock::obs::OBS_LAYOUT_VERSION`]; a resumed one keeps the version it was
/// trained with).
pub(crate) fn layout(s: &Scenario, version: u32) -> anyhow::Result<ObsLayout> {
    ObsLayout::of(s).with_version(version).with_context(|| {
        format!(
            "observation layout version {version} is not one this build writes ({:?})",
            flock::obs::SUPPORTED_LAYOUT_VERSIONS
        )
    })
}

/// Loads every (file, drone count) scenario, checking that they share the
/// observation length `obs_dim` (in layout version `layout_version`) and v_max;
/// returns them and v_max.
pub(crate) fn load_scenarios(
    files: &[String],
    ranges: &[[usize; 2]],
    max_time_s: Option<f64>,
    obs_dim: usize,
    layout_version: u32,
) -> anyhow::Result<(ScenarioSet, f64)> {
    let mut scen: ScenarioSet = Vec::new();
    for (file, range) in files.iter().zip(ranges) {
        let mut base = Scenario::load(Path::new(file))
            .map_err(anyhow::Error::new)
            .with_context(|| format!("loading the scenario {file}"))?;
        if let Some(t) = max_time_s {
            let mut c = base.config.clone();
            c.max_time_s = t;
            base = Scenario::from_config(c, &base.source).map_err(anyhow::Error::new)?;
        }
        let mut by_n = BTreeMap::new();
        for n in range[0]..=range[1] {
            let s = base
                .with_agents(n)
                .map_err(|e| anyhow::anyhow!("--agents-range: {file} with {n} drones: {e}"))?;
            by_n.insert(n, Arc::new(s));
        }
        scen.push(by_n);
    }
    let first = Arc::clone(
        scen.first()
            .and_then(|m| m.values().next())
            .context("no scenario")?,
    );
    let v_max = first.config.v_max_m_s;
    for by_n in &scen {
        let s = by_n.values().next().context("no scenario")?;
        let len = layout(s, layout_version)?.len();
        if len != obs_dim || s.config.v_max_m_s != v_max {
            bail!(
                "--scenario {}: its observation length ({}) or v_max ({} m/s) differs from the policy's ({}, {} m/s); scenarios trained together must share sensing and v_max",
                s.source.display(),
                len,
                s.config.v_max_m_s,
                obs_dim,
                v_max
            );
        }
    }
    Ok((scen, v_max))
}

/// One environment of a rollout (MAPPO) or collection (MADDPG): each drone's decision
/// is held for `repeat` control ticks while its reward accumulates.
pub(crate) struct Held {
    pub(crate) env: Env,
    /// The velocity setpoint each drone holds.
    pub(crate) actions: Vec<Action>,
    /// Reward of each drone since its last decision.
    pub(crate) acc: Vec<f64>,
    /// Episode sums of each reward term, per drone.
    pub(crate) terms: Vec<[f64; 7]>,
    /// Agent control steps taken.
    pub(crate) steps: u64,
    /// The scenario's safety filter (corridor guard, shield) and the filtered
    /// setpoints flown each tick (the held ones pass through it every tick, as in
    /// `PolicyController`).
    safety: Option<flock::controllers::FilterState>,
}

impl Held {
    /// A fresh episode of `scenario` with `seed`.
    pub(crate) fn new(scenario: &Arc<Scenario>, seed: u64) -> Self {
        let n = scenario.config.agents;
        Held {
            env: Env::with_shared(Arc::clone(scenario), seed),
            actions: vec![Action::default(); n],
            acc: vec![0.0; n],
            terms: vec![[0.0; 7]; n],
            steps: 0,
            safety: flock::controllers::FilterState::of(scenario),
        }
    }

    /// Drone `i` decides `a` (heading frame, units of v_max): its setpoint becomes the
    /// smoothed velocity and its reward sum restarts.
    pub(crate) fn decide(&mut self, i: usize, a: &[f32; 3], v_max_m_s: f64, smoothing: f64) {
        let v = action_to_velocity(a, v_max_m_s, self.env.observations()[i].yaw_rad);
        self.actions[i] = Action {
            velocity_enu: smooth(&self.actions[i].velocity_enu, &v, smoothing),
        };
        self.acc[i] = 0.0;
    }

    /// Steps up to `repeat` control ticks (fewer if the episode ends) with the held
    /// setpoints, accumulating each drone's reward and reward terms.
    pub(crate) fn step(&mut self, repeat: u32) {
        for _ in 0..repeat {
            if self.env.done() {
                break;
            }
            self.steps += self.env.flying() as u64;
            match &mut self.safety {
                None => self.env.step(&self.actions),
                Some(f) => {
                    let flown = f.apply(&self.env, &self.actions);
                    self.env.step(flown);
                }
            }
            let price = self.safety.as_ref().map(|s| s.price());
            for (i, r) in self.env.rewards().iter().enumerate() {
                let p = price.map_or(0.0, |p| p[i]);
                self.acc[i] += r.total + p;
                for (t, v) in self.terms[i].iter_mut().zip(r.as_array()) {
                    *t += v;
                }
                // Inside r_c, and so in the total.
                self.terms[i][1] += p;
                self.terms[i][6] += p;
            }
        }
    }
}

/// Steps every environment `repeat` ticks, in parallel on `pool`.
pub(crate) fn step_all(pool: &rayon::ThreadPool, slots: &mut [Held], repeat: u32) {
    pool.install(|| slots.par_iter_mut().for_each(|s| s.step(repeat)));
}

/// Adds the finished episodes' steps and outcomes to `stats`.
pub(crate) fn finish(slots: &[Held], stats: &mut RolloutStats) {
    for s in slots {
        stats.agent_steps += s.steps;
        stats.episodes.push(episode_out(&s.env, &s.terms));
    }
}

/// After update `updates` was saved: a copy of the checkpoint every
/// [`super::SNAPSHOT_EVERY`] updates in `out/checkpoints/`, and `training.png`
/// redrawn every 5.
pub(crate) fn snapshot_and_plot(
    out: &Path,
    ck: &mut Checkpoint,
    updates: u64,
    curve: &[[f64; 4]],
    algo: &str,
) -> anyhow::Result<()> {
    if updates % super::SNAPSHOT_EVERY == 0 {
        let dir = out.join("checkpoints");
        std::fs::create_dir_all(&dir)?;
        ck.save(&dir.join(format!("update-{updates:05}.json")))?;
    }
    if updates % 5 == 1 {
        super::plot::training(&out.join("training.png"), curve, algo, &ck.meta.scenario)?;
    }
    Ok(())
}

/// Scenarios and world seeds of training episodes `first .. first + count`.
pub(crate) fn pick_episodes(
    seed: u64,
    first: u64,
    count: usize,
    scen: &ScenarioSet,
    ranges: &[[usize; 2]],
) -> (Vec<Arc<Scenario>>, Vec<u64>) {
    episode_specs(seed, first, count, scen, ranges)
        .into_iter()
        .map(|s| (s.scenario, s.world_seed))
        .unzip()
}

/// Training episodes `first .. first + count`: episode k's scenario file and drone
/// count (from (seed, AGNT, k)), world seed (from (seed, TRAI, k)) and MAPPO's
/// action-sampling seed (from (seed, SAMP, k)).
pub(crate) fn episode_specs(
    seed: u64,
    first: u64,
    count: usize,
    scen: &ScenarioSet,
    ranges: &[[usize; 2]],
) -> Vec<EpisodeSpec> {
    (0..count as u64)
        .map(|e| {
            let k = first + e;
            let mut pick = Rng::new(derive_seed(seed, &[AGENTS_STREAM, k]));
            let si = pick.below(scen.len());
            let [lo, hi] = ranges[si];
            let n = lo + pick.below(hi - lo + 1);
            EpisodeSpec {
                index: k,
                file: si as u32,
                scenario: Arc::clone(&scen[si][&n]),
                world_seed: derive_seed(seed, &[TRAIN_STREAM, k]),
                sample_seed: derive_seed(seed, &[SAMPLE_STREAM, k]),
            }
        })
        .collect()
}

/// Checkpoint metadata of a fresh run.
pub(crate) fn metadata(
    loaded: &[Scenario],
    files: &[String],
    net: NetConfig,
    action_repeat: u32,
    action_smoothing: f64,
    hyperparameters: serde_json::Value,
    seed: u64,
) -> Metadata {
    let s = &loaded[0];
    Metadata {
        format: checkpoint::FORMAT.into(),
        format_version: checkpoint::FORMAT_VERSION,
        // The caller sets its run's `--obs-layout`.
        obs_layout_version: flock::obs::OBS_LAYOUT_VERSION,
        net,
        v_max_m_s: s.config.v_max_m_s,
        action_repeat,
        action_smoothing,
        airframe: s.config.airframe.clone(),
        scenario: loaded
            .iter()
            .map(|s| s.config.name.as_str())
            .collect::<Vec<_>>()
            .join("+"),
        scenario_file: files.join(","),
        hyperparameters,
        seed,
        env_steps: 0,
        updates: 0,
        git_commit: git_commit(),
        resumed_git_commits: Vec::new(),
        obs_norm_count: 0.0,
        weights_file: String::new(),
        weights_bytes: 0,
        weights_fnv64: String::new(),
        eval: None,
    }
}

/// The checkpoint a resumed run continues from: the one its train state recorded
/// (`embedded`, written with it, so the two always match), its weights beside
/// `policy_json`; for a train state without one (written before 2026-12-24),
/// `policy_json`, which must be at the state's update.
pub(crate) fn resumed_checkpoint(
    policy_json: &Path,
    state_json: &Path,
    embedded: Option<Metadata>,
    updates: u64,
) -> anyhow::Result<Checkpoint> {
    let ck = match embedded {
        Some(meta) => Checkpoint::from_meta(policy_json.parent().unwrap_or(Path::new(".")), meta)
            .with_context(|| {
            format!(
                "--resume: loading the checkpoint {} records",
                state_json.display()
            )
        })?,
        None => Checkpoint::load(policy_json).context("--resume: loading the checkpoint")?,
    };
    if ck.meta.updates != updates {
        bail!(
            "--resume: {} is at update {} but {} at update {}: a write was interrupted; restore a matching pair",
            policy_json.display(),
            ck.meta.updates,
            state_json.display(),
            updates
        );
    }
    Ok(ck)
}

/// After the train state's JSON (the commit point of a save): writes `policy_json`
/// for `ck` (staged before), then renames the staged weights and `staged` files over
/// their names. A kill before this leaves the set readable through the staging files
/// ([`checkpoint::read_checked`]).
pub(crate) fn commit_set(
    ck: &Checkpoint,
    policy_json: &Path,
    staged: &[std::path::PathBuf],
) -> anyhow::Result<()> {
    ck.write_json(policy_json)?;
    checkpoint::commit_pending(&policy_json.with_extension("safetensors"))?;
    for p in staged {
        checkpoint::commit_pending(p)?;
    }
    Ok(())
}

/// Creates metrics.csv with `header`, keeping (on `resume`) the rows of updates
/// up to `updates` already in it.
pub(crate) fn open_csv(
    path: &Path,
    header: &str,
    resume: bool,
    updates: u64,
) -> anyhow::Result<std::fs::File> {
    let mut rows = vec![header.to_string()];
    if resume {
        if let Ok(text) = std::fs::read_to_string(path) {
            rows.extend(
                text.lines()
                    .skip(1)
                    .filter(|l| {
                        l.split(',')
                            .next()
                            .and_then(|u| u.parse::<u64>().ok())
                            .is_some_and(|u| u <= updates)
                    })
                    .map(str::to_string),
            );
        }
    }
    // The kept rows replace the file atomically (a kill here loses no row), and the
    // run appends to it.
    let mut text = rows.join("\n");
    text.push('\n');
    policy::checkpoint::write_atomic(path, text.as_bytes())?;
    std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .with_context(|| format!("opening {} to append", path.display()))
}

/// The training progress bar, at `at` of `steps` agent steps.
pub(crate) fn progress_bar(steps: u64, at: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} train [{bar:25}] {human_pos}/{human_len} agent-steps {per_sec} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_position(at.min(steps));
    bar.reset_eta();
    bar
}

/// Averages over the episodes of one update, as metrics.csv reports them.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct EpisodeAverages {
    /// Mean episode return (per drone).
    pub ret: f64,
    /// Success rate.
    pub success: f64,
    /// Collision rate.
    pub collision: f64,
    /// Deconfliction rate.
    pub deconfliction: f64,
    /// Reward terms goal .. corridor.
    pub terms: [f64; 6],
    /// Hit obstacle, drone, ground, ceiling.
    pub hits: [f64; 4],
    /// Share timed out.
    pub timeout: f64,
}

impl EpisodeAverages {
    pub(crate) fn of(eps: &[EpisodeOut]) -> Self {
        let ne = eps.len().max(1) as f64;
        let avg = |f: &dyn Fn(&EpisodeOut) -> f64| eps.iter().map(f).sum::<f64>() / ne;
        let mut terms = [0.0; 6];
        for (k, t) in terms.iter_mut().enumerate() {
            *t = avg(&|e| e.terms[k]);
        }
        let mut hits = [0.0; 4];
        for (k, t) in hits.iter_mut().enumerate() {
            *t = avg(&|e| e.collisions[k]);
        }
        Self {
            ret: avg(&|e| e.terms[6]),
            success: avg(&|e| e.metrics.success_rate),
            collision: avg(&|e| e.metrics.collision_rate),
            deconfliction: avg(&|e| e.metrics.deconfliction_rate),
            terms,
            hits,
            timeout: avg(&|e| e.timeouts),
        }
    }

    /// `mean_return,success_rate,collision_rate,deconfliction_rate,r_goal..r_corridor`.
    pub(crate) fn head_columns(&self) -> String {
        format!(
            "{:.4},{:.4},{:.4},{:.4},{}",
            self.ret,
            self.success,
            self.collision,
            self.deconfliction,
            self.terms
                .iter()
                .map(|t| format!("{t:.4}"))
                .collect::<Vec<_>>()
                .join(",")
        )
    }

    /// `hit_obstacle,hit_drone,hit_ground,hit_ceiling,timeout`.
    pub(crate) fn tail_columns(&self) -> String {
        format!(
            "{},{:.4}",
            self.hits
                .iter()
                .map(|t| format!("{t:.4}"))
                .collect::<Vec<_>>()
                .join(","),
            self.timeout
        )
    }
}

/// The final evaluation (`episodes` per scenario file, at its largest drone count,
/// seeds from [`EVAL_SEED`]): per scenario (name@N, summary) and the eval.json value.
pub(crate) fn final_eval(
    out: &Path,
    ck: &Checkpoint,
    scen: &ScenarioSet,
    episodes: usize,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<(Vec<(String, Summary)>, serde_json::Value)> {
    let mut eval = Vec::new();
    let mut all = serde_json::Map::new();
    for by_n in scen {
        let Some(sc) = by_n.values().next_back() else {
            continue;
        };
        let ctl = PolicyController::from_checkpoint(
            &ck.actor_checkpoint()?,
            sc,
            format!("policy:{}", out.display()),
        )?;
        let results: Vec<_> = pool.install(|| {
            (0..episodes)
                .into_par_iter()
                .map(|k| {
                    let mut c = ctl.clone();
                    flock::episode::run(sc, &mut c, k, episode_seed(EVAL_SEED, k as u64), None)
                })
                .collect()
        });
        let summary = Summary::of(&results.iter().map(|r| r.metrics).collect::<Vec<_>>());
        let info = report::RunInfo {
            controller: format!("policy:{}", out.display()),
            seed: EVAL_SEED,
        };
        let key = format!("{}@{}", sc.config.name, sc.config.agents);
        all.insert(key.clone(), report::summary_json(&summary, sc, &info));
        eval.push((key, summary));
    }
    let json = serde_json::Value::Object(all);
    checkpoint::write_atomic(
        &out.join("eval.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    Ok((eval, json))
}
