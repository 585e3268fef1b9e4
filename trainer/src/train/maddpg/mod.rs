//! `trainer train --algo maddpg`: MADDPG (Lowe et al. 2017) for the thesis's
//! Table 7 — the off-policy counterpart of MAPPO on the same scenarios,
//! observation, action and reward.
//!
//! - **Actor**: deterministic, parameter-shared, the MAPPO actor's shape with a
//!   tanh-squashed mean (`NetConfig::mean_output = tanh`), so the checkpoint is
//!   MAPPO's format and `policy:DIR` flies it. Its `actor.log_std` records the
//!   initial exploration std; the checkpoint's `critic.*` (MAPPO's V critic shapes)
//!   are left at their initialisation, unused.
//! - **Critic**: Qᵢ(s, a₁..a_N), a deep set over the swarm-step's drones and
//!   actions (see [`critic`]), parameter-shared, for any N.
//! - **Targets**: actor and critic, Polyak-averaged with τ after every step.
//! - **Exploration**: Gaussian, std annealed linearly from `noise_std` to
//!   `noise_std_end` over `--steps` agent steps (of the current invocation: a
//!   resumed run with the same `--steps` continues the schedule exactly; a larger
//!   one stretches what is left of it),
//!   the vertical component scaled by `noise_z_scale` (as MAPPO's smaller vertical
//!   std: random climbs and descents put drones into the ground); actions clipped
//!   to [−1, 1]. Warm-up uses the (near-zero) initial actor with noise, not uniform
//!   random actions.
//! - **Replay**: swarm-steps, sized in agent transitions, uniform (see [`replay`]);
//!   raw observations, normalised at sampling with the current statistics (the
//!   observation normaliser is updated with every collected observation, as in
//!   MAPPO).
//!
//! # Loop
//! An update collects `envs` whole episodes with the current actor (the same
//! scenario mixture and per-episode seeding as MAPPO: episode k of a run is the
//! same world under both algorithms), pushes their swarm-steps, updates the
//! normaliser, then — once the buffer holds `warmup` transitions — takes
//! ⌈replay_ratio · new transitions / batch⌉ gradient steps of `batch` transitions
//! each (so every collected transition is sampled `replay_ratio` times on
//! average). Whole episodes per update keep `--resume` exact.
//!
//! # Files and `--resume`
//! As MAPPO (`policy.json`/`.safetensors`, `metrics.csv`, `training.png`,
//! `eval.json`, `checkpoints/`), plus `train_state.json` + `.safetensors` (critic,
//! both targets, both Adams) and `replay.bin` (the replay buffer; ≈ 0.66 kB per
//! transition with the obstacles scenarios' 80-long observation, so ≈ 130 MB at
//! the default 200 000). Everything is written every `--save-every` updates
//! (default [`super::MADDPG_SAVE_EVERY`]) and after the last, the state JSON last,
//! so a resumed run continues exactly as the uninterrupted run would have
//! (bit-identical weights), like MAPPO's; `metrics.csv` gets every update, and a
//! resume drops its rows past the state it continues from.
//!
//! # metrics.csv
//! Its own header that starts with MAPPO's first 14 columns (`update` ..
//! `r_corridor`) and ends with MAPPO's last 9 (`env_s` .. `timeout`); in between:
//! `actor_loss` (−mean Q), `critic_loss` (mean squared TD error, reward-scaled
//! units), `mean_q`, `actor_grad_norm`, `critic_grad_norm`, `noise_std`,
//! `grad_steps` (this update's), `buffer` (transitions stored), `samples`
//! (transitions collected). `trainer curves` reads either by column name.

pub mod collect;
pub mod critic;
pub mod learn;
pub mod replay;

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context};
use candle_core::Tensor;
use flock::rng::{derive_seed, Rng};
use policy::checkpoint::{self, Checkpoint};
use policy::net::{ActorCritic, MeanOutput, NetConfig};
use policy::norm::RunningMeanStd;
use policy::optim::Adam;
use serde::{Deserialize, Serialize};

use super::{common, plot, TrainArgs, TrainOutcome};
use critic::QCritic;
use learn::{Learner, Minibatch, StepStats};
use replay::Replay;

const INIT_STREAM: u64 = 0x494E_4954; // "INIT"
const CRITIC_STREAM: u64 = 0x4352_4954; // "CRIT"
const NOISE_STREAM: u64 = 0x4E4F_4953; // "NOIS"
const BATCH_STREAM: u64 = 0x4241_5443; // "BATC"

/// MADDPG hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hyper {
    /// Discount γ per decision (MAPPO's).
    pub gamma: f64,
    /// Rewards are multiplied by this in the TD target (keeps Q ≈ tens).
    pub reward_scale: f64,
    /// Polyak τ.
    pub tau: f64,
    /// Actor learning rate.
    pub lr: f64,
    /// Critic learning rate.
    pub critic_lr: f64,
    /// Adam ε.
    pub adam_eps: f64,
    /// Global-norm bound on each network's gradient.
    pub max_grad_norm: f64,
    /// Replay capacity (agent transitions).
    pub buffer: usize,
    /// Agent transitions per gradient step (whole swarm-steps, at least this many).
    pub batch: usize,
    /// Transitions before learning starts.
    pub warmup: usize,
    /// Sampled transitions per collected transition.
    pub replay_ratio: f64,
    /// Initial exploration std (units of v_max).
    pub noise_std: f64,
    /// Final exploration std.
    pub noise_std_end: f64,
    /// Vertical std = this · horizontal std.
    pub noise_z_scale: f64,
    /// Episodes (environments) collected per update.
    pub envs: usize,
    /// Control ticks a decision is held.
    pub action_repeat: u32,
    /// Setpoint smoothing α.
    pub action_smoothing: f64,
    /// Hidden width (actor and critic; also the critic's embedding width).
    pub hidden: usize,
}

impl Default for Hyper {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            reward_scale: 0.1,
            tau: 0.05,
            lr: 1e-4,
            critic_lr: 1e-3,
            adam_eps: 1e-5,
            max_grad_norm: 10.0,
            buffer: 200_000,
            batch: 256,
            warmup: 10_000,
            replay_ratio: 8.0,
            noise_std: 0.3,
            noise_std_end: 0.05,
            noise_z_scale: 0.5,
            envs: 8,
            action_repeat: 5,
            action_smoothing: 0.5,
            hidden: 64,
        }
    }
}

impl Hyper {
    /// The exploration std after `env_steps` of `total_steps` agent steps.
    pub fn noise_at(&self, env_steps: u64, total_steps: u64) -> f64 {
        let f = (env_steps as f64 / total_steps.max(1) as f64).min(1.0);
        self.noise_std + (self.noise_std_end - self.noise_std) * f
    }
}

/// What `--resume` needs besides the checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrainState {
    /// Always `maddpg`.
    algo: String,
    updates: u64,
    env_steps: u64,
    episodes: u64,
    grad_steps: u64,
    wall_s: f64,
    actor_adam_steps: u64,
    critic_adam_steps: u64,
    hyper: Hyper,
    agents_ranges: Vec<[usize; 2]>,
    max_time_s: Option<f64>,
    seed: u64,
    scenario_files: Vec<String>,
    /// (agent steps, mean return, success, collision) per update.
    curve: Vec<[f64; 4]>,
    state_bytes: u64,
    state_fnv64: String,
    replay_bytes: u64,
    replay_fnv64: String,
    /// The checkpoint's metadata at this update (as MAPPO's train state; absent in
    /// train states from before 2026-12-24).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    checkpoint: Option<policy::checkpoint::Metadata>,
}

const CSV_HEADER: &str = "update,env_steps,wall_s,episodes,mean_return,success_rate,collision_rate,deconfliction_rate,r_goal,r_collision,r_separation,r_cohesion,r_alignment,r_corridor,actor_loss,critic_loss,mean_q,actor_grad_norm,critic_grad_norm,noise_std,grad_steps,buffer,samples,env_s,infer_s,update_s,agent_steps_per_s,hit_obstacle,hit_drone,hit_ground,hit_ceiling,timeout";

/// Parses `--noise-std START[..END]`.
fn parse_noise(s: &str) -> anyhow::Result<(f64, Option<f64>)> {
    let num = |x: &str| -> anyhow::Result<f64> {
        let v: f64 = x
            .trim()
            .parse()
            .with_context(|| format!("--noise-std `{s}`: expected START or START..END"))?;
        if !(0.0..=2.0).contains(&v) {
            bail!("--noise-std `{s}`: each std must be in [0, 2] (units of v_max)");
        }
        Ok(v)
    };
    match s.split_once("..") {
        Some((a, b)) => Ok((num(a)?, Some(num(b)?))),
        None => Ok((num(s)?, None)),
    }
}

fn hyper_of(a: &TrainArgs) -> anyhow::Result<Hyper> {
    let mut h = Hyper::default();
    if let Some(v) = a.envs {
        h.envs = v.max(1);
    }
    if let Some(v) = a.lr {
        h.lr = v;
    }
    if let Some(v) = a.critic_lr {
        h.critic_lr = v;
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
    if let Some(v) = a.buffer {
        h.buffer = v.max(1);
    }
    if let Some(v) = a.batch {
        h.batch = v.max(1);
    }
    if let Some(v) = a.tau {
        if !(0.0..=1.0).contains(&v) || v == 0.0 {
            bail!("--tau {v}: must be in (0, 1]");
        }
        h.tau = v;
    }
    if let Some(s) = &a.noise_std {
        let (start, end) = parse_noise(s)?;
        h.noise_std = start;
        h.noise_std_end = end.unwrap_or(start.min(h.noise_std_end));
    }
    if let Some(v) = a.warmup {
        h.warmup = v;
    }
    if let Some(v) = a.replay_ratio {
        if !(v >= 0.0 && v.is_finite()) {
            bail!("--replay-ratio {v}: must be ≥ 0");
        }
        h.replay_ratio = v;
    }
    Ok(h)
}

fn fresh(a: &TrainArgs) -> anyhow::Result<(TrainState, Checkpoint, Learner, Replay)> {
    let (loaded, ranges, files) = common::resolve_scenarios(a)?;
    let h = hyper_of(a)?;
    let version = a.obs_layout.unwrap_or(flock::obs::OBS_LAYOUT_VERSION);
    let d = crate::train::common::layout(&loaded[0], version)
        .context("--obs-layout")?
        .len();
    let mut cfg = NetConfig::new(d);
    cfg.hidden = h.hidden;
    cfg.embed = h.hidden;
    cfg.mean_output = MeanOutput::Tanh;
    cfg.log_std_init = h.noise_std.max(1e-6).ln() as f32;
    cfg.log_std_init_z = (h.noise_std * h.noise_z_scale).max(1e-6).ln() as f32;
    let net = ActorCritic::new(cfg, derive_seed(a.seed, &[INIT_STREAM]))?;
    let critic = QCritic::new(d, h.hidden, h.hidden, derive_seed(a.seed, &[CRITIC_STREAM]))?;
    let target_actor = copy_actor(&net)?;
    let target_critic = critic.deep_copy()?;
    let mut hp = serde_json::to_value(&h)?;
    if let Some(m) = hp.as_object_mut() {
        m.insert("algo".into(), "maddpg".into());
    }
    let mut meta = common::metadata(
        &loaded,
        &files,
        cfg,
        h.action_repeat,
        h.action_smoothing,
        hp,
        a.seed,
    );
    meta.obs_layout_version = version;
    let ck = Checkpoint {
        meta,
        net,
        obs_norm: RunningMeanStd::new(d),
    };
    let learner = Learner {
        critic,
        target_actor,
        target_critic,
        actor_opt: Adam::new(h.lr, h.adam_eps),
        critic_opt: Adam::new(h.critic_lr, h.adam_eps),
    };
    let replay = Replay::new(h.buffer, d);
    let st = TrainState {
        algo: "maddpg".into(),
        updates: 0,
        env_steps: 0,
        episodes: 0,
        grad_steps: 0,
        wall_s: 0.0,
        actor_adam_steps: 0,
        critic_adam_steps: 0,
        hyper: h,
        agents_ranges: ranges,
        max_time_s: a.max_time_s,
        seed: a.seed,
        scenario_files: files,
        curve: Vec::new(),
        state_bytes: 0,
        state_fnv64: String::new(),
        replay_bytes: 0,
        replay_fnv64: String::new(),
        checkpoint: None,
    };
    Ok((st, ck, learner, replay))
}

/// An independent copy of a network (the target actor).
fn copy_actor(net: &ActorCritic) -> anyhow::Result<ActorCritic> {
    let t: HashMap<String, Tensor> = net.tensors()?.into_iter().collect();
    ActorCritic::from_tensors(net.config, &t)
        .map_err(|(n, m)| anyhow::anyhow!("copying the actor: tensor `{n}`: {m}"))
}

/// Named tensors of `vars` with `prefix`.
fn prefixed(
    out: &mut BTreeMap<String, Tensor>,
    prefix: &str,
    vars: &BTreeMap<String, candle_core::Var>,
) {
    for (k, v) in vars {
        out.insert(format!("{prefix}{k}"), v.as_tensor().clone());
    }
}

/// The tensors under `prefix`, without it.
fn strip(t: &HashMap<String, Tensor>, prefix: &str) -> HashMap<String, Tensor> {
    t.iter()
        .filter_map(|(k, v)| k.strip_prefix(prefix).map(|n| (n.to_string(), v.clone())))
        .collect()
}

fn resume(
    a: &TrainArgs,
    policy_json: &Path,
    state_json: &Path,
) -> anyhow::Result<(TrainState, Checkpoint, Learner, Replay)> {
    let text = std::fs::read(state_json)
        .with_context(|| format!("--resume: reading {}", state_json.display()))?;
    let v: serde_json::Value = serde_json::from_slice(&text)
        .with_context(|| format!("--resume: {} is not a train state", state_json.display()))?;
    if v.get("algo").and_then(|x| x.as_str()) != Some("maddpg") {
        bail!(
            "--resume: {} was not written by --algo maddpg (MAPPO's state has no `algo`); resume it with --algo mappo",
            state_json.display()
        );
    }
    let mut st: TrainState = serde_json::from_value(v).with_context(|| {
        format!(
            "--resume: {} is not a MADDPG train state",
            state_json.display()
        )
    })?;
    let mut ck =
        common::resumed_checkpoint(policy_json, state_json, st.checkpoint.take(), st.updates)?;
    if let Some(v) = a.obs_layout.filter(|v| *v != ck.meta.obs_layout_version) {
        bail!(
            "--obs-layout {v}: --resume keeps the run's observation layout, version {}",
            ck.meta.obs_layout_version
        );
    }
    let t = checkpoint::read_tensors(
        &state_json.with_extension("safetensors"),
        st.state_bytes,
        &st.state_fnv64,
    )
    .context("--resume: loading the critic, targets and optimisers")?;
    let (d, h) = (ck.meta.net.obs_dim, &st.hyper);
    let critic = QCritic::from_tensors(d, h.hidden, h.hidden, &strip(&t, "critic."))?;
    let target_critic = QCritic::from_tensors(d, h.hidden, h.hidden, &strip(&t, "target_critic."))?;
    let mut ta = ck.net.tensors()?.into_iter().collect::<HashMap<_, _>>();
    ta.extend(strip(&t, "target_actor."));
    let target_actor = ActorCritic::from_tensors(ck.meta.net, &ta)
        .map_err(|(n, m)| anyhow::anyhow!("--resume: target actor tensor `{n}`: {m}"))?;
    let mut actor_opt = Adam::new(h.lr, h.adam_eps);
    actor_opt.restore(&strip(&t, "actor_opt."), st.actor_adam_steps);
    let mut critic_opt = Adam::new(h.critic_lr, h.adam_eps);
    critic_opt.restore(&strip(&t, "critic_opt."), st.critic_adam_steps);
    let replay = Replay::load(&a.out.join("replay.bin"), st.replay_bytes, &st.replay_fnv64)
        .context("--resume: loading the replay buffer")?;
    common::resumed_scenarios(
        a,
        &mut st.scenario_files,
        &mut st.agents_ranges,
        &mut ck.meta,
    )?;
    let learner = Learner {
        critic,
        target_actor,
        target_critic,
        actor_opt,
        critic_opt,
    };
    Ok((st, ck, learner, replay))
}

/// Writes the resumable state as one atomic set, as MAPPO's: stages the replay
/// buffer, the train state's tensors and the checkpoint's weights, writes the train
/// state's JSON (the commit point), then `policy.json`, then renames the staged
/// files in.
fn save_all(
    dir: &Path,
    ck: &mut Checkpoint,
    l: &Learner,
    replay: &Replay,
    st: &mut TrainState,
) -> anyhow::Result<()> {
    let (rb, rs) = replay.save(&dir.join("replay.bin"))?;
    st.replay_bytes = rb;
    st.replay_fnv64 = rs;
    let state_json = dir.join("train_state.json");
    let mut t: BTreeMap<String, Tensor> = BTreeMap::new();
    prefixed(&mut t, "critic.", l.critic.vars());
    prefixed(&mut t, "target_critic.", l.target_critic.vars());
    prefixed(&mut t, "target_actor.", &learn::actor_vars(&l.target_actor));
    for (k, v) in l.actor_opt.state_tensors() {
        t.insert(format!("actor_opt.{k}"), v);
    }
    for (k, v) in l.critic_opt.state_tensors() {
        t.insert(format!("critic_opt.{k}"), v);
    }
    let (bytes, sum) = checkpoint::stage_tensors(&state_json.with_extension("safetensors"), &t)?;
    st.state_bytes = bytes;
    st.state_fnv64 = sum;
    st.actor_adam_steps = l.actor_opt.steps;
    st.critic_adam_steps = l.critic_opt.steps;
    let policy_json = dir.join("policy.json");
    ck.stage(&policy_json)?;
    st.checkpoint = Some(ck.meta.clone());
    checkpoint::write_atomic(&state_json, &serde_json::to_vec_pretty(st)?)?;
    common::commit_set(
        ck,
        &policy_json,
        &[
            dir.join("replay.bin"),
            state_json.with_extension("safetensors"),
        ],
    )
}

/// Runs `trainer train --algo maddpg`.
pub fn run(a: &TrainArgs) -> anyhow::Result<TrainOutcome> {
    // Candle single-threaded (see the `train` module docs); our pool is sized explicitly.
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.max(1))
        .build()
        .context("building the environment thread pool")?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (mut st, mut ck, mut l, mut replay) = if a.resume {
        resume(
            a,
            &a.out.join("policy.json"),
            &a.out.join("train_state.json"),
        )?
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
    let mut csv = common::open_csv(&a.out.join("metrics.csv"), CSV_HEADER, a.resume, st.updates)?;
    let bar = common::progress_bar(a.steps, st.env_steps);
    let t_run = Instant::now();
    let wall0 = st.wall_s;
    while st.env_steps < a.steps {
        let u = st.updates;
        let (scenarios, seeds) =
            common::pick_episodes(st.seed, st.episodes, h.envs, &scen, &st.agents_ranges);
        let noise = collect::Noise {
            std: h.noise_at(st.env_steps, a.steps),
            z_scale: h.noise_z_scale,
        };
        let mut rng = Rng::new(derive_seed(st.seed, &[NOISE_STREAM, u]));
        let (steps, rs) = collect::collect(
            &ck.net,
            &ck.obs_norm,
            ck.meta.obs_layout_version,
            &scenarios,
            &seeds,
            h.action_repeat,
            h.action_smoothing,
            v_max,
            noise,
            &mut rng,
            &pool,
        )?;
        let samples: usize = steps.iter().map(|s| s.len()).sum();
        let raw: Vec<f32> = steps.iter().flat_map(|s| s.obs.iter().copied()).collect();
        ck.obs_norm.update(&raw);
        drop(raw);
        for s in steps {
            replay.push(s);
        }
        let t_up = Instant::now();
        let n_grad = if replay.transitions() >= h.warmup {
            (h.replay_ratio * samples as f64 / h.batch as f64).ceil() as u64
        } else {
            0
        };
        let mut brng = Rng::new(derive_seed(st.seed, &[BATCH_STREAM, u]));
        let mut us = StepStats::default();
        for _ in 0..n_grad {
            let idx = replay.sample(&mut brng, h.batch);
            let mb = Minibatch::gather(&replay, &idx, &ck.obs_norm)?;
            let s = learn::train_step(&ck.net, &mut l, &mb, &h)?;
            us.critic_loss += s.critic_loss;
            us.actor_loss += s.actor_loss;
            us.mean_q += s.mean_q;
            us.critic_grad_norm += s.critic_grad_norm;
            us.actor_grad_norm += s.actor_grad_norm;
        }
        let c = n_grad.max(1) as f64;
        us.critic_loss /= c;
        us.actor_loss /= c;
        us.mean_q /= c;
        us.critic_grad_norm /= c;
        us.actor_grad_norm /= c;
        let update_s = t_up.elapsed().as_secs_f64();

        st.updates += 1;
        st.episodes += h.envs as u64;
        st.env_steps += rs.agent_steps;
        st.grad_steps += n_grad;
        st.wall_s = wall0 + t_run.elapsed().as_secs_f64();
        let ep = common::EpisodeAverages::of(&rs.episodes);
        st.curve
            .push([st.env_steps as f64, ep.ret, ep.success, ep.collision]);
        let secs = rs.env_s + rs.infer_s + update_s;
        let row = format!(
            "{},{},{:.2},{},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.4},{},{},{},{:.3},{:.3},{:.3},{:.1},{}",
            st.updates,
            st.env_steps,
            st.wall_s,
            st.episodes,
            ep.head_columns(),
            us.actor_loss,
            us.critic_loss,
            us.mean_q,
            us.actor_grad_norm,
            us.critic_grad_norm,
            noise.std,
            n_grad,
            replay.transitions(),
            samples,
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
        let every = a.save_every.unwrap_or(super::MADDPG_SAVE_EVERY);
        if super::save_due(st.updates, every, st.env_steps >= a.steps) {
            save_all(&a.out, &mut ck, &l, &replay, &mut st)?;
        }
        common::snapshot_and_plot(&a.out, &mut ck, st.updates, &st.curve, "MADDPG")?;
        bar.set_position(st.env_steps.min(a.steps));
        bar.set_message(format!(
            "upd {} ret {:.1} succ {:.2} coll {:.2} noise {:.2} Q {:.1}",
            st.updates, ep.ret, ep.success, ep.collision, noise.std, us.mean_q
        ));
    }
    bar.finish_and_clear();
    plot::training(
        &a.out.join("training.png"),
        &st.curve,
        "MADDPG",
        &ck.meta.scenario,
    )?;
    let mut eval = Vec::new();
    if a.eval_episodes > 0 {
        let (e, json) = common::final_eval(&a.out, &ck, &scen, a.eval_episodes, &pool)?;
        eval = e;
        ck.meta.eval = Some(json);
        save_all(&a.out, &mut ck, &l, &replay, &mut st)?;
    }
    Ok(TrainOutcome {
        curve: st.curve.clone(),
        eval,
    })
}

#[cfg(test)]
mod tests;
