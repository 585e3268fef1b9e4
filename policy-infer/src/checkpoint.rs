//! Checkpoints: weights as safetensors, metadata as JSON beside them; the reading
//! half, without candle.
//!
//! A checkpoint `P.json` names its weights file (`P.safetensors`) and records its
//! size and FNV-1a 64 checksum, so a truncated or torn write is a clear error, not
//! garbage weights (`policy::checkpoint` writes both atomically, weights first).
//!
//! The safetensors file holds every network parameter (F32, names from
//! [`NetConfig::shapes`]) plus `obs_norm.mean` and `obs_norm.var` (F64); the JSON
//! holds [`Metadata`]: the observation layout version the policy was trained with (a
//! mismatch refuses to load), the action bound, airframe, scenario, hyperparameters,
//! seed, env steps, git commit and evaluation figures. [`ActorCheckpoint::load`] reads
//! what inference needs — the actor and the normaliser — with the `safetensors` crate
//! and checks every shape and element type it reads.

use std::path::{Path, PathBuf};

use flock::obs::{ObsLayout, OBS_LAYOUT_VERSION};
use flock::scenario::Scenario;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use crate::actor::{ActorWeights, Dense, NetConfig, ACTOR_LAYERS};
use crate::error::{CheckpointError, Result};
use crate::norm::RunningMeanStd;

/// The `format` field of every checkpoint.
pub const FORMAT: &str = "starling-policy";
/// Version of this checkpoint format.
pub const FORMAT_VERSION: u32 = 1;

/// The JSON half of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Metadata {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`] when written.
    pub format_version: u32,
    /// `flock::obs::OBS_LAYOUT_VERSION` the policy was trained with.
    pub obs_layout_version: u32,
    /// Network sizes.
    pub net: NetConfig,
    /// Action bound: actions are in units of this speed (m/s).
    pub v_max_m_s: f64,
    /// A decision is held for this many control ticks.
    pub action_repeat: u32,
    /// Setpoint smoothing α: at each decision the setpoint becomes
    /// α · previous + (1 − α) · new (0: none).
    pub action_smoothing: f64,
    /// Airframe trained on.
    pub airframe: String,
    /// Scenario name trained on.
    pub scenario: String,
    /// Scenario file trained on.
    pub scenario_file: String,
    /// Training hyperparameters (free-form, for the record).
    pub hyperparameters: serde_json::Value,
    /// Root training seed.
    pub seed: u64,
    /// Agent control steps trained on.
    pub env_steps: u64,
    /// PPO updates done.
    pub updates: u64,
    /// `git rev-parse HEAD` of the training build's tree when the run started, if
    /// available (`-dirty` appended when tracked files had uncommitted changes).
    pub git_commit: Option<String>,
    /// The same at each `--resume`, as `update N: COMMIT` (N: the update it continued
    /// from); absent for a run never resumed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub resumed_git_commits: Vec<String>,
    /// Rows seen by the observation normaliser.
    pub obs_norm_count: f64,
    /// Weights file, relative to this JSON file's folder.
    pub weights_file: String,
    /// Size of the weights file (bytes).
    pub weights_bytes: u64,
    /// FNV-1a 64 of the weights file, hex.
    pub weights_fnv64: String,
    /// Evaluation figures, if any.
    pub eval: Option<serde_json::Value>,
}

/// FNV-1a 64 of `bytes`, as 16 hex digits.
pub fn fnv64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// [`CheckpointError::Io`] for `path`.
pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |cause| CheckpointError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

/// The metadata file a `policy:PATH` names: a folder means `PATH/policy.json`,
/// `X.safetensors` means `X.json`, anything else is taken as the JSON file.
pub fn metadata_path(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join("policy.json")
    } else if path.extension().is_some_and(|e| e == "safetensors") {
        path.with_extension("json")
    } else {
        path.to_path_buf()
    }
}

/// Reads and checks the metadata a `policy:PATH` names (see [`metadata_path`]):
/// format, format version and observation layout version. Returns the JSON file's
/// path with it.
pub fn read_metadata(path: &Path) -> Result<(PathBuf, Metadata)> {
    let json_path = metadata_path(path);
    let text = std::fs::read(&json_path).map_err(io(&json_path))?;
    let meta: Metadata = serde_json::from_slice(&text).map_err(|e| CheckpointError::Metadata {
        path: json_path.clone(),
        msg: e.to_string(),
    })?;
    if meta.format != FORMAT || meta.format_version != FORMAT_VERSION {
        return Err(CheckpointError::Metadata {
            path: json_path,
            msg: format!(
                "format `{}` version {}, expected `{FORMAT}` version {FORMAT_VERSION}",
                meta.format, meta.format_version
            ),
        });
    }
    if meta.obs_layout_version != OBS_LAYOUT_VERSION {
        return Err(CheckpointError::LayoutVersion {
            path: json_path,
            found: meta.obs_layout_version,
            expected: OBS_LAYOUT_VERSION,
        });
    }
    Ok((json_path, meta))
}

/// Reads the weights file of `meta` (beside `json_path`), checking the size and
/// checksum recorded for it. Returns the file's path and bytes.
pub fn read_weights(json_path: &Path, meta: &Metadata) -> Result<(PathBuf, Vec<u8>)> {
    let base = json_path.parent().unwrap_or(Path::new("."));
    let path = base.join(&meta.weights_file);
    let data = std::fs::read(&path).map_err(io(&path))?;
    if data.len() as u64 != meta.weights_bytes {
        return Err(CheckpointError::Truncated {
            path,
            expected: meta.weights_bytes,
            actual: data.len() as u64,
        });
    }
    let sum = fnv64(&data);
    if sum != meta.weights_fnv64 {
        return Err(CheckpointError::Checksum {
            path,
            expected: meta.weights_fnv64.clone(),
            actual: sum,
        });
    }
    Ok((path, data))
}

/// [`CheckpointError::Tensor`] for tensor `name` of weights file `path`.
pub fn tensor_err(path: &Path, name: &str, msg: impl Into<String>) -> CheckpointError {
    CheckpointError::Tensor {
        path: path.to_path_buf(),
        name: name.to_string(),
        msg: msg.into(),
    }
}

/// Checks that `scenario`'s observation has length `obs_dim`, the one the policy was
/// trained on (`path` names the checkpoint in the error).
pub fn check_obs_len(path: &Path, obs_dim: usize, scenario: &Scenario) -> Result<()> {
    let len = ObsLayout::of(scenario).len();
    if len != obs_dim {
        return Err(CheckpointError::ObsLen {
            path: metadata_path(path),
            found: obs_dim,
            expected: len,
            scenario: scenario.config.name.clone(),
        });
    }
    Ok(())
}

/// Tensor `name` of `st` (the weights file `path`) as numbers of type `T`, checked to
/// have `shape` and element type F32 or F64 (F64 → F32 rounds; F32 → F64 is exact).
fn read_tensor<T: FromLe>(
    st: &SafeTensors<'_>,
    path: &Path,
    name: &str,
    shape: &[usize],
) -> Result<Vec<T>> {
    let t = st
        .tensor(name)
        .map_err(|_| tensor_err(path, name, "missing"))?;
    if t.shape() != shape {
        return Err(tensor_err(
            path,
            name,
            format!("shape {:?}, expected {shape:?}", t.shape()),
        ));
    }
    let data = t.data();
    match t.dtype() {
        Dtype::F32 => Ok(data
            .chunks_exact(4)
            .map(|c| T::from_f32(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect()),
        Dtype::F64 => Ok(data
            .chunks_exact(8)
            .map(|c| {
                let mut b = [0u8; 8];
                b.copy_from_slice(c);
                T::from_f64(f64::from_le_bytes(b))
            })
            .collect()),
        other => Err(tensor_err(
            path,
            name,
            format!("element type {other:?}, expected F32 or F64"),
        )),
    }
}

/// Numbers a tensor can be read into.
trait FromLe {
    fn from_f32(x: f32) -> Self;
    fn from_f64(x: f64) -> Self;
}

impl FromLe for f32 {
    fn from_f32(x: f32) -> Self {
        x
    }
    fn from_f64(x: f64) -> Self {
        x as f32
    }
}

impl FromLe for f64 {
    fn from_f32(x: f32) -> Self {
        f64::from(x)
    }
    fn from_f64(x: f64) -> Self {
        x
    }
}

/// What inference needs of a checkpoint: its metadata, the actor and the observation
/// normaliser (the critic is training's business and is not read).
#[derive(Debug, Clone, PartialEq)]
pub struct ActorCheckpoint {
    /// Metadata.
    pub meta: Metadata,
    /// The actor.
    pub actor: ActorWeights,
    /// Observation normaliser.
    pub obs_norm: RunningMeanStd,
}

impl ActorCheckpoint {
    /// Loads a checkpoint's actor and normaliser (see [`metadata_path`] for what
    /// `path` may name), checking format, layout version, weights size, checksum and
    /// the shape and element type of every tensor read.
    pub fn load(path: &Path) -> Result<Self> {
        let (json_path, meta) = read_metadata(path)?;
        let (weights, data) = read_weights(&json_path, &meta)?;
        let st = SafeTensors::deserialize(&data).map_err(|e| CheckpointError::Weights {
            path: weights.clone(),
            msg: e.to_string(),
        })?;
        let cfg = meta.net;
        let shapes = cfg.actor_shapes();
        let shape_of = |name: &str| {
            shapes
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, s)| s.clone())
                .unwrap_or_default()
        };
        let mut layers = Vec::with_capacity(ACTOR_LAYERS.len());
        for l in ACTOR_LAYERS {
            let (wn, bn) = (format!("{l}.weight"), format!("{l}.bias"));
            let ws = shape_of(&wn);
            layers.push(Dense {
                inputs: ws[1],
                outputs: ws[0],
                weight: read_tensor(&st, &weights, &wn, &ws)?,
                bias: read_tensor(&st, &weights, &bn, &shape_of(&bn))?,
            });
        }
        let log_std = read_tensor(&st, &weights, "actor.log_std", &[cfg.action_dim])?;
        let d = cfg.obs_dim;
        let obs_norm = RunningMeanStd {
            mean: read_tensor(&st, &weights, "obs_norm.mean", &[d])?,
            var: read_tensor(&st, &weights, "obs_norm.var", &[d])?,
            count: meta.obs_norm_count,
        };
        Ok(Self {
            actor: ActorWeights {
                layers,
                log_std,
                mean_output: cfg.mean_output,
            },
            meta,
            obs_norm,
        })
    }

    /// Checks that `scenario`'s observation has the length the policy was trained
    /// on (`path` names the checkpoint in the error).
    pub fn check_scenario(&self, path: &Path, scenario: &Scenario) -> Result<()> {
        check_obs_len(path, self.meta.net.obs_dim, scenario)
    }
}
