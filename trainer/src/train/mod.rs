//! `trainer train`: MAPPO — one parameter-shared policy for every drone, trained
//! with PPO against a centralised, permutation-invariant critic (centralised
//! training, decentralised execution).
//!
//! Writes into `--out DIR`:
//! - `policy.json` + `policy.safetensors`: the latest checkpoint (what
//!   `trainer eval --controller policy:DIR` flies), every update; a copy every
//!   [`SNAPSHOT_EVERY`] updates in `checkpoints/`;
//! - `train_state.json` + `train_state.safetensors`: what `--resume` needs besides
//!   the checkpoint (Adam moments and step count, value normaliser, counters, the
//!   hyperparameters and the training curve);
//! - `metrics.csv` (one row per update), `training.png` (return, success and
//!   collision rate vs agent steps), and `eval.json` (a final evaluation).
//!
//! # Determinism and `--resume`
//! Everything random derives from `--seed`: the initial weights, and per update u
//! the action-sampling stream and the minibatch shuffle (seeded from (seed, u)),
//! and per training episode k its world and drone count (from (seed, k)). Each
//! update collects whole episodes, so no environment state spans two updates.
//! Resuming therefore restores exactly: weights, Adam state, observation and value
//! normalisers, counters and the derived RNG streams; a resumed run continues as
//! the uninterrupted run would have (candle runs single-threaded and every
//! environment is stepped by one thread at a time). Not restored: the progress
//! bar's rate and ETA, and wall time spent in a run that was killed between two
//! checkpoints. The hyperparameters of the resumed run are the stored ones (only
//! `--steps` may change).
//!
//! # Threads
//! `RAYON_NUM_THREADS` is set to 1 for candle (its CPU matmul would otherwise use
//! a rayon pool for tiny per-decision matrices, 20× slower here); environments
//! are stepped on the trainer's own pool of `--threads` threads. Letting candle
//! use 2 threads for the PPO update's minibatches (thousands of rows) measured
//! no faster here (≈ 85–100 µs per sample per update either way, on a loaded
//! machine), so the update stays single-threaded and bit-reproducible.

pub mod plot;
pub mod ppo;
pub mod rollout;

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use candle_core::Tensor;
use flock::metrics::Summary;
use flock::obs::{ObsLayout, OBS_LAYOUT_VERSION};
use flock::rng::{derive_seed, episode_seed, Rng};
use flock::scenario::Scenario;
use policy::checkpoint::{self, Checkpoint, Metadata};
use policy::net::{ActorCritic, NetConfig};
use policy::norm::RunningMeanStd;
use policy::optim::Adam;
use policy::PolicyController;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use ppo::Hyper;

/// A copy of the checkpoint is kept every this many updates.
pub const SNAPSHOT_EVERY: u64 = 25;
/// Root seed of the final evaluation (its episode seeds are `episode_seed(EVAL_SEED, k)`,
/// disjoint from the training streams, which derive from (seed, TRAIN_STREAM, k)).
pub const EVAL_SEED: u64 = 1_000_003;

const INIT_STREAM: u64 = 0x494E_4954; // "INIT"
const TRAIN_STREAM: u64 = 0x5452_4149; // "TRAI"
const AGENTS_STREAM: u64 = 0x4147_4E54; // "AGNT"
const SAMPLE_STREAM: u64 = 0x5341_4D50; // "SAMP"
const SHUFFLE_STREAM: u64 = 0x5348_5546; // "SHUF"

/// Arguments of `trainer train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Scenario TOML file; repeat to train one policy on several (one is drawn per
    /// episode, uniformly). They must share the observation layout and v_max.
    #[arg(long, required = true)]
    pub scenario: Vec<PathBuf>,
    /// Algorithm (only `mappo`).
    #[arg(long, default_value = "mappo")]
    pub algo: String,
    /// Output folder (checkpoints, metrics.csv, training.png, eval.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after this many agent control steps (in total, counting resumed ones).
    #[arg(long, default_value_t = 2_000_000)]
    pub steps: u64,
    /// Root seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Continue from the checkpoint and train state in `--out`.
    #[arg(long)]
    pub resume: bool,
    /// Drone counts to train on, `MIN..MAX` (inclusive; one drawn per episode):
    /// once for every scenario, or once per `--scenario` in the same order
    /// (default: each scenario's own count).
    #[arg(long)]
    pub agents_range: Vec<String>,
    /// Override the scenario's episode timeout (s), e.g. for short smoke runs.
    #[arg(long)]
    pub max_time_s: Option<f64>,
    /// Threads stepping environments.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Episodes collected per update.
    #[arg(long)]
    pub envs: Option<usize>,
    /// PPO epochs per update.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Minibatches per epoch.
    #[arg(long)]
    pub minibatches: Option<usize>,
    /// Adam learning rate.
    #[arg(long)]
    pub lr: Option<f64>,
    /// Anneal the learning rate linearly to a tenth of `--lr` at `--steps` (the
    /// schedule follows `--steps`, also when a resumed run changes it).
    #[arg(long)]
    pub lr_decay: bool,
    /// Entropy coefficient.
    #[arg(long)]
    pub ent_coef: Option<f64>,
    /// Value clipping ε in normalised units (0: off).
    #[arg(long)]
    pub value_clip: Option<f64>,
    /// Control ticks a decision is held.
    #[arg(long)]
    pub action_repeat: Option<u32>,
    /// Setpoint smoothing α in [0, 1) (0: none).
    #[arg(long)]
    pub action_smoothing: Option<f64>,
    /// Hidden width of the networks.
    #[arg(long)]
    pub hidden: Option<usize>,
    /// Episodes of the final evaluation (0: none).
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
}

/// What `--resume` needs besides the checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrainState {
    updates: u64,
    env_steps: u64,
    episodes: u64,
    wall_s: f64,
    adam_steps: u64,
    value_norm: [f64; 3],
    hyper: Hyper,
    agents_ranges: Vec<[usize; 2]>,
    max_time_s: Option<f64>,
    seed: u64,
    scenario_files: Vec<String>,
    /// (agent steps, mean return, success, collision) per update.
    curve: Vec<[f64; 4]>,
    state_bytes: u64,
    state_fnv64: String,
}

/// Parses `MIN..MAX`.
pub fn parse_range(s: &str) -> anyhow::Result<[usize; 2]> {
    let (a, b) = s
        .split_once("..")
        .with_context(|| format!("--agents-range `{s}`: expected MIN..MAX, e.g. 5..20"))?;
    let a: usize = a
        .trim()
        .parse()
        .with_context(|| format!("--agents-range `{s}`: MIN"))?;
    let b: usize = b
        .trim()
        .trim_start_matches('=')
        .parse()
        .with_context(|| format!("--agents-range `{s}`: MAX"))?;
    if a == 0 || b < a {
        bail!("--agents-range `{s}`: need 1 ≤ MIN ≤ MAX");
    }
    Ok([a, b])
}

fn git_commit() -> Option<String> {
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

const CSV_HEADER: &str = "update,env_steps,wall_s,episodes,mean_return,success_rate,collision_rate,deconfliction_rate,r_goal,r_collision,r_separation,r_cohesion,r_alignment,r_corridor,policy_loss,value_loss,entropy,approx_kl,clip_frac,grad_norm,action_std,samples,env_s,infer_s,update_s,agent_steps_per_s,hit_obstacle,hit_drone,hit_ground,hit_ceiling,timeout";

/// What one run of [`run`] ends with (for tests).
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// (agent steps, mean return, success, collision) per update, resumed ones included.
    pub curve: Vec<[f64; 4]>,
    /// Final evaluation per scenario (name, summary at its largest drone count).
    pub eval: Vec<(String, Summary)>,
}

/// Runs `trainer train`.
pub fn run(a: &TrainArgs) -> anyhow::Result<TrainOutcome> {
    if a.algo != "mappo" {
        bail!("--algo {}: only `mappo` is implemented", a.algo);
    }
    // Candle single-threaded (see the module docs); our pool is sized explicitly.
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.max(1))
        .build()
        .context("building the environment thread pool")?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let policy_json = a.out.join("policy.json");
    let state_json = a.out.join("train_state.json");

    let (mut st, mut ck, mut opt) = if a.resume {
        resume(a, &policy_json, &state_json)?
    } else {
        fresh(a)?
    };
    // Per scenario file: its scenarios by drone count.
    let mut scen: Vec<BTreeMap<usize, Arc<Scenario>>> = Vec::new();
    for (file, range) in st.scenario_files.iter().zip(&st.agents_ranges) {
        let mut base = Scenario::load(Path::new(file))
            .map_err(anyhow::Error::new)
            .with_context(|| format!("loading the scenario {file}"))?;
        if let Some(t) = st.max_time_s {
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
    let first = Arc::clone(scen[0].values().next().context("no scenario")?);
    let v_max = first.config.v_max_m_s;
    for by_n in &scen {
        let s = by_n.values().next().context("no scenario")?;
        if ObsLayout::of(s).len() != ck.meta.net.obs_dim || s.config.v_max_m_s != v_max {
            bail!(
                "--scenario {}: its observation length ({}) or v_max ({} m/s) differs from the policy's ({}, {} m/s); scenarios trained together must share sensing and v_max",
                s.source.display(),
                ObsLayout::of(s).len(),
                s.config.v_max_m_s,
                ck.meta.net.obs_dim,
                v_max
            );
        }
    }
    let h = st.hyper.clone();
    let mut value_norm = RunningMeanStd {
        mean: vec![st.value_norm[0]],
        var: vec![st.value_norm[1]],
        count: st.value_norm[2],
    };

    // metrics.csv: keep rows of updates already in the checkpoint.
    let csv_path = a.out.join("metrics.csv");
    let mut rows = vec![CSV_HEADER.to_string()];
    if a.resume {
        if let Ok(text) = std::fs::read_to_string(&csv_path) {
            rows.extend(
                text.lines()
                    .skip(1)
                    .filter(|l| {
                        l.split(',')
                            .next()
                            .and_then(|u| u.parse::<u64>().ok())
                            .is_some_and(|u| u <= st.updates)
                    })
                    .map(str::to_string),
            );
        }
    }
    let mut csv = std::fs::File::create(&csv_path)
        .with_context(|| format!("creating {}", csv_path.display()))?;
    writeln!(csv, "{}", rows.join("\n"))?;

    let bar = indicatif::ProgressBar::new(a.steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} train [{bar:25}] {human_pos}/{human_len} agent-steps {per_sec} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_position(st.env_steps.min(a.steps));
    bar.reset_eta();
    let t_run = Instant::now();
    let wall0 = st.wall_s;
    while st.env_steps < a.steps {
        let u = st.updates;
        let mut scenarios = Vec::with_capacity(h.envs);
        let mut seeds = Vec::with_capacity(h.envs);
        for e in 0..h.envs as u64 {
            let k = st.episodes + e;
            let mut pick = Rng::new(derive_seed(st.seed, &[AGENTS_STREAM, k]));
            let si = pick.below(scen.len());
            let [lo, hi] = st.agents_ranges[si];
            let n = lo + pick.below(hi - lo + 1);
            scenarios.push(Arc::clone(&scen[si][&n]));
            seeds.push(derive_seed(st.seed, &[TRAIN_STREAM, k]));
        }
        let mut rng = Rng::new(derive_seed(st.seed, &[SAMPLE_STREAM, u]));
        let (mut batch, rs) = rollout::collect(
            &ck.net,
            &ck.obs_norm,
            &value_norm,
            &scenarios,
            &seeds,
            &h,
            v_max,
            &mut rng,
            &pool,
        )?;
        ck.obs_norm.update(&batch.raw_obs);
        batch.raw_obs = Vec::new();
        value_norm.update(&batch.returns);
        if h.lr_decay {
            let frac = (st.env_steps as f64 / a.steps.max(1) as f64).min(1.0);
            opt.lr = h.lr * (1.0 - 0.9 * frac);
        }
        let t_up = Instant::now();
        let mut srng = Rng::new(derive_seed(st.seed, &[SHUFFLE_STREAM, u]));
        let us = ppo::update(&ck.net, &mut opt, &batch, &value_norm, &h, &mut srng, &pool)?;
        let update_s = t_up.elapsed().as_secs_f64();

        st.updates += 1;
        st.episodes += h.envs as u64;
        st.env_steps += rs.agent_steps;
        st.wall_s = wall0 + t_run.elapsed().as_secs_f64();
        st.adam_steps = opt.steps;
        st.value_norm = [value_norm.mean[0], value_norm.var[0], value_norm.count];
        let ne = rs.episodes.len().max(1) as f64;
        let avg =
            |f: &dyn Fn(&rollout::EpisodeOut) -> f64| rs.episodes.iter().map(f).sum::<f64>() / ne;
        let ret = avg(&|e| e.terms[6]);
        let succ = avg(&|e| e.metrics.success_rate);
        let coll = avg(&|e| e.metrics.collision_rate);
        let deconf = avg(&|e| e.metrics.deconfliction_rate);
        st.curve.push([st.env_steps as f64, ret, succ, coll]);
        let secs = rs.env_s + rs.infer_s + update_s;
        let row = format!(
            "{},{},{:.2},{},{:.4},{:.4},{:.4},{:.4},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{:.3},{:.3},{:.3},{:.1},{},{:.4}",
            st.updates,
            st.env_steps,
            st.wall_s,
            st.episodes,
            ret,
            succ,
            coll,
            deconf,
            (0..6).map(|k| format!("{:.4}", avg(&|e| e.terms[k]))).collect::<Vec<_>>().join(","),
            us.policy_loss,
            us.value_loss,
            us.entropy,
            us.approx_kl,
            us.clip_frac,
            us.grad_norm,
            us.std,
            batch.len(),
            rs.env_s,
            rs.infer_s,
            update_s,
            rs.agent_steps as f64 / secs.max(1e-9),
            (0..4)
                .map(|k| format!("{:.4}", avg(&|e| e.collisions[k])))
                .collect::<Vec<_>>()
                .join(","),
            avg(&|e| e.timeouts),
        );
        writeln!(csv, "{row}")?;
        csv.flush()?;
        ck.meta.env_steps = st.env_steps;
        ck.meta.updates = st.updates;
        save_all(&a.out, &mut ck, &opt, &mut st)?;
        if st.updates % SNAPSHOT_EVERY == 0 {
            let dir = a.out.join("checkpoints");
            std::fs::create_dir_all(&dir)?;
            ck.save(&dir.join(format!("update-{:05}.json", st.updates)))?;
        }
        if st.updates % 5 == 1 {
            plot::training(&a.out.join("training.png"), &st.curve, &ck.meta.scenario)?;
        }
        bar.set_position(st.env_steps.min(a.steps));
        bar.set_message(format!(
            "upd {} ret {ret:.1} succ {succ:.2} coll {coll:.2} std {:.2}",
            st.updates, us.std
        ));
    }
    bar.finish_and_clear();
    plot::training(&a.out.join("training.png"), &st.curve, &ck.meta.scenario)?;
    let mut eval = Vec::new();
    if a.eval_episodes > 0 {
        let mut all = serde_json::Map::new();
        for by_n in &scen {
            let Some(sc) = by_n.values().next_back() else {
                continue;
            };
            let ctl =
                PolicyController::from_checkpoint(&ck, sc, format!("policy:{}", a.out.display()))?;
            let results: Vec<_> = pool.install(|| {
                (0..a.eval_episodes)
                    .into_par_iter()
                    .map(|k| {
                        let mut c = ctl.clone();
                        flock::episode::run(sc, &mut c, k, episode_seed(EVAL_SEED, k as u64), None)
                    })
                    .collect()
            });
            let summary = Summary::of(&results.iter().map(|r| r.metrics).collect::<Vec<_>>());
            let info = report::RunInfo {
                controller: format!("policy:{}", a.out.display()),
                seed: EVAL_SEED,
            };
            let key = format!("{}@{}", sc.config.name, sc.config.agents);
            all.insert(key.clone(), report::summary_json(&summary, sc, &info));
            eval.push((key, summary));
        }
        let json = serde_json::Value::Object(all);
        checkpoint::write_atomic(
            &a.out.join("eval.json"),
            serde_json::to_string_pretty(&json)?.as_bytes(),
        )?;
        ck.meta.eval = Some(json);
        save_all(&a.out, &mut ck, &opt, &mut st)?;
    }
    Ok(TrainOutcome {
        curve: st.curve.clone(),
        eval,
    })
}

fn fresh(a: &TrainArgs) -> anyhow::Result<(TrainState, Checkpoint, Adam)> {
    let mut loaded = Vec::new();
    for f in &a.scenario {
        loaded.push(
            Scenario::load(f)
                .map_err(anyhow::Error::new)
                .with_context(|| format!("--scenario {}", f.display()))?,
        );
    }
    let s = loaded
        .first()
        .context("--scenario: at least one is needed")?;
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
    let mut h = Hyper::default();
    if let Some(v) = a.envs {
        h.envs = v.max(1);
    }
    if let Some(v) = a.epochs {
        h.epochs = v;
    }
    if let Some(v) = a.minibatches {
        h.minibatches = v.max(1);
    }
    if let Some(v) = a.lr {
        h.lr = v;
    }
    h.lr_decay = a.lr_decay;
    if let Some(v) = a.ent_coef {
        h.ent_coef = v;
    }
    if let Some(v) = a.value_clip {
        if !(v >= 0.0 && v.is_finite()) {
            bail!("--value-clip {v}: must be ≥ 0 (0: off)");
        }
        h.value_clip = v;
    }
    if let Some(v) = a.action_repeat {
        h.action_repeat = v.max(1);
    }
    if let Some(v) = a.action_smoothing {
        if !(0.0..1.0).contains(&v) {
            bail!("--action-smoothing {v}: must be in [0, 1)");
        }
        h.action_smoothing = v;
    }
    if let Some(v) = a.hidden {
        h.hidden = v;
    }
    let d = ObsLayout::of(s).len();
    let mut cfg = NetConfig::new(d);
    cfg.hidden = h.hidden;
    cfg.embed = h.hidden;
    cfg.log_std_init = h.log_std_init;
    cfg.log_std_init_z = h.log_std_init_z;
    let net = ActorCritic::new(cfg, derive_seed(a.seed, &[INIT_STREAM]))?;
    let meta = Metadata {
        format: checkpoint::FORMAT.into(),
        format_version: checkpoint::FORMAT_VERSION,
        obs_layout_version: OBS_LAYOUT_VERSION,
        net: cfg,
        v_max_m_s: s.config.v_max_m_s,
        action_repeat: h.action_repeat,
        action_smoothing: h.action_smoothing,
        airframe: s.config.airframe.clone(),
        scenario: loaded
            .iter()
            .map(|s| s.config.name.as_str())
            .collect::<Vec<_>>()
            .join("+"),
        scenario_file: files.join(","),
        hyperparameters: serde_json::to_value(&h)?,
        seed: a.seed,
        env_steps: 0,
        updates: 0,
        git_commit: git_commit(),
        obs_norm_count: 0.0,
        weights_file: String::new(),
        weights_bytes: 0,
        weights_fnv64: String::new(),
        eval: None,
    };
    let ck = Checkpoint {
        meta,
        net,
        obs_norm: RunningMeanStd::new(d),
    };
    let opt = Adam::new(h.lr, h.adam_eps);
    let st = TrainState {
        updates: 0,
        env_steps: 0,
        episodes: 0,
        wall_s: 0.0,
        adam_steps: 0,
        value_norm: [0.0, 1.0, 0.0],
        hyper: h,
        agents_ranges: ranges,
        max_time_s: a.max_time_s,
        seed: a.seed,
        scenario_files: files,
        curve: Vec::new(),
        state_bytes: 0,
        state_fnv64: String::new(),
    };
    Ok((st, ck, opt))
}

fn resume(
    a: &TrainArgs,
    policy_json: &Path,
    state_json: &Path,
) -> anyhow::Result<(TrainState, Checkpoint, Adam)> {
    let text = std::fs::read(state_json)
        .with_context(|| format!("--resume: reading {}", state_json.display()))?;
    let st: TrainState = serde_json::from_slice(&text)
        .with_context(|| format!("--resume: {} is not a train state", state_json.display()))?;
    let ck = Checkpoint::load(policy_json).context("--resume: loading the checkpoint")?;
    if ck.meta.updates != st.updates {
        bail!(
            "--resume: {} is at update {} but {} at update {}: a write was interrupted; restore a matching pair",
            policy_json.display(),
            ck.meta.updates,
            state_json.display(),
            st.updates
        );
    }
    let tensors: HashMap<String, Tensor> = checkpoint::read_tensors(
        &state_json.with_extension("safetensors"),
        st.state_bytes,
        &st.state_fnv64,
    )
    .context("--resume: loading the optimiser state")?;
    let mut opt = Adam::new(st.hyper.lr, st.hyper.adam_eps);
    opt.restore(&tensors, st.adam_steps);
    let asked: Vec<String> = a.scenario.iter().map(|f| f.display().to_string()).collect();
    if asked != st.scenario_files {
        eprintln!(
            "note: --resume continues on {} (the scenarios it started with), not {}",
            st.scenario_files.join(", "),
            asked.join(", ")
        );
    }
    Ok((st, ck, opt))
}

/// Writes the train state's tensors, the checkpoint, then the train state's JSON
/// (the last rename marks a consistent set).
fn save_all(
    dir: &Path,
    ck: &mut Checkpoint,
    opt: &Adam,
    st: &mut TrainState,
) -> anyhow::Result<()> {
    let state_json = dir.join("train_state.json");
    let t: BTreeMap<String, Tensor> = opt.state_tensors();
    let (bytes, sum) = checkpoint::write_tensors(&state_json.with_extension("safetensors"), &t)?;
    st.state_bytes = bytes;
    st.state_fnv64 = sum;
    ck.save(&dir.join("policy.json"))?;
    checkpoint::write_atomic(&state_json, &serde_json::to_vec_pretty(st)?)?;
    Ok(())
}

#[cfg(test)]
mod tests;
