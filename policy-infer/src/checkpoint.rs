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

use flock::obs::{ObsLayout, OBS_LAYOUT_VERSION, SUPPORTED_LAYOUT_VERSIONS};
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
    /// The commit the trainer binary that started the run was built from
    /// (`git rev-parse HEAD` at build time, `-dirty` appended when tracked files
    /// differed from it), if it was built in a git checkout. Checkpoints written
    /// before 2026-12-24 recorded the checkout's HEAD when the run started instead.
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
    let meta = parse_metadata(&json_path, &text)?;
    Ok((json_path, meta))
}

/// [`read_metadata`] of bytes already read (`json_path` names them in errors).
pub fn parse_metadata(json_path: &Path, text: &[u8]) -> Result<Metadata> {
    let json_path = json_path.to_path_buf();
    let meta: Metadata = serde_json::from_slice(text).map_err(|e| CheckpointError::Metadata {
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
    if !SUPPORTED_LAYOUT_VERSIONS.contains(&meta.obs_layout_version) {
        return Err(CheckpointError::LayoutVersion {
            path: json_path,
            found: meta.obs_layout_version,
            expected: OBS_LAYOUT_VERSION,
        });
    }
    Ok(meta)
}

/// Reads `path`, checking that it has `bytes` bytes and FNV-1a 64 checksum `fnv`
/// (a truncated, torn or corrupt file is an error naming it).
///
/// When `path` is missing or disagrees and its staging file ([`pending_path`]) agrees,
/// the staging file's bytes are returned: a writer that stages a file, writes the
/// metadata naming it, then renames the staging file over `path`, leaves a readable
/// set wherever it is killed.
pub fn read_checked(path: &Path, bytes: u64, fnv: &str) -> Result<Vec<u8>> {
    let main = std::fs::read(path)
        .map_err(io(path))
        .and_then(|d| check_bytes(path, &d, bytes, fnv).map(|()| d));
    match main {
        Ok(d) => Ok(d),
        Err(e) => {
            let p = pending_path(path);
            match std::fs::read(&p) {
                Ok(d) if check_bytes(&p, &d, bytes, fnv).is_ok() => Ok(d),
                _ => Err(e),
            }
        }
    }
}

/// The staging file of `path`: `<path>.pending`. A new version of a file that
/// metadata elsewhere names by size and checksum is written there first, the metadata
/// next, and the staging file is then renamed over `path` (see [`read_checked`]).
pub fn pending_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".pending");
    PathBuf::from(s)
}

/// The check of [`read_checked`] on bytes already read.
pub fn check_bytes(path: &Path, data: &[u8], bytes: u64, fnv: &str) -> Result<()> {
    if data.len() as u64 != bytes {
        return Err(CheckpointError::Truncated {
            path: path.to_path_buf(),
            expected: bytes,
            actual: data.len() as u64,
        });
    }
    let sum = fnv64(data);
    if sum != fnv {
        return Err(CheckpointError::Checksum {
            path: path.to_path_buf(),
            expected: fnv.to_string(),
            actual: sum,
        });
    }
    Ok(())
}

/// Reads the weights file of `meta` (beside `json_path`), checking the size and
/// checksum recorded for it. Returns the file's path and bytes.
pub fn read_weights(json_path: &Path, meta: &Metadata) -> Result<(PathBuf, Vec<u8>)> {
    let base = json_path.parent().unwrap_or(Path::new("."));
    let path = base.join(&meta.weights_file);
    let data = read_checked(&path, meta.weights_bytes, &meta.weights_fnv64)?;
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

/// The observation layout of `scenario` in layout version `version` (the one a
/// checkpoint records; `path` names the checkpoint in the error).
pub fn layout_of(path: &Path, version: u32, scenario: &Scenario) -> Result<ObsLayout> {
    ObsLayout::of(scenario)
        .with_version(version)
        .ok_or_else(|| CheckpointError::LayoutVersion {
            path: metadata_path(path),
            found: version,
            expected: OBS_LAYOUT_VERSION,
        })
}

/// Checks that `scenario`'s observation, in layout version `version`, has length
/// `obs_dim`, the one the policy was trained on (`path` names the checkpoint in the
/// error).
pub fn check_obs_len(path: &Path, obs_dim: usize, version: u32, scenario: &Scenario) -> Result<()> {
    let len = layout_of(path, version, scenario)?.len();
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
        Self::from_parts(meta, &weights, &data)
    }

    /// [`ActorCheckpoint::load`] of files already read: the metadata JSON (`json_path`
    /// names it in errors) and the weights file's bytes, with the same checks.
    pub fn from_bytes(json_path: &Path, meta_json: &[u8], weights: &[u8]) -> Result<Self> {
        let meta = parse_metadata(json_path, meta_json)?;
        let base = json_path.parent().unwrap_or(Path::new("."));
        let path = base.join(&meta.weights_file);
        check_bytes(&path, weights, meta.weights_bytes, &meta.weights_fnv64)?;
        Self::from_parts(meta, &path, weights)
    }

    fn from_parts(meta: Metadata, weights: &Path, data: &[u8]) -> Result<Self> {
        let weights = weights.to_path_buf();
        let st = SafeTensors::deserialize(data).map_err(|e| CheckpointError::Weights {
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
        check_obs_len(
            path,
            self.meta.net.obs_dim,
            self.meta.obs_layout_version,
            scenario,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::tensor::TensorView;

    fn f32_bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn f64_bytes(v: &[f64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// Writes a checkpoint by hand (no candle): obs 2 → 2 → 2 → 3, the tensors of
    /// `tensors` (name, dtype, shape, bytes), and metadata recording their size and
    /// checksum.
    fn write(dir: &Path, tensors: &[(&str, Dtype, Vec<usize>, Vec<u8>)]) -> PathBuf {
        let views: Vec<(&str, TensorView<'_>)> = tensors
            .iter()
            .map(|(n, d, s, b)| (*n, TensorView::new(*d, s.clone(), b).expect("view")))
            .collect();
        let bytes = safetensors::tensor::serialize(views, None).expect("serialize");
        std::fs::write(dir.join("p.safetensors"), &bytes).expect("write weights");
        let mut net = NetConfig::new(2);
        net.hidden = 2;
        let meta = Metadata {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            obs_layout_version: OBS_LAYOUT_VERSION,
            net,
            v_max_m_s: 3.0,
            action_repeat: 1,
            action_smoothing: 0.0,
            airframe: "sih-quadx".into(),
            scenario: "hand".into(),
            scenario_file: String::new(),
            hyperparameters: serde_json::json!({}),
            seed: 0,
            env_steps: 0,
            updates: 0,
            git_commit: None,
            resumed_git_commits: Vec::new(),
            obs_norm_count: 4.0,
            weights_file: "p.safetensors".into(),
            weights_bytes: bytes.len() as u64,
            weights_fnv64: fnv64(&bytes),
            eval: None,
        };
        let json = dir.join("p.json");
        std::fs::write(&json, serde_json::to_vec(&meta).expect("json")).expect("write json");
        json
    }

    fn good() -> Vec<(&'static str, Dtype, Vec<usize>, Vec<u8>)> {
        vec![
            (
                "actor.l0.weight",
                Dtype::F32,
                vec![2, 2],
                f32_bytes(&[1.0, 2.0, 3.0, 4.0]),
            ),
            (
                "actor.l0.bias",
                Dtype::F32,
                vec![2],
                f32_bytes(&[0.5, -0.5]),
            ),
            (
                "actor.l1.weight",
                Dtype::F32,
                vec![2, 2],
                f32_bytes(&[0.0, 1.0, 1.0, 0.0]),
            ),
            (
                "actor.l1.bias",
                Dtype::F32,
                vec![2],
                f32_bytes(&[0.0, 0.25]),
            ),
            (
                "actor.mu.weight",
                Dtype::F32,
                vec![3, 2],
                f32_bytes(&[1.0; 6]),
            ),
            (
                "actor.mu.bias",
                Dtype::F32,
                vec![3],
                f32_bytes(&[0.0, 0.1, 0.2]),
            ),
            (
                "actor.log_std",
                Dtype::F32,
                vec![3],
                f32_bytes(&[-1.0, -1.0, -2.0]),
            ),
            (
                "obs_norm.mean",
                Dtype::F64,
                vec![2],
                f64_bytes(&[0.125, -3.0]),
            ),
            ("obs_norm.var", Dtype::F64, vec![2], f64_bytes(&[2.0, 0.5])),
        ]
    }

    #[test]
    fn hand_written_checkpoint_reads_back_exactly_and_bad_tensors_are_named() {
        let dir = std::env::temp_dir().join(format!("policy-infer-ck-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let json = write(&dir, &good());
        let ck = ActorCheckpoint::load(&json).expect("load");
        let l = &ck.actor.layers;
        assert_eq!((l[0].inputs, l[0].outputs, l[2].outputs), (2, 2, 3));
        assert_eq!(l[0].weight, vec![1.0, 2.0, 3.0, 4.0]);
        assert_eq!(l[1].bias, vec![0.0, 0.25]);
        assert_eq!(l[2].bias, vec![0.0, 0.1, 0.2]);
        assert_eq!(ck.actor.log_std, vec![-1.0, -1.0, -2.0]);
        assert_eq!(ck.obs_norm.mean, vec![0.125, -3.0]);
        assert_eq!(ck.obs_norm.var, vec![2.0, 0.5]);
        assert_eq!(ck.obs_norm.count, 4.0);
        // The .safetensors name finds the same checkpoint.
        assert_eq!(
            ActorCheckpoint::load(&dir.join("p.safetensors")).expect("st"),
            ck
        );

        let mut t = good();
        t[3] = ("actor.l1.bias", Dtype::I32, vec![2], vec![0; 8]);
        write(&dir, &t);
        let e = ActorCheckpoint::load(&json).expect_err("dtype").to_string();
        assert!(
            e.contains("actor.l1.bias") && e.contains("element type I32"),
            "{e}"
        );

        let mut t = good();
        t[4] = (
            "actor.mu.weight",
            Dtype::F32,
            vec![2, 3],
            f32_bytes(&[1.0; 6]),
        );
        write(&dir, &t);
        let e = ActorCheckpoint::load(&json).expect_err("shape").to_string();
        assert!(
            e.contains("actor.mu.weight") && e.contains("expected [3, 2]"),
            "{e}"
        );

        let mut t = good();
        t.remove(8);
        write(&dir, &t);
        let e = ActorCheckpoint::load(&json)
            .expect_err("missing")
            .to_string();
        assert!(
            e.contains("obs_norm.var") && e.contains("missing") && e.contains("p.safetensors"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
