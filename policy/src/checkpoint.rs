//! Checkpoints: weights as safetensors, metadata as JSON beside them.
//!
//! The format, [`Metadata`] and the checked reads live in `policy_infer::checkpoint`
//! (re-exported here) so that inference needs no candle; this module adds the
//! training side: [`Checkpoint`] (the whole actor-critic as candle tensors) and its
//! atomic save. Every file is written atomically (temp file, fsync, rename), and the
//! pair is too: the new weights are staged (`policy.safetensors.pending`), the JSON
//! naming them by size and checksum is renamed in, then the staging file is renamed
//! over the weights. A reader that finds the weights disagreeing with the JSON takes
//! the staging file ([`read_checked`]), so a writer killed anywhere leaves the old
//! pair or the new one, never an unreadable one.
//!
//! The safetensors file holds every network parameter (names from
//! [`crate::net::NetConfig::shapes`]) plus `obs_norm.mean` and `obs_norm.var` (F64).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use flock::obs::ObsLayout;
use flock::scenario::Scenario;
use policy_infer::checkpoint::io;
pub use policy_infer::checkpoint::{
    check_obs_len, fnv64, layout_of, metadata_path, pending_path, read_checked, read_metadata,
    read_weights, tensor_err, ActorCheckpoint, Metadata, FORMAT, FORMAT_VERSION,
};
use policy_infer::CheckpointError;

use crate::error::{PolicyError, Result};
use crate::net::ActorCritic;
use crate::norm::RunningMeanStd;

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

/// Writes `bytes` to `path` atomically (temp file `<path>.tmp` in the same folder, fsync,
/// rename): [`starling_util::write_atomic`], with its error as [`CheckpointError::Io`] for
/// `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(starling_util::write_atomic(path, bytes).map_err(io(path))?)
}

/// Serialises named tensors to safetensors bytes.
pub fn tensors_to_bytes(tensors: &BTreeMap<String, Tensor>) -> Result<Vec<u8>> {
    safetensors::tensor::serialize(tensors.iter().map(|(k, v)| (k.as_str(), v)), None)
        .map_err(|e| PolicyError::Candle(candle_core::Error::Msg(format!("safetensors: {e}"))))
}

/// Stages `bytes` as the next version of `path`: writes [`pending_path`] atomically.
/// [`commit_pending`] renames it over `path` once the metadata naming it is written.
pub fn stage_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(&pending_path(path), bytes)
}

/// Renames `path`'s staging file over it (nothing to do without one).
pub fn commit_pending(path: &Path) -> Result<()> {
    match std::fs::rename(pending_path(path), path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io(path)(e).into()),
    }
}

/// Stages named tensors for `path` ([`stage_atomic`]); returns (bytes, checksum).
pub fn stage_tensors(path: &Path, tensors: &BTreeMap<String, Tensor>) -> Result<(u64, String)> {
    let bytes = tensors_to_bytes(tensors)?;
    stage_atomic(path, &bytes)?;
    Ok((bytes.len() as u64, fnv64(&bytes)))
}

/// Writes named tensors atomically; returns (bytes, checksum).
pub fn write_tensors(path: &Path, tensors: &BTreeMap<String, Tensor>) -> Result<(u64, String)> {
    let bytes = tensors_to_bytes(tensors)?;
    write_atomic(path, &bytes)?;
    Ok((bytes.len() as u64, fnv64(&bytes)))
}

/// Reads named tensors (candle, on the CPU), checking the size and checksum recorded
/// for them.
pub fn read_tensors(path: &Path, bytes: u64, fnv: &str) -> Result<HashMap<String, Tensor>> {
    let data = read_checked(path, bytes, fnv)?;
    candle_core::safetensors::load_buffer(&data, &Device::Cpu).map_err(|e| {
        CheckpointError::Weights {
            path: path.to_path_buf(),
            msg: e.to_string(),
        }
        .into()
    })
}

impl Checkpoint {
    /// Writes `json_path` and its weights file (`json_path` with `.safetensors`) as
    /// one atomic pair (see the module docs): [`Checkpoint::stage`], then
    /// [`Checkpoint::write_json`], then [`commit_pending`] of the weights.
    pub fn save(&mut self, json_path: &Path) -> Result<()> {
        self.stage(json_path)?;
        self.write_json(json_path)?;
        commit_pending(&json_path.with_extension("safetensors"))
    }

    /// Stages the weights of `json_path` (`json_path` with `.safetensors`, see
    /// [`stage_atomic`]) and fills in the weights fields of the metadata. Nothing
    /// changes for readers until [`Checkpoint::write_json`].
    pub fn stage(&mut self, json_path: &Path) -> Result<()> {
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
        let (bytes, sum) = stage_tensors(&weights, &t)?;
        self.meta.format = FORMAT.into();
        self.meta.format_version = FORMAT_VERSION;
        self.meta.obs_norm_count = self.obs_norm.count;
        self.meta.weights_file = weights
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        self.meta.weights_bytes = bytes;
        self.meta.weights_fnv64 = sum;
        Ok(())
    }

    /// Writes the metadata to `json_path` atomically (after [`Checkpoint::stage`]).
    pub fn write_json(&self, json_path: &Path) -> Result<()> {
        let json =
            serde_json::to_vec_pretty(&self.meta).map_err(|e| CheckpointError::Metadata {
                path: json_path.to_path_buf(),
                msg: e.to_string(),
            })?;
        write_atomic(json_path, &json)
    }

    /// Loads a checkpoint (see [`metadata_path`] for what `path` may name),
    /// checking format, layout version, weights size, checksum and every shape.
    pub fn load(path: &Path) -> Result<Self> {
        let (json_path, meta) = read_metadata(path)?;
        Self::from_meta(json_path.parent().unwrap_or(Path::new(".")), meta)
    }

    /// The checkpoint `meta` describes, its weights file in `dir` (metadata kept
    /// elsewhere, e.g. in a train state), checking the weights as [`Checkpoint::load`] does.
    pub fn from_meta(dir: &Path, meta: Metadata) -> Result<Self> {
        let weights = dir.join(&meta.weights_file);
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
                )
                .into());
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
        Ok(layout_of(path, self.meta.obs_layout_version, scenario)?)
    }

    /// Checks that `scenario`'s observation, in the policy's layout version, has the
    /// length the policy was trained on (`path` names the checkpoint in the error).
    pub fn check_scenario(&self, path: &Path, scenario: &Scenario) -> Result<()> {
        Ok(check_obs_len(
            path,
            self.meta.net.obs_dim,
            self.meta.obs_layout_version,
            scenario,
        )?)
    }

    /// Upgrades a checkpoint trained with observation layout version 2 to the current
    /// version 3, for warm-starting training from it (`trainer train --init-from`).
    /// Version 3 appends the next corridor segment's direction (2 entries) to the self
    /// slice; the upgraded networks give those inputs zero weight, so the policy and the
    /// critic compute exactly what they computed before on every observation, and
    /// training then learns what the new inputs are worth. Their normaliser statistics
    /// start as those of the nearest segment's direction (what the next segment's is on
    /// a straight corridor). A version-3 checkpoint is returned unchanged; `path` names
    /// the checkpoint in the error for any other version.
    pub fn upgraded(mut self, path: &Path) -> Result<Self> {
        match self.meta.obs_layout_version {
            3 => return Ok(self),
            2 => {}
            found => {
                return Err(CheckpointError::Metadata {
                    path: path.to_path_buf(),
                    msg: format!(
                        "observation layout version {found} cannot be upgraded (only 2 → 3)"
                    ),
                }
                .into())
            }
        }
        let at = ObsLayout::SELF_V2;
        let extra = ObsLayout::SELF - ObsLayout::SELF_V2;
        let mut cfg = self.meta.net;
        cfg.obs_dim += extra;
        let mut t: HashMap<String, Tensor> = self.net.tensors()?.into_iter().collect();
        for name in ["actor.l0.weight", "critic.phi.weight", "critic.l0.weight"] {
            let w = &t[name];
            let rows = w.dim(0)?;
            let zeros = Tensor::zeros((rows, extra), w.dtype(), w.device())?;
            let cols = w.dim(1)?;
            let grown = Tensor::cat(
                &[&w.narrow(1, 0, at)?, &zeros, &w.narrow(1, at, cols - at)?],
                1,
            )?;
            t.insert(name.to_string(), grown);
        }
        self.net = ActorCritic::from_tensors(cfg, &t).map_err(|(n, m)| tensor_err(path, &n, m))?;
        // The nearest segment's direction (f, l) is the last two entries of the v2 self slice.
        for v in [&mut self.obs_norm.mean, &mut self.obs_norm.var] {
            let copy: Vec<f64> = v[at - extra..at].to_vec();
            v.splice(at..at, copy);
        }
        self.meta.net = cfg;
        self.meta.obs_layout_version = 3;
        Ok(self)
    }

    /// What inference needs of this checkpoint (the actor on plain numbers, the
    /// normaliser, the metadata): the same values `ActorCheckpoint::load` reads from
    /// the saved files.
    pub fn actor_checkpoint(&self) -> Result<ActorCheckpoint> {
        Ok(ActorCheckpoint {
            meta: self.meta.clone(),
            actor: self.net.actor_weights()?,
            obs_norm: self.obs_norm.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::PolicyController;
    use crate::net::NetConfig;
    use flock::controllers::{Action, Controller};
    use flock::env::Env;
    use flock::obs::{ObsLayout, OBS_LAYOUT_VERSION};
    use std::path::PathBuf;

    fn scenario() -> Scenario {
        Scenario::load(Path::new("../configs/scenarios/open-5.toml")).expect("open-5")
    }

    #[test]
    fn a_save_killed_anywhere_leaves_a_loadable_pair() {
        let s = scenario();
        let dir = std::env::temp_dir().join(format!("ck-staged-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let json = dir.join("policy.json");
        let mut old = checkpoint(&s);
        old.meta.updates = 1;
        old.save(&json).expect("save");
        let mut new = checkpoint(&s);
        new.obs_norm.mean[0] += 1.0;
        new.meta.updates = 2;
        // Killed after staging the weights: the old pair.
        new.stage(&json).expect("stage");
        assert_eq!(Checkpoint::load(&dir).expect("old pair").meta.updates, 1);
        // Killed after the JSON, before the rename: the new JSON with the staged weights.
        new.write_json(&json).expect("json");
        let back = Checkpoint::load(&dir).expect("new pair, staged weights");
        assert_eq!(back.meta.updates, 2);
        assert_eq!(back.meta.weights_fnv64, new.meta.weights_fnv64);
        assert!(pending_path(&dir.join("policy.safetensors")).exists());
        commit_pending(&dir.join("policy.safetensors")).expect("commit");
        assert!(!pending_path(&dir.join("policy.safetensors")).exists());
        assert_eq!(Checkpoint::load(&dir).expect("new pair").meta.updates, 2);
        // A torn weights file with no staging file is still an error naming it.
        let w = dir.join("policy.safetensors");
        let mut data = std::fs::read(&w).expect("read");
        data[100] ^= 1;
        std::fs::write(&w, &data).expect("write");
        let e = Checkpoint::load(&dir).expect_err("torn").to_string();
        assert!(e.contains("policy.safetensors"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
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
        let ac = ck.actor_checkpoint().expect("actor");
        let mut before =
            PolicyController::from_checkpoint(&ac, &s, "a".into()).expect("controller");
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

    #[test]
    fn a_v2_checkpoint_upgraded_to_v3_acts_and_values_as_before() {
        // The shipped layout-2 policy, upgraded, on bent-20 (where the next segment's
        // direction differs from the nearest one's around the bends): on the version-3
        // observation it gives the actions and critic values the original gives on the
        // version-2 observation of the same state.
        let dir = Path::new("../policies/flock-mappo");
        let old = Checkpoint::load(dir).expect("load");
        assert_eq!(old.meta.obs_layout_version, 2);
        let new = old.clone().upgraded(dir).expect("upgrade");
        assert_eq!(new.meta.obs_layout_version, 3);
        let s = Scenario::load(Path::new("../configs/scenarios/bent-20.toml")).expect("s");
        let (l2, l3) = (
            old.layout(dir, &s).expect("v2"),
            new.layout(dir, &s).expect("v3"),
        );
        assert_eq!(l3, ObsLayout::of(&s));
        assert_eq!(new.meta.net.obs_dim, l3.len());
        assert_eq!(new.obs_norm.mean.len(), l3.len());
        let mut env = Env::new(&s, 4);
        let mut c = PolicyController::load(dir, &s).expect("controller");
        let mut a = vec![Action::default(); s.config.agents];
        let (mut x2, mut x3, mut ids) = (Vec::new(), Vec::new(), Vec::new());
        let mut bends = 0;
        for _ in 0..1500 {
            for o in env.observations().iter().filter(|o| o.active).step_by(4) {
                let (mut r2, mut r3) = (vec![0.0f32; l2.len()], vec![0.0f32; l3.len()]);
                l2.write(o, &mut r2);
                l3.write(o, &mut r3);
                bends += usize::from(r3[10..12] != r3[8..10]);
                let (mut n2, mut n3) = (vec![0.0f32; l2.len()], vec![0.0f32; l3.len()]);
                old.obs_norm.normalize(&r2, &mut n2);
                new.obs_norm.normalize(&r3, &mut n3);
                x2.extend_from_slice(&n2);
                x3.extend_from_slice(&n3);
                ids.push(0u64);
            }
            c.act(env.observations(), &mut a);
            env.step(&a);
        }
        assert!(bends > 100, "only {bends} observations saw a bend");
        let b = ids.len();
        let t2 = Tensor::from_slice(&x2, (b, l2.len()), &Device::Cpu).expect("x2");
        let t3 = Tensor::from_slice(&x3, (b, l3.len()), &Device::Cpu).expect("x3");
        let g = crate::net::Groups::from_ids(&ids);
        let pairs = [
            (old.net.actor_mean(&t2), new.net.actor_mean(&t3)),
            (
                old.net.values(&t2, &g).and_then(|v| Ok(v.unsqueeze(1)?)),
                new.net.values(&t3, &g).and_then(|v| Ok(v.unsqueeze(1)?)),
            ),
        ];
        for (want, got) in pairs {
            let want: Vec<Vec<f32>> = want.expect("old").to_vec2().expect("v");
            let got: Vec<Vec<f32>> = got.expect("new").to_vec2().expect("v");
            for (w, g) in want.iter().zip(&got) {
                for (w, g) in w.iter().zip(g) {
                    assert!(crate::net::tests::close(*g, *w), "{g} vs {w}");
                }
            }
        }
        let mut v1 = old.clone();
        v1.meta.obs_layout_version = 1;
        let e = v1.upgraded(dir).expect_err("v1").to_string();
        assert!(e.contains("version 1 cannot be upgraded"), "{e}");
    }

    #[test]
    fn shipped_policy_plain_forward_matches_candle() {
        // The shipped checkpoint read both ways: the candle loader and the plain
        // safetensors reader give the same actor and normaliser bit for bit, and the
        // plain forward pass agrees with candle's to 1e-5 relative on the normalised
        // observations of real episodes and on random inputs.
        let dir = Path::new("../policies/flock-mappo");
        let ck = Checkpoint::load(dir).expect("candle load");
        let plain = ActorCheckpoint::load(dir).expect("plain load");
        assert_eq!(ck.actor_checkpoint().expect("actor"), plain);
        let s = Scenario::load(Path::new("../configs/scenarios/obstacles-20.toml")).expect("s");
        let layout = ck.layout(dir, &s).expect("layout of the checkpoint");
        let d = layout.len();
        let mut rows: Vec<f32> = Vec::new();
        for seed in [1, 2] {
            let mut env = Env::new(&s, seed);
            let mut c = PolicyController::load(dir, &s).expect("controller");
            let mut a = vec![Action::default(); s.config.agents];
            for _ in 0..100 {
                let mut raw = vec![0.0f32; d];
                let mut norm = vec![0.0f32; d];
                for o in env.observations().iter().filter(|o| o.active).step_by(3) {
                    layout.write(o, &mut raw);
                    plain.obs_norm.normalize(&raw, &mut norm);
                    rows.extend_from_slice(&norm);
                }
                c.act(env.observations(), &mut a);
                env.step(&a);
            }
        }
        let mut rng = flock::rng::Rng::new(5);
        rows.extend((0..200 * d).map(|_| (rng.normal() * 2.0).clamp(-10.0, 10.0) as f32));
        let b = rows.len() / d;
        let x = Tensor::from_slice(&rows, (b, d), &Device::Cpu).expect("x");
        let want: Vec<Vec<f32>> = ck.net.actor_mean(&x).expect("mu").to_vec2().expect("v");
        let mut scratch = [Vec::new(), Vec::new()];
        let mut differ = 0;
        for (r, w) in want.iter().enumerate() {
            let mut out = [0.0f32; 3];
            plain
                .actor
                .mean(&rows[r * d..(r + 1) * d], &mut scratch, &mut out);
            for k in 0..3 {
                assert!(
                    crate::net::tests::close(out[k], w[k]),
                    "row {r}: {out:?} vs candle {w:?}"
                );
                differ += usize::from(out[k] != w[k]);
            }
        }
        assert!(b > 1500, "{b} rows");
        eprintln!(
            "{b} rows: {differ} of {} outputs differ in some bit from candle's",
            3 * b
        );
    }
}
