//! `trainer train`: MAPPO (`--algo mappo`, the default) — one parameter-shared
//! policy for every drone, trained with PPO against a centralised,
//! permutation-invariant critic (centralised training, decentralised execution) —
//! or MADDPG (`--algo maddpg`, see [`maddpg`]) on the same scenarios, observation,
//! action and reward. Flags of one algorithm given with the other are errors.
//! [`curves`] draws several runs' training curves on one plot.
//!
//! Writes into `--out DIR`:
//! - `policy.json` + `policy.safetensors`: the latest checkpoint (what
//!   `trainer eval --controller policy:DIR` flies), every `--save-every` updates
//!   (default: every update for MAPPO, every [`MADDPG_SAVE_EVERY`] for MADDPG, whose
//!   replay buffer is ≈ 130 MB) and after the last; a copy every
//!   [`SNAPSHOT_EVERY`] updates in `checkpoints/`;
//! - `train_state.json` + `train_state.safetensors`: what `--resume` needs besides
//!   the checkpoint (Adam moments and step count, value normaliser, counters, the
//!   hyperparameters and the training curve);
//! - `metrics.csv` (one row per update), `training.png` (return, success and
//!   collision rate vs agent steps), and `eval.json` (a final evaluation).
//!
//! The resumable state is written as one atomic set: the new weights, optimiser
//! state (and MADDPG's replay buffer) are staged as `<file>.pending`, then
//! `train_state.json` (which records each file's size and checksum and the
//! checkpoint's metadata) is renamed in, then `policy.json`, then the staging files
//! are renamed over their names. Readers take a staging file where the named file
//! disagrees with its record ([`policy::checkpoint::read_checked`]), so a run killed
//! at any point resumes from the last or the new state, and `policy:DIR` always
//! loads a matching pair.
//!
//! # Determinism and `--resume`
//! Everything random derives from `--seed`: the initial weights, per update u the
//! minibatch shuffle (seeded from (seed, u)), and per training episode k its world,
//! drone count and action-sampling stream (from (seed, k)). Each update collects
//! whole episodes, so no environment state spans two updates; and an episode's
//! experience depends on nothing but its seeds and the parameters (the rollout's
//! inference gives a row the same bits whatever shares its batch, see
//! [`policy::plain`]), so rollout workers ([`dist`], `--workers`) running shares of
//! an update give exactly what one process gives.
//! Resuming therefore restores exactly: weights, Adam state, observation and value
//! normalisers, counters and the derived RNG streams; a resumed run continues as
//! the uninterrupted run would have (candle runs single-threaded and every
//! environment is stepped by one thread at a time). Not restored: the progress
//! bar's rate and ETA, and wall time spent in a run that was killed between two
//! checkpoints. The hyperparameters of the resumed run are the stored ones (only
//! `--steps` may change).
//!
//! `--init-from CHECKPOINT` is not a resume: it starts a fresh run (its own seed,
//! counters, optimiser and value normaliser) from a trained policy's weights and
//! observation normaliser, upgraded to the current observation layout
//! ([`Checkpoint::upgraded`]); the train state records where it started.
//!
//! # Threads
//! `RAYON_NUM_THREADS` is set to 1 for candle (its CPU matmul would otherwise use
//! a rayon pool for small matrices); rollouts do not use candle
//! ([`policy::plain::RolloutNet`]); environments are stepped on the trainer's own
//! pool of `--threads` threads. Letting candle
//! use 2 threads for the PPO update's minibatches (thousands of rows) measured
//! no faster here (≈ 85–100 µs per sample per update either way, on a loaded
//! machine), so candle stays single-threaded; the update instead runs the parts of a
//! minibatch (at most [`ppo::PART_ROWS`] samples each) on the trainer's pool, and
//! adds their gradients in part order: the same bits for any thread count and on
//! any x86-64 CPU (see [`ppo`]).

mod common;
pub mod curves;
pub mod dist;
pub mod maddpg;
pub mod plot;
pub mod ppo;
pub mod rollout;

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use candle_core::Tensor;
use flock::metrics::Summary;
use flock::rng::{derive_seed, Rng};
use policy::checkpoint::{self, Checkpoint};
use policy::net::{ActorCritic, NetConfig};
use policy::norm::RunningMeanStd;
use policy::optim::Adam;
use serde::{Deserialize, Serialize};

use ppo::Hyper;

/// A copy of the checkpoint is kept every this many updates.
pub const SNAPSHOT_EVERY: u64 = 25;
/// MADDPG's default `--save-every`: writing its replay buffer (≈ 130 MB) after every
/// update cost ≈ 15 % of a corridor-route run's wall time.
pub const MADDPG_SAVE_EVERY: u64 = 10;

/// Whether update `updates` writes the resumable state: every `every` updates, and
/// after the `last` one of the run.
pub(crate) fn save_due(updates: u64, every: u64, last: bool) -> bool {
    last || updates % every.max(1) == 0
}
/// Root seed of the final evaluation (its episode seeds are `episode_seed(EVAL_SEED, k)`,
/// disjoint from the training streams, which derive from (seed, TRAIN_STREAM, k)).
pub const EVAL_SEED: u64 = 1_000_003;

const INIT_STREAM: u64 = 0x494E_4954; // "INIT"
const SHUFFLE_STREAM: u64 = 0x5348_5546; // "SHUF"

/// Arguments of `trainer train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Scenario TOML file; repeat to train one policy on several (one is drawn per
    /// episode, uniformly). They must share the observation layout and v_max.
    #[arg(long, required = true)]
    pub scenario: Vec<PathBuf>,
    /// Algorithm: `mappo` (PPO, on-policy) or `maddpg` (off-policy, see `maddpg`).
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
    /// Observation layout version of a fresh run (2, 3, 4 or 5; `flock::obs`), default
    /// `flock::obs::OBS_LAYOUT_VERSION`. Version 4 adds the distance to the next bend;
    /// version 5 also points the goal slice along the corridor's route.
    /// A resumed or `--init-from` run keeps its checkpoint's (another one is an error).
    #[arg(long)]
    pub obs_layout: Option<u32>,
    /// With `--resume`: continue on the `--scenario` files and `--agents-range` given
    /// now instead of those the run started with (a new curriculum stage; weights,
    /// normalisers, optimiser, counters and RNG streams carry on).
    #[arg(long, requires = "resume")]
    pub new_stage: bool,
    /// Start a fresh run (new optimiser, counters and value normaliser) from the weights
    /// and observation normaliser of a trained MAPPO checkpoint (its `policy.json` or its
    /// folder): fine-tuning on new scenarios. A layout-2 checkpoint is upgraded to the
    /// current layout with zero weights on the new inputs, so it starts acting exactly
    /// as it did. The hidden width, action repeat and smoothing are the checkpoint's.
    #[arg(long, conflicts_with = "resume")]
    pub init_from: Option<PathBuf>,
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
    /// PPO epochs per update (MAPPO only).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Minibatches per epoch (MAPPO only).
    #[arg(long)]
    pub minibatches: Option<usize>,
    /// Adam learning rate (MADDPG: the actor's).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Anneal the learning rate linearly to a tenth of `--lr` at `--steps` (the
    /// schedule follows `--steps`, also when a resumed run changes it; MAPPO only).
    #[arg(long)]
    pub lr_decay: bool,
    /// Value clipping ε in normalised units (0: off; MAPPO only).
    #[arg(long)]
    pub value_clip: Option<f64>,
    /// Entropy coefficient (MAPPO only).
    #[arg(long)]
    pub ent_coef: Option<f64>,
    /// Replay buffer size in agent transitions (MADDPG only).
    #[arg(long)]
    pub buffer: Option<usize>,
    /// Agent transitions per gradient step, whole swarm-steps (MADDPG only).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Polyak coefficient τ of the target networks (MADDPG only).
    #[arg(long)]
    pub tau: Option<f64>,
    /// Exploration noise std in units of v_max, `START` or `START..END`, annealed
    /// linearly over `--steps` (MADDPG only).
    #[arg(long)]
    pub noise_std: Option<String>,
    /// Agent transitions collected before learning starts (MADDPG only).
    #[arg(long)]
    pub warmup: Option<usize>,
    /// Sampled transitions per collected transition (MADDPG only).
    #[arg(long)]
    pub replay_ratio: Option<f64>,
    /// Critic learning rate (MADDPG only).
    #[arg(long)]
    pub critic_lr: Option<f64>,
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
    /// Stop after this many updates in total (resumed ones counted) even before
    /// `--steps`; the learning-rate schedule still follows `--steps`, so the updates
    /// done are exactly the first ones of the full run (MAPPO only; used to check a
    /// recipe's first updates against its shipped `metrics.csv`).
    #[arg(long)]
    pub stop_after_updates: Option<u64>,
    /// Write the resumable state (checkpoint, train state and MADDPG's replay buffer)
    /// every N updates and after the last one (default 1 for MAPPO, 10 for MADDPG).
    /// `metrics.csv` still gets every update; `--resume` continues from the last
    /// state written and drops the later rows, so a run killed between two writes
    /// redoes at most N − 1 updates, bit for bit as before.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub save_every: Option<u64>,
    /// Distributed rollouts (MAPPO only): serve each update's episodes to `trainer
    /// worker` processes (see `train::dist`), waiting for this many before the first
    /// update (up to `--worker-timeout-s`); bit for bit the same training as in one
    /// process, however many workers come and go.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub workers: Option<u64>,
    /// With `--workers`: episodes per chunk of work (chunks are handed out largest
    /// first).
    #[arg(long, requires = "workers", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub chunk_episodes: u64,
    /// With `--workers`: the endpoint workers connect to.
    #[arg(long, requires = "workers", default_value = "tcp/127.0.0.1:7460")]
    pub listen: String,
    /// With `--workers`: a zenoh JSON5 configuration file to start from (TLS, access
    /// control); `--listen` still replaces its listen endpoints.
    #[arg(long, requires = "workers")]
    pub zenoh_config: Option<PathBuf>,
    /// With `--workers`: the run's name (key prefix `starling/train/<run>`; workers give
    /// the same `--run`).
    #[arg(long, requires = "workers", default_value = "default")]
    pub run: String,
    /// With `--workers`: a chunk without a result this many seconds after it was handed
    /// out goes to another worker; with no live worker this long, the learner runs it.
    #[arg(long, requires = "workers", default_value_t = 60.0)]
    pub worker_timeout_s: f64,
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
    /// The checkpoint the run started from (`--init-from`), if any.
    #[serde(default)]
    init_from: Option<String>,
    /// (agent steps, mean return, success, collision) per update.
    curve: Vec<[f64; 4]>,
    state_bytes: u64,
    state_fnv64: String,
    /// The checkpoint's metadata at this update (its weights file beside it), so a
    /// resume takes the checkpoint written with this state even when `policy.json`
    /// was not rewritten yet (absent in train states from before 2026-12-24).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    checkpoint: Option<policy::checkpoint::Metadata>,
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

/// The commit this trainer binary was built from (`build.rs`: `git rev-parse HEAD` of
/// the workspace, `-dirty` when tracked files differed from it); None when it was
/// built outside a git checkout.
fn git_commit() -> Option<String> {
    let c = env!("STARLING_BUILD_COMMIT");
    (c != "unknown").then(|| c.to_string())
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

/// Runs `trainer train` with the algorithm of `--algo`.
pub fn run(a: &TrainArgs) -> anyhow::Result<TrainOutcome> {
    let given = |flags: &[(&str, bool)]| -> Vec<String> {
        flags
            .iter()
            .filter(|(_, g)| *g)
            .map(|(f, _)| format!("--{f}"))
            .collect()
    };
    match a.algo.as_str() {
        "mappo" => {
            let wrong = given(&[
                ("buffer", a.buffer.is_some()),
                ("batch", a.batch.is_some()),
                ("tau", a.tau.is_some()),
                ("noise-std", a.noise_std.is_some()),
                ("warmup", a.warmup.is_some()),
                ("replay-ratio", a.replay_ratio.is_some()),
                ("critic-lr", a.critic_lr.is_some()),
            ]);
            if !wrong.is_empty() {
                bail!("{}: MADDPG only; not with --algo mappo", wrong.join(", "));
            }
            run_mappo(a)
        }
        "maddpg" => {
            let wrong = given(&[
                ("epochs", a.epochs.is_some()),
                ("minibatches", a.minibatches.is_some()),
                ("ent-coef", a.ent_coef.is_some()),
                ("value-clip", a.value_clip.is_some()),
                ("lr-decay", a.lr_decay),
                ("stop-after-updates", a.stop_after_updates.is_some()),
                ("workers", a.workers.is_some()),
            ]);
            let wrong = [wrong, given(&[("init-from", a.init_from.is_some())])].concat();
            if !wrong.is_empty() {
                bail!("{}: MAPPO only; not with --algo maddpg", wrong.join(", "));
            }
            maddpg::run(a)
        }
        other => bail!("--algo {other}: expected `mappo` or `maddpg`"),
    }
}

/// `trainer train --algo mappo`.
fn run_mappo(a: &TrainArgs) -> anyhow::Result<TrainOutcome> {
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
    let (scen, v_max) = common::load_scenarios(
        &st.scenario_files,
        &st.agents_ranges,
        st.max_time_s,
        ck.meta.net.obs_dim,
        ck.meta.obs_layout_version,
    )?;
    let h = st.hyper.clone();
    let mut value_norm = RunningMeanStd {
        mean: vec![st.value_norm[0]],
        var: vec![st.value_norm[1]],
        count: st.value_norm[2],
    };

    let learner = match a.workers {
        None => None,
        Some(n) => Some(start_learner(a, n as usize, &ck, &st, &scen, v_max, &h)?),
    };
    // metrics.csv: keep rows of updates already in the checkpoint.
    let mut csv = common::open_csv(&a.out.join("metrics.csv"), CSV_HEADER, a.resume, st.updates)?;
    let bar = common::progress_bar(a.steps, st.env_steps);
    let t_run = Instant::now();
    let wall0 = st.wall_s;
    while st.env_steps < a.steps && a.stop_after_updates.is_none_or(|n| st.updates < n) {
        let u = st.updates;
        let specs = common::episode_specs(st.seed, st.episodes, h.envs, &scen, &st.agents_ranges);
        let frozen = rollout::Frozen::of(
            &ck.net,
            &ck.obs_norm,
            &value_norm,
            ck.meta.obs_layout_version,
        )?;
        let t_roll = Instant::now();
        let (mut batch, rs) = match &learner {
            None => rollout::collect(&frozen, &specs, &h, v_max, &pool)?,
            Some(l) => {
                // Update u + 1 (as metrics.csv numbers it) runs the parameters of u updates.
                let params = dist::params_message(u, &ck.net, &ck.obs_norm, &value_norm)?;
                let local = |s: &[rollout::EpisodeSpec]| {
                    rollout::run_episodes(&frozen, s, &h, v_max, &pool)
                };
                let (exps, env_s, infer_s) = l.collect(u + 1, u, params, &specs, &local)?;
                let (b, mut rs) = rollout::assemble(&exps, &frozen.obs_norm, &h);
                rs.env_s = env_s;
                rs.infer_s = infer_s;
                (b, rs)
            }
        };
        let rollout_s = t_roll.elapsed().as_secs_f64();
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
        let ep = common::EpisodeAverages::of(&rs.episodes);
        let (ret, succ, coll) = (ep.ret, ep.success, ep.collision);
        st.curve.push([st.env_steps as f64, ret, succ, coll]);
        let secs = rollout_s + update_s;
        let row = format!(
            "{},{},{:.2},{},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{:.3},{:.3},{:.3},{:.1},{}",
            st.updates,
            st.env_steps,
            st.wall_s,
            st.episodes,
            ep.head_columns(),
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
            ep.tail_columns(),
        );
        writeln!(csv, "{row}")?;
        csv.flush()?;
        ck.meta.env_steps = st.env_steps;
        ck.meta.updates = st.updates;
        // The weights changed: an evaluation a resumed checkpoint carried is stale.
        ck.meta.eval = None;
        let last = st.env_steps >= a.steps || a.stop_after_updates.is_some_and(|n| st.updates >= n);
        if save_due(st.updates, a.save_every.unwrap_or(1), last) {
            save_all(&a.out, &mut ck, &opt, &mut st)?;
        }
        common::snapshot_and_plot(&a.out, &mut ck, st.updates, &st.curve, "MAPPO")?;
        bar.set_position(st.env_steps.min(a.steps));
        bar.set_message(format!(
            "upd {} ret {ret:.1} succ {succ:.2} coll {coll:.2} std {:.2}",
            st.updates, us.std
        ));
    }
    bar.finish_and_clear();
    if let Some(l) = learner {
        l.finish();
    }
    plot::training(
        &a.out.join("training.png"),
        &st.curve,
        "MAPPO",
        &ck.meta.scenario,
    )?;
    let mut eval = Vec::new();
    if a.eval_episodes > 0 {
        let (e, json) = common::final_eval(&a.out, &ck, &scen, a.eval_episodes, &pool)?;
        eval = e;
        ck.meta.eval = Some(json);
        save_all(&a.out, &mut ck, &opt, &mut st)?;
    }
    Ok(TrainOutcome {
        curve: st.curve.clone(),
        eval,
    })
}

/// Starts serving rollout workers (`--workers`): the welcome carries the scenario
/// files as this run resolved them, checked to survive their TOML round trip.
fn start_learner(
    a: &TrainArgs,
    workers: usize,
    ck: &Checkpoint,
    st: &TrainState,
    scen: &common::ScenarioSet,
    v_max: f64,
    h: &Hyper,
) -> anyhow::Result<dist::learner::Learner> {
    let mut scenarios = Vec::new();
    for (file, by_n) in st.scenario_files.iter().zip(scen) {
        let s = by_n.values().next().context("no scenario")?;
        let (toml, airframe) = s.to_toml();
        let back = flock::scenario::Scenario::parse_with_airframe(&toml, &airframe, &s.source)
            .map_err(anyhow::Error::new)
            .with_context(|| format!("--workers: {file} as TOML"))?;
        if back.config != s.config || back.airframe != s.airframe {
            bail!("--workers: {file} does not survive its TOML round trip, so workers could not fly it exactly");
        }
        scenarios.push(dist::proto::ScenarioText {
            file: file.clone(),
            toml,
            airframe,
        });
    }
    let welcome = dist::proto::Welcome {
        protocol: dist::proto::PROTOCOL,
        layout_version: ck.meta.obs_layout_version,
        net: ck.meta.net,
        v_max_m_s: v_max,
        action_repeat: h.action_repeat,
        action_smoothing: h.action_smoothing,
        scenarios,
        agents_ranges: st.agents_ranges.clone(),
    };
    if !(a.worker_timeout_s.is_finite() && a.worker_timeout_s > 0.0) {
        bail!("--worker-timeout-s {}: must be > 0", a.worker_timeout_s);
    }
    let opts = dist::learner::LearnerOptions {
        workers,
        chunk_episodes: a.chunk_episodes as usize,
        session: wire::session::SessionOptions {
            mode: wire::session::Mode::Peer,
            listen: vec![a.listen.clone()],
            connect: Vec::new(),
            config_file: a.zenoh_config.clone(),
        },
        run: a.run.clone(),
        timeout: std::time::Duration::from_secs_f64(a.worker_timeout_s),
    };
    let log = a.out.join("workers.log");
    if !a.resume && log.exists() {
        // A fresh run's log starts empty, as its metrics.csv does; a resumed run appends.
        std::fs::remove_file(&log).with_context(|| format!("removing {}", log.display()))?;
    }
    dist::learner::Learner::start(&opts, &welcome, &log)
}

fn fresh(a: &TrainArgs) -> anyhow::Result<(TrainState, Checkpoint, Adam)> {
    let (loaded, ranges, files) = common::resolve_scenarios(a)?;
    let s = &loaded[0];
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
    let version = a.obs_layout.unwrap_or(flock::obs::OBS_LAYOUT_VERSION);
    let d = common::layout(s, version).context("--obs-layout")?.len();
    let (cfg, net, obs_norm) = match &a.init_from {
        None => {
            let mut cfg = NetConfig::new(d);
            cfg.hidden = h.hidden;
            cfg.embed = h.hidden;
            cfg.log_std_init = h.log_std_init;
            cfg.log_std_init_z = h.log_std_init_z;
            let net = ActorCritic::new(cfg, derive_seed(a.seed, &[INIT_STREAM]))?;
            (cfg, net, RunningMeanStd::new(d))
        }
        Some(path) => {
            let ck = Checkpoint::load(path)
                .and_then(|c| c.upgraded(path))
                .with_context(|| format!("--init-from {}", path.display()))?;
            if let Some(v) = a.hidden.filter(|v| *v != ck.meta.net.hidden) {
                bail!(
                    "--hidden {v}: --init-from {} has hidden width {}",
                    path.display(),
                    ck.meta.net.hidden
                );
            }
            if ck.meta.obs_layout_version != version {
                bail!(
                    "--init-from {}: its observation layout is version {}, --obs-layout asks {version}",
                    path.display(),
                    ck.meta.obs_layout_version
                );
            }
            if ck.meta.net.obs_dim != d {
                bail!(
                    "--init-from {}: its observation has {} entries, the scenario's {d} (other sensing.max_neighbours or sensing.rays)",
                    path.display(),
                    ck.meta.net.obs_dim
                );
            }
            h.hidden = ck.meta.net.hidden;
            h.log_std_init = ck.meta.net.log_std_init;
            h.log_std_init_z = ck.meta.net.log_std_init_z;
            h.action_repeat = a.action_repeat.unwrap_or(ck.meta.action_repeat).max(1);
            h.action_smoothing = a.action_smoothing.unwrap_or(ck.meta.action_smoothing);
            (ck.meta.net, ck.net, ck.obs_norm)
        }
    };
    let mut meta = common::metadata(
        &loaded,
        &files,
        cfg,
        h.action_repeat,
        h.action_smoothing,
        serde_json::to_value(&h)?,
        a.seed,
    );
    meta.obs_layout_version = version;
    let ck = Checkpoint {
        meta,
        net,
        obs_norm,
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
        init_from: a.init_from.as_ref().map(|p| p.display().to_string()),
        curve: Vec::new(),
        state_bytes: 0,
        state_fnv64: String::new(),
        checkpoint: None,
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
    let algo = serde_json::from_slice::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v.get("algo").and_then(|a| a.as_str()).map(str::to_string));
    if let Some(algo) = algo {
        bail!(
            "--resume: {} was written by --algo {algo}; resume it with --algo {algo}",
            state_json.display()
        );
    }
    let mut st: TrainState = serde_json::from_slice(&text)
        .with_context(|| format!("--resume: {} is not a train state", state_json.display()))?;
    let mut ck =
        common::resumed_checkpoint(policy_json, state_json, st.checkpoint.take(), st.updates)?;
    if let Some(v) = a.obs_layout.filter(|v| *v != ck.meta.obs_layout_version) {
        bail!(
            "--obs-layout {v}: --resume keeps the run's observation layout, version {}",
            ck.meta.obs_layout_version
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
    common::resumed_scenarios(
        a,
        &mut st.scenario_files,
        &mut st.agents_ranges,
        &mut ck.meta,
    )?;
    Ok((st, ck, opt))
}

/// Writes the resumable state as one atomic set: stages the train state's tensors and
/// the checkpoint's weights, writes the train state's JSON (naming both: the commit
/// point), then `policy.json`, then renames the staged files in
/// ([`common::commit_set`]).
fn save_all(
    dir: &Path,
    ck: &mut Checkpoint,
    opt: &Adam,
    st: &mut TrainState,
) -> anyhow::Result<()> {
    let state_json = dir.join("train_state.json");
    let policy_json = dir.join("policy.json");
    let t: BTreeMap<String, Tensor> = opt.state_tensors();
    let (bytes, sum) = checkpoint::stage_tensors(&state_json.with_extension("safetensors"), &t)?;
    st.state_bytes = bytes;
    st.state_fnv64 = sum;
    ck.stage(&policy_json)?;
    st.checkpoint = Some(ck.meta.clone());
    checkpoint::write_atomic(&state_json, &serde_json::to_vec_pretty(st)?)?;
    common::commit_set(
        ck,
        &policy_json,
        &[state_json.with_extension("safetensors")],
    )
}

#[cfg(test)]
mod tests;
