//! Checkpoints: weights as safetensors, metadata as JSON beside them.
//!
//! A checkpoint `P.json` names its weights file (`P.safetensors`) and records its
//! size and FNV-1a 64 checksum, so a truncated or torn write is a clear error, not
//! garbage weights. Both files are written atomically (temp file, then rename),
//! weights first: a reader sees the old pair or the new pair, and a crash between
//! the two renames leaves a pair whose checksum disagrees (detected on load).
//!
//! The safetensors file holds every network parameter (names from
//! [`crate::net::NetConfig::shapes`]) plus `obs_norm.mean` and `obs_norm.var` (F64);
//! the JSON holds [`Metadata`]: the observation layout version the policy was
//! trained with (a mismatch refuses to load), the action bound, airframe, scenario,
//! hyperparameters, seed, env steps, git commit and evaluation figures.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use flock::obs::{ObsLayout, OBS_LAYOUT_VERSION, SUPPORTED_LAYOUT_VERSIONS};
use flock::scenario::Scenario;
use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};
use crate::net::{ActorCritic, NetConfig};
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

/// A policy checkpoint in memory.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// Metadata (the weights fields are filled in by [`Checkpoint::save`]).
    pub meta: Metadata,
    /// Networks.
    pub net: ActorCritic,
    /// Observation normaliser.
    pub obs_norm: RunningMeanStd,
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

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PolicyError + '_ {
    move |cause| PolicyError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

/// Writes `bytes` to `path` atomically (temp file `<path>.tmp` in the same folder, fsync,
/// rename): [`starling_util::write_atomic`], with its error as [`PolicyError::Io`] for `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    starling_util::write_atomic(path, bytes).map_err(io(path))
}

/// Serialises named tensors to safetensors bytes.
pub fn tensors_to_bytes(tensors: &BTreeMap<String, Tensor>) -> Result<Vec<u8>> {
    safetensors::tensor::serialize(tensors.iter().map(|(k, v)| (k.as_str(), v)), None)
        .map_err(|e| PolicyError::Candle(candle_core::Error::Msg(format!("safetensors: {e}"))))
}

/// Writes named tensors atomically; returns (bytes, checksum).
pub fn write_tensors(path: &Path, tensors: &BTreeMap<String, Tensor>) -> Result<(u64, String)> {
    let bytes = tensors_to_bytes(tensors)?;
    write_atomic(path, &bytes)?;
    Ok((bytes.len() as u64, fnv64(&bytes)))
}

/// Reads named tensors, checking the size and checksum recorded for them.
pub fn read_tensors(path: &Path, bytes: u64, fnv: &str) -> Result<HashMap<String, Tensor>> {
    let data = std::fs::read(path).map_err(io(path))?;
    if data.len() as u64 != bytes {
        return Err(PolicyError::Truncated {
            path: path.to_path_buf(),
            expected: bytes,
            actual: data.len() as u64,
        });
    }
    let sum = fnv64(&data);
    if sum != fnv {
        return Err(PolicyError::Checksum {
            path: path.to_path_buf(),
            expected: fnv.to_string(),
            actual: sum,
        });
    }
    candle_core::safetensors::load_buffer(&data, &Device::Cpu).map_err(|e| PolicyError::Weights {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })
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

fn tensor_err(path: &Path, name: &str, msg: impl Into<String>) -> PolicyError {
    PolicyError::Tensor {
        path: path.to_path_buf(),
        name: name.to_string(),
        msg: msg.into(),
    }
}

impl Checkpoint {
    /// Writes `json_path` and its weights file (`json_path` with `.safetensors`)
    /// atomically, weights first; fills in the weights fields of the metadata.
    pub fn save(&mut self, json_path: &Path) -> Result<()> {
        let weights = json_path.with_extension("safetensors");
        let mut t = self.net.tensors()?;
        let d = self.obs_norm.dim();
        t.insert(
            "obs_norm.mean".into(),
            Tensor::from_slice(&self.obs_norm.mean, d, &Device::Cpu)?,
        );
        t.insert(
            "obs_norm.var".into(),
            Tensor::from_slice(&self.obs_norm.var, d, &Device::Cpu)?,
        );
        let (bytes, sum) = write_tensors(&weights, &t)?;
        self.meta.format = FORMAT.into();
        self.meta.format_version = FORMAT_VERSION;
        self.meta.obs_norm_count = self.obs_norm.count;
        self.meta.weights_file = weights
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        self.meta.weights_bytes = bytes;
        self.meta.weights_fnv64 = sum;
        let json = serde_json::to_vec_pretty(&self.meta).map_err(|e| PolicyError::Metadata {
            path: json_path.to_path_buf(),
            msg: e.to_string(),
        })?;
        write_atomic(json_path, &json)
    }

    /// Loads a checkpoint (see [`metadata_path`] for what `path` may name),
    /// checking format, layout version, weights size, checksum and every shape.
    pub fn load(path: &Path) -> Result<Self> {
        let json_path = metadata_path(path);
        let text = std::fs::read(&json_path).map_err(io(&json_path))?;
        let meta: Metadata = serde_json::from_slice(&text).map_err(|e| PolicyError::Metadata {
            path: json_path.clone(),
            msg: e.to_string(),
        })?;
        if meta.format != FORMAT || meta.format_version != FORMAT_VERSION {
            return Err(PolicyError::Metadata {
                path: json_path,
                msg: format!(
                    "format `{}` version {}, expected `{FORMAT}` version {FORMAT_VERSION}",
                    meta.format, meta.format_version
                ),
            });
        }
        if !SUPPORTED_LAYOUT_VERSIONS.contains(&meta.obs_layout_version) {
            return Err(PolicyError::LayoutVersion {
                path: json_path,
                found: meta.obs_layout_version,
                expected: OBS_LAYOUT_VERSION,
            });
        }
        let base = json_path.parent().unwrap_or(Path::new("."));
        let weights = base.join(&meta.weights_file);
        let tensors = read_tensors(&weights, meta.weights_bytes, &meta.weights_fnv64)?;
        let net = ActorCritic::from_tensors(meta.net, &tensors)
            .map_err(|(n, m)| tensor_err(&weights, &n, m))?;
        let d = meta.net.obs_dim;
        let stat = |name: &str| -> Result<Vec<f64>> {
            let t = tensors
                .get(name)
                .ok_or_else(|| tensor_err(&weights, name, "missing"))?;
            if t.dims() != [d] {
                return Err(tensor_err(
                    &weights,
                    name,
                    format!("shape {:?}, expected [{d}]", t.dims()),
                ));
            }
            Ok(t.to_dtype(DType::F64)?.to_vec1()?)
        };
        let obs_norm = RunningMeanStd {
            mean: stat("obs_norm.mean")?,
            var: stat("obs_norm.var")?,
            count: meta.obs_norm_count,
        };
        Ok(Self {
            meta,
            net,
            obs_norm,
        })
    }

    /// The observation layout of `scenario` in the version the policy was trained
    /// with (`path` names the checkpoint in the error).
    pub fn layout(&self, path: &Path, scenario: &Scenario) -> Result<ObsLayout> {
        ObsLayout::of(scenario)
            .with_version(self.meta.obs_layout_version)
            .ok_or_else(|| PolicyError::LayoutVersion {
                path: metadata_path(path),
                found: self.meta.obs_layout_version,
                expected: OBS_LAYOUT_VERSION,
            })
    }

    /// Checks that `scenario`'s observation, in the policy's layout version, has the
    /// length the policy was trained on (`path` names the checkpoint in the error).
    pub fn check_scenario(&self, path: &Path, scenario: &Scenario) -> Result<()> {
        let len = self.layout(path, scenario)?.len();
        if len != self.meta.net.obs_dim {
            return Err(PolicyError::ObsLen {
                path: metadata_path(path),
                found: self.meta.net.obs_dim,
                expected: len,
                scenario: scenario.config.name.clone(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::PolicyController;
    use flock::controllers::{Action, Controller};
    use flock::env::Env;

    fn scenario() -> Scenario {
        Scenario::load(Path::new("../configs/scenarios/open-5.toml")).expect("open-5")
    }

    fn checkpoint(s: &Scenario) -> Checkpoint {
        let d = ObsLayout::of(s).len();
        let mut cfg = NetConfig::new(d);
        cfg.hidden = 16;
        cfg.embed = 8;
        let net = ActorCritic::new(cfg, 11).expect("net");
        // Non-trivial mean layer and normaliser so that actions differ per drone.
        let mut t: HashMap<String, Tensor> = net.tensors().expect("t").into_iter().collect();
        let w = t["actor.mu.weight"].affine(300.0, 0.0).expect("scale");
        t.insert("actor.mu.weight".into(), w);
        let net = ActorCritic::from_tensors(cfg, &t).expect("net");
        let mut obs_norm = RunningMeanStd::new(d);
        let env = Env::new(s, 3);
        let layout = ObsLayout::of(s);
        let mut rows = vec![0.0f32; d * env.observations().len()];
        for (o, r) in env.observations().iter().zip(rows.chunks_mut(d)) {
            layout.write(o, r);
        }
        obs_norm.update(&rows);
        Checkpoint {
            meta: Metadata {
                format: FORMAT.into(),
                format_version: FORMAT_VERSION,
                obs_layout_version: OBS_LAYOUT_VERSION,
                net: cfg,
                v_max_m_s: s.config.v_max_m_s,
                action_repeat: 1,
                action_smoothing: 0.0,
                airframe: s.config.airframe.clone(),
                scenario: s.config.name.clone(),
                scenario_file: s.source.display().to_string(),
                hyperparameters: serde_json::json!({}),
                seed: 0,
                env_steps: 0,
                updates: 0,
                git_commit: None,
                resumed_git_commits: Vec::new(),
                obs_norm_count: 0.0,
                weights_file: String::new(),
                weights_bytes: 0,
                weights_fnv64: String::new(),
                eval: None,
            },
            net,
            obs_norm,
        }
    }

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("policy-ck-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("tmpdir");
        d
    }

    fn actions(c: &mut dyn Controller, s: &Scenario) -> Vec<Action> {
        let env = Env::new(s, 5);
        let mut a = vec![Action::default(); s.config.agents];
        c.act(env.observations(), &mut a);
        a
    }

    #[test]
    fn save_then_load_gives_identical_actions() {
        let s = scenario();
        let dir = tmpdir("roundtrip");
        let mut ck = checkpoint(&s);
        ck.save(&dir.join("policy.json")).expect("save");
        let mut before = PolicyController::from_checkpoint(&ck, &s, "a".into()).expect("c");
        let mut after = PolicyController::load(&dir, &s).expect("load");
        let (a, b) = (actions(&mut before, &s), actions(&mut after, &s));
        assert_eq!(a, b);
        assert!(a[0] != a[1], "actions should differ per drone: {a:?}");
        // Same through the .safetensors name.
        let mut again = PolicyController::load(&dir.join("policy.safetensors"), &s).expect("st");
        assert_eq!(actions(&mut again, &s), a);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn truncated_corrupt_or_mismatched_checkpoints_give_clear_errors() {
        let s = scenario();
        let dir = tmpdir("bad");
        let json = dir.join("policy.json");
        let mut ck = checkpoint(&s);
        ck.save(&json).expect("save");
        let weights = dir.join("policy.safetensors");
        let good = std::fs::read(&weights).expect("read");

        std::fs::write(&weights, &good[..good.len() / 2]).expect("truncate");
        let e = Checkpoint::load(&dir).expect_err("truncated").to_string();
        assert!(
            e.contains("truncated") && e.contains("policy.safetensors"),
            "{e}"
        );

        let mut bad = good.clone();
        let k = bad.len() - 3;
        bad[k] ^= 0xff;
        std::fs::write(&weights, &bad).expect("corrupt");
        let e = Checkpoint::load(&dir).expect_err("corrupt").to_string();
        assert!(e.contains("checksum"), "{e}");

        std::fs::write(&weights, &good).expect("restore");
        let text = std::fs::read_to_string(&json).expect("json");
        std::fs::write(&json, &text[..text.len() / 2]).expect("cut json");
        let e = Checkpoint::load(&dir).expect_err("json").to_string();
        assert!(
            e.contains("bad checkpoint metadata") && e.contains("policy.json"),
            "{e}"
        );

        let v = text.replace(
            &format!("\"obs_layout_version\": {OBS_LAYOUT_VERSION}"),
            "\"obs_layout_version\": 999",
        );
        std::fs::write(&json, v).expect("layout");
        let e = Checkpoint::load(&dir).expect_err("layout").to_string();
        assert!(e.contains("layout version 999"), "{e}");

        std::fs::write(&json, &text).expect("restore json");
        let mut other = s.config.clone();
        other.sensing.rays = 12;
        let s2 = Scenario::from_config(other, &s.source).expect("s2");
        let e = PolicyController::load(&dir, &s2)
            .expect_err("len")
            .to_string();
        assert!(e.contains("observations of length"), "{e}");

        let e = Checkpoint::load(&dir.join("nope"))
            .expect_err("missing")
            .to_string();
        assert!(e.contains("nope"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
