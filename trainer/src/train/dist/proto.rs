//! The rollout-worker protocol: key expressions, the control messages (JSON) and the
//! two binary payloads (parameters, trajectories).
//!
//! # Keys (prefix `starling/train/<run>`)
//! | key | kind | request → reply |
//! |---|---|---|
//! | `<p>/join/<worker>` | query | [`Hello`] (JSON) → [`Welcome`] (JSON), or an error reply naming the mismatch |
//! | `<p>/work/<worker>` | query | (empty) → [`WorkReply`] (JSON) |
//! | `<p>/params/<version>` | query | (empty) → parameters (binary, below), or an error if that version is not current |
//! | `<p>/result/<worker>` | query | trajectories (binary, below) → [`ResultReply`] (JSON) |
//! | `<p>/worker/<worker>` | liveliness token | held by a worker while it runs |
//!
//! # Parameters (`STPM`)
//! | offset | type | field |
//! |---|---|---|
//! | 0 | `[u8; 4]` | `"STPM"` |
//! | 4 | u16 | protocol version ([`PROTOCOL`]) |
//! | 6 | u16 | 0 |
//! | 8 | u64 | parameter version (the number of updates applied to them) |
//! | 16 | … | safetensors: every network parameter by its checkpoint name (f32), `obs_norm.mean`, `obs_norm.var` (f64, D), `obs_norm.count`, `value_norm.mean`, `value_norm.var`, `value_norm.count` (f64, 1) |
//!
//! # Trajectories (`STRJ`), little-endian, packed
//! Header (56 bytes):
//! | offset | type | field |
//! |---|---|---|
//! | 0 | `[u8; 4]` | `"STRJ"` |
//! | 4 | u16 | protocol version |
//! | 6 | u16 | 0 |
//! | 8 | u64 | update |
//! | 16 | u64 | parameter version the episodes were run with |
//! | 24 | u32 | chunk |
//! | 28 | u32 | observation length D |
//! | 32 | u32 | episodes E |
//! | 36 | u32 | 0 |
//! | 40 | f64 | seconds stepping environments |
//! | 48 | f64 | seconds in inference |
//!
//! Then E episode blocks, in the order of the chunk's episodes:
//! - u64 episode number, u32 drones N, u32 samples S, u64 agent control steps;
//! - the episode's metrics: f64 success rate, collision rate, deconfliction rate,
//!   collision step rate, deconfliction step rate; opt min separation, min obstacle
//!   clearance, mean separation, order parameter; f64 corridor conformance, corridor
//!   exits per agent; opt mean time to goal, path efficiency; f64 mean return; u64
//!   agents, agent steps, ticks (opt = u8 present (0/1) then f64, 0.0 when absent);
//! - f64 × 7 reward-term sums (mean over drones: goal, collision, separation,
//!   cohesion, alignment, corridor, total), f64 × 4 collision shares (obstacle, drone,
//!   ground, ceiling), f64 timeout share;
//! - per drone (N): u8 how its trajectory ended (0 it never decided, 1 terminal: arrived
//!   or collided, 2 truncated by the timeout), f32 bootstrap value (denormalised; 0
//!   unless truncated) — the dones;
//! - per sample (S, ordered by decision, then drone): u32 decision, u32 drone, f32
//!   log-density, f32 value V(s) (denormalised), f32 reward, f32 × 3 action (units of
//!   v_max, unclipped), f32 × D raw observation. The critic's input is the set of
//!   observations of one decision (its pooling runs over them), so the samples are
//!   also the critic inputs.

use std::fmt;

use flock::metrics::EpisodeMetrics;
use serde::{Deserialize, Serialize};

use crate::train::rollout::{End, EpisodeOut, Experience};

/// Protocol version: a learner and a worker must speak the same one.
pub const PROTOCOL: u16 = 1;
const TRAJ_MAGIC: &[u8; 4] = b"STRJ";
const PARAMS_MAGIC: &[u8; 4] = b"STPM";
const HEADER: usize = 56;
/// Bounds on what a trajectory message may claim (a corrupt count must not allocate).
const MAX_DRONES: u32 = 1 << 20;
const MAX_DIM: u32 = 1 << 16;

/// The key prefix of run `run`.
pub fn prefix(run: &str) -> String {
    format!("starling/train/{run}")
}

/// Checks a run or worker name: one key chunk of `[A-Za-z0-9_.-]`, 1–64 characters.
pub fn check_name(what: &str, name: &str) -> anyhow::Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b));
    if ok {
        Ok(())
    } else {
        anyhow::bail!("{what} `{name}`: use 1–64 characters of A–Z, a–z, 0–9, `_`, `.`, `-`")
    }
}

/// A worker's greeting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hello {
    /// Its protocol version.
    pub protocol: u16,
    /// Its name.
    pub worker: String,
    /// Observation layout versions its build writes.
    pub layout_versions: Vec<u32>,
    /// Its build (`trainer` version).
    pub build: String,
}

/// A scenario file as the learner resolved it (overrides applied), as TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioText {
    /// The file the learner read.
    pub file: String,
    /// `Scenario::to_toml`'s scenario text.
    pub toml: String,
    /// Its airframe's text.
    pub airframe: String,
}

/// The learner's answer to [`Hello`]: everything a worker needs besides the parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Welcome {
    /// Protocol version.
    pub protocol: u16,
    /// Observation layout version the policy reads.
    pub layout_version: u32,
    /// The network's sizes.
    pub net: policy::net::NetConfig,
    /// v_max (the action scale).
    pub v_max_m_s: f64,
    /// Control ticks a decision is held.
    pub action_repeat: u32,
    /// Setpoint smoothing α.
    pub action_smoothing: f64,
    /// The scenario files, in `--scenario` order.
    pub scenarios: Vec<ScenarioText>,
    /// Drone-count range of each.
    pub agents_ranges: Vec<[usize; 2]>,
}

/// One episode to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WireSpec {
    /// Training episode number.
    pub index: u64,
    /// Scenario file (index into [`Welcome::scenarios`]).
    pub file: u32,
    /// Drones.
    pub agents: usize,
    /// World seed.
    pub world_seed: u64,
    /// Action-sampling seed.
    pub sample_seed: u64,
}

/// A share of an update's episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Work {
    /// The update.
    pub update: u64,
    /// Parameter version to run them with (fetch `<p>/params/<version>`).
    pub version: u64,
    /// Chunk number within the update.
    pub chunk: u32,
    /// The episodes.
    pub episodes: Vec<WireSpec>,
}

/// The answer to a work request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "lowercase")]
pub enum WorkReply {
    /// Run these.
    Work(Work),
    /// Nothing now; ask again after this many milliseconds.
    Wait(u64),
    /// Training is over: exit.
    Done,
}

/// The answer to a result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResultReply {
    /// Whether it went into the update.
    pub accepted: bool,
    /// Why not, or what it completed.
    pub note: String,
}

/// What was wrong with a binary payload.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeError {
    /// Byte offset.
    pub at: usize,
    /// What.
    pub what: String,
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "at byte {}: {}", self.at, self.what)
    }
}

impl std::error::Error for DecodeError {}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn err(&self, what: impl Into<String>) -> DecodeError {
        DecodeError {
            at: self.at,
            what: what.into(),
        }
    }
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        if self.b.len() - self.at < n {
            return Err(self.err(format!(
                "truncated: {what} needs {n} bytes, {} left",
                self.b.len() - self.at
            )));
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self, what: &str) -> Result<[u8; N], DecodeError> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }
    fn u8(&mut self, what: &str) -> Result<u8, DecodeError> {
        Ok(self.arr::<1>(what)?[0])
    }
    fn u16(&mut self, what: &str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.arr(what)?))
    }
    fn u32(&mut self, what: &str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.arr(what)?))
    }
    fn u64(&mut self, what: &str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.arr(what)?))
    }
    fn f32(&mut self, what: &str) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(self.arr(what)?))
    }
    fn f64(&mut self, what: &str) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.arr(what)?))
    }
    fn opt(&mut self, what: &str) -> Result<Option<f64>, DecodeError> {
        let p = self.u8(what)?;
        let v = self.f64(what)?;
        match p {
            0 => Ok(None),
            1 => Ok(Some(v)),
            _ => Err(self.err(format!("{what}: presence flag {p}, expected 0 or 1"))),
        }
    }
    fn f32s(&mut self, out: &mut Vec<f32>, n: usize, what: &str) -> Result<(), DecodeError> {
        let s = self.take(n * 4, what)?;
        out.extend(
            s.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
        );
        Ok(())
    }
}

fn put_opt(b: &mut Vec<u8>, v: Option<f64>) {
    b.push(u8::from(v.is_some()));
    b.extend_from_slice(&v.unwrap_or(0.0).to_le_bytes());
}

/// A trajectory message's header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajHeader {
    /// Update.
    pub update: u64,
    /// Parameter version.
    pub version: u64,
    /// Chunk.
    pub chunk: u32,
    /// Observation length.
    pub obs_dim: u32,
    /// Episodes.
    pub episodes: u32,
    /// Seconds stepping environments.
    pub env_s: f64,
    /// Seconds in inference.
    pub infer_s: f64,
}

/// `k / n` from a share summed as `1/n` k times (the rollout's collision shares).
fn share_of_agents(summed: f64, n: usize) -> f64 {
    if n == 0 {
        return 0.0;
    }
    (summed * n as f64).round() / n as f64
}

/// Encodes a chunk's experiences.
pub fn encode_trajectories(h: &TrajHeader, exps: &[Experience]) -> Vec<u8> {
    let d = h.obs_dim as usize;
    let samples: usize = exps.iter().map(Experience::len).sum();
    let mut b = Vec::with_capacity(HEADER + exps.len() * 512 + samples * (32 + 4 * d));
    b.extend_from_slice(TRAJ_MAGIC);
    b.extend_from_slice(&PROTOCOL.to_le_bytes());
    b.extend_from_slice(&0u16.to_le_bytes());
    b.extend_from_slice(&h.update.to_le_bytes());
    b.extend_from_slice(&h.version.to_le_bytes());
    b.extend_from_slice(&h.chunk.to_le_bytes());
    b.extend_from_slice(&h.obs_dim.to_le_bytes());
    b.extend_from_slice(&(exps.len() as u32).to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes());
    b.extend_from_slice(&h.env_s.to_le_bytes());
    b.extend_from_slice(&h.infer_s.to_le_bytes());
    for e in exps {
        b.extend_from_slice(&e.index.to_le_bytes());
        b.extend_from_slice(&e.agents.to_le_bytes());
        b.extend_from_slice(&(e.len() as u32).to_le_bytes());
        b.extend_from_slice(&e.agent_steps.to_le_bytes());
        let m = &e.out.metrics;
        for v in [
            m.success_rate,
            m.collision_rate,
            m.deconfliction_rate,
            m.collision_step_rate,
            m.deconfliction_step_rate,
        ] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for v in [
            m.min_separation_m,
            m.min_obstacle_clearance_m,
            m.mean_separation_m,
            m.order_parameter,
        ] {
            put_opt(&mut b, v);
        }
        b.extend_from_slice(&m.corridor_conformance.to_le_bytes());
        b.extend_from_slice(&m.corridor_exits_per_agent.to_le_bytes());
        put_opt(&mut b, m.mean_time_to_goal_s);
        put_opt(&mut b, m.path_efficiency);
        b.extend_from_slice(&m.mean_return.to_le_bytes());
        for v in [m.agents as u64, m.agent_steps, m.ticks] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for v in e
            .out
            .terms
            .iter()
            .chain(&e.out.collisions)
            .chain(std::iter::once(&e.out.timeouts))
        {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for (end, boot) in e.end.iter().zip(&e.bootstrap) {
            b.push(*end as u8);
            b.extend_from_slice(&boot.to_le_bytes());
        }
        for k in 0..e.len() {
            b.extend_from_slice(&e.decision[k].to_le_bytes());
            b.extend_from_slice(&e.drone[k].to_le_bytes());
            for v in [e.logp[k], e.values[k], e.rewards[k]] {
                b.extend_from_slice(&v.to_le_bytes());
            }
            for v in &e.actions[k * 3..k * 3 + 3] {
                b.extend_from_slice(&v.to_le_bytes());
            }
            for v in &e.raw_obs[k * d..(k + 1) * d] {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    b
}

/// Decodes only the header (to drop a stale message before reading it all).
pub fn decode_header(bytes: &[u8]) -> Result<TrajHeader, DecodeError> {
    let mut r = Reader { b: bytes, at: 0 };
    if &r.arr::<4>("magic")? != TRAJ_MAGIC {
        return Err(DecodeError {
            at: 0,
            what: "not a trajectory message (magic is not STRJ)".into(),
        });
    }
    let p = r.u16("protocol")?;
    if p != PROTOCOL {
        return Err(DecodeError {
            at: 4,
            what: format!("protocol {p}, this learner speaks {PROTOCOL}"),
        });
    }
    r.u16("reserved")?;
    let update = r.u64("update")?;
    let version = r.u64("parameter version")?;
    let chunk = r.u32("chunk")?;
    let obs_dim = r.u32("observation length")?;
    if obs_dim == 0 || obs_dim > MAX_DIM {
        return Err(r.err(format!("observation length {obs_dim} out of range")));
    }
    let episodes = r.u32("episodes")?;
    r.u32("reserved")?;
    let env_s = r.f64("env seconds")?;
    let infer_s = r.f64("inference seconds")?;
    Ok(TrajHeader {
        update,
        version,
        chunk,
        obs_dim,
        episodes,
        env_s,
        infer_s,
    })
}

/// Decodes a whole trajectory message, checking every count, code and ordering.
pub fn decode_trajectories(bytes: &[u8]) -> Result<(TrajHeader, Vec<Experience>), DecodeError> {
    let h = decode_header(bytes)?;
    let mut r = Reader {
        b: bytes,
        at: HEADER,
    };
    let d = h.obs_dim as usize;
    let mut exps = Vec::new();
    for ep in 0..h.episodes {
        let what = |f: &str| format!("episode {ep}: {f}");
        let index = r.u64(&what("number"))?;
        let agents = r.u32(&what("drones"))?;
        if agents == 0 || agents > MAX_DRONES {
            return Err(r.err(what(&format!("{agents} drones out of range"))));
        }
        let samples = r.u32(&what("samples"))? as usize;
        // Each sample takes 32 + 4·D bytes: a count beyond what is left is corrupt.
        if samples > (bytes.len() - r.at) / (32 + 4 * d) {
            return Err(r.err(what(&format!(
                "{samples} samples do not fit in the message"
            ))));
        }
        let agent_steps = r.u64(&what("agent steps"))?;
        let mut f = [0.0f64; 5];
        for v in &mut f {
            *v = r.f64(&what("metrics"))?;
        }
        let (min_sep, min_clear, mean_sep, order) = (
            r.opt(&what("min separation"))?,
            r.opt(&what("min obstacle clearance"))?,
            r.opt(&what("mean separation"))?,
            r.opt(&what("order parameter"))?,
        );
        let conformance = r.f64(&what("corridor conformance"))?;
        let exits = r.f64(&what("corridor exits"))?;
        let ttg = r.opt(&what("time to goal"))?;
        let eff = r.opt(&what("path efficiency"))?;
        let ret = r.f64(&what("mean return"))?;
        let m_agents = r.u64(&what("metrics agents"))? as usize;
        let m_steps = r.u64(&what("metrics agent steps"))?;
        let ticks = r.u64(&what("ticks"))?;
        let mut terms = [0.0; 7];
        for v in &mut terms {
            *v = r.f64(&what("reward terms"))?;
        }
        let mut collisions = [0.0; 4];
        for v in &mut collisions {
            *v = r.f64(&what("collision shares"))?;
        }
        let timeouts = r.f64(&what("timeout share"))?;
        let metrics = EpisodeMetrics {
            success_rate: f[0],
            collision_rate: f[1],
            // The split is not on the wire: the collision shares are the same counts
            // (one collision per drone, 1/n each), so k/n comes back exactly.
            collision_obstacle_rate: share_of_agents(collisions[0], m_agents),
            collision_drone_rate: share_of_agents(collisions[1], m_agents),
            deconfliction_rate: f[2],
            collision_step_rate: f[3],
            deconfliction_step_rate: f[4],
            min_separation_m: min_sep,
            min_obstacle_clearance_m: min_clear,
            mean_separation_m: mean_sep,
            order_parameter: order,
            corridor_conformance: conformance,
            corridor_exits_per_agent: exits,
            mean_time_to_goal_s: ttg,
            path_efficiency: eff,
            mean_return: ret,
            agents: m_agents,
            agent_steps: m_steps,
            ticks,
        };
        let n = agents as usize;
        let mut end = Vec::with_capacity(n.min(bytes.len()));
        let mut bootstrap = Vec::with_capacity(n.min(bytes.len()));
        for i in 0..n {
            let c = r.u8(&what("trajectory end"))?;
            end.push(End::from_code(c).ok_or_else(|| {
                r.err(what(&format!(
                    "drone {i}: trajectory end code {c}, expected 0–2"
                )))
            })?);
            bootstrap.push(r.f32(&what("bootstrap"))?);
        }
        let mut e = Experience {
            index,
            agents,
            obs_dim: d,
            decision: Vec::with_capacity(samples),
            drone: Vec::with_capacity(samples),
            raw_obs: Vec::with_capacity(samples * d),
            actions: Vec::with_capacity(samples * 3),
            logp: Vec::with_capacity(samples),
            values: Vec::with_capacity(samples),
            rewards: Vec::with_capacity(samples),
            end,
            bootstrap,
            agent_steps,
            out: EpisodeOut {
                metrics,
                terms,
                collisions,
                timeouts,
            },
        };
        let mut last: Option<(u32, u32)> = None;
        for k in 0..samples {
            let t = r.u32(&what("decision"))?;
            let i = r.u32(&what("drone"))?;
            if i >= agents {
                return Err(r.err(what(&format!("sample {k}: drone {i} of {agents}"))));
            }
            if last.is_some_and(|l| (t, i) <= l) {
                return Err(r.err(what(&format!(
                    "sample {k}: (decision {t}, drone {i}) is not after the previous sample"
                ))));
            }
            last = Some((t, i));
            e.decision.push(t);
            e.drone.push(i);
            e.logp.push(r.f32(&what("log-density"))?);
            e.values.push(r.f32(&what("value"))?);
            e.rewards.push(r.f32(&what("reward"))?);
            r.f32s(&mut e.actions, 3, &what("action"))?;
            r.f32s(&mut e.raw_obs, d, &what("observation"))?;
        }
        exps.push(e);
    }
    if r.at != bytes.len() {
        return Err(r.err(format!(
            "{} bytes after the last episode",
            bytes.len() - r.at
        )));
    }
    Ok((h, exps))
}

/// Prefixes safetensors bytes with the parameter header.
pub fn encode_params(version: u64, safetensors: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(16 + safetensors.len());
    b.extend_from_slice(PARAMS_MAGIC);
    b.extend_from_slice(&PROTOCOL.to_le_bytes());
    b.extend_from_slice(&0u16.to_le_bytes());
    b.extend_from_slice(&version.to_le_bytes());
    b.extend_from_slice(safetensors);
    b
}

/// The version and safetensors bytes of a parameter message.
pub fn decode_params(bytes: &[u8]) -> Result<(u64, &[u8]), DecodeError> {
    let mut r = Reader { b: bytes, at: 0 };
    if &r.arr::<4>("magic")? != PARAMS_MAGIC {
        return Err(DecodeError {
            at: 0,
            what: "not a parameter message (magic is not STPM)".into(),
        });
    }
    let p = r.u16("protocol")?;
    if p != PROTOCOL {
        return Err(DecodeError {
            at: 4,
            what: format!("protocol {p}, this worker speaks {PROTOCOL}"),
        });
    }
    r.u16("reserved")?;
    let v = r.u64("version")?;
    Ok((v, &bytes[16..]))
}

#[cfg(test)]
mod tests;
