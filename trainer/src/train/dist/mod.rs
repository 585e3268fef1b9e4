//! Training beyond one process: rollout workers over Zenoh.
//!
//! `trainer train --workers N --listen ENDPOINT` makes the learner split each
//! update's episodes into N chunks and hand them to whichever `trainer worker
//! --connect ENDPOINT` processes ask; the workers run them with the same code as
//! in-process training ([`super::rollout::run_episodes`]) on the parameters of that
//! update and send the trajectories back; the learner puts them in episode order
//! ([`super::rollout::assemble`]) and runs the PPO update. Episodes are independent
//! (each has its world seed and its own action-sampling stream, and inference gives a
//! row the same bits whatever shares its batch), so the result is bit for bit what
//! in-process training with the same seed gives, whichever worker ran which chunk.
//!
//! Faults ([`learner`]): a worker whose liveliness token disappears (its process or
//! link died) or that sends nothing within `--worker-timeout` has its chunk handed to
//! another; with no live worker for `--worker-timeout`, the learner runs the chunk
//! itself. A worker joining mid-run is welcomed and gets work from the next chunk
//! handed out. A result for another update or parameter version is dropped, never
//! mixed in. Every such event is printed and appended to `workers.log` in `--out`.
//!
//! The messages are in [`proto`]. MADDPG trains in one process only.

pub mod learner;
pub mod proto;
pub mod worker;

use std::collections::{BTreeMap, HashMap};

use anyhow::Context;
use candle_core::{DType, Device, Tensor};
use policy::net::{ActorCritic, NetConfig};
use policy::norm::RunningMeanStd;

use super::rollout::Frozen;

/// The parameter message of `version`: the network, the observation and the value
/// normaliser ([`proto::encode_params`]).
pub fn params_message(
    version: u64,
    net: &ActorCritic,
    obs_norm: &RunningMeanStd,
    value_norm: &RunningMeanStd,
) -> anyhow::Result<Vec<u8>> {
    let mut t: BTreeMap<String, Tensor> = net.tensors()?;
    let dev = &Device::Cpu;
    let d = obs_norm.dim();
    t.insert(
        "obs_norm.mean".into(),
        Tensor::from_slice(&obs_norm.mean, d, dev)?,
    );
    t.insert(
        "obs_norm.var".into(),
        Tensor::from_slice(&obs_norm.var, d, dev)?,
    );
    t.insert(
        "obs_norm.count".into(),
        Tensor::from_slice(&[obs_norm.count], 1, dev)?,
    );
    t.insert(
        "value_norm.mean".into(),
        Tensor::from_slice(&value_norm.mean, 1, dev)?,
    );
    t.insert(
        "value_norm.var".into(),
        Tensor::from_slice(&value_norm.var, 1, dev)?,
    );
    t.insert(
        "value_norm.count".into(),
        Tensor::from_slice(&[value_norm.count], 1, dev)?,
    );
    let st = policy::checkpoint::tensors_to_bytes(&t)?;
    Ok(proto::encode_params(version, &st))
}

/// The frozen policy of a parameter message, for a network of sizes `net`.
pub fn frozen_from_message(
    bytes: &[u8],
    net: NetConfig,
    layout_version: u32,
) -> anyhow::Result<(u64, Frozen)> {
    let (version, st) = proto::decode_params(bytes).context("parameter message")?;
    let tensors: HashMap<String, Tensor> = candle_core::safetensors::load_buffer(st, &Device::Cpu)
        .context("parameter message: safetensors")?;
    let ac = ActorCritic::from_tensors(net, &tensors)
        .map_err(|(n, m)| anyhow::anyhow!("parameter message: tensor {n}: {m}"))?;
    let f64s = |name: &str, len: usize| -> anyhow::Result<Vec<f64>> {
        let t = tensors
            .get(name)
            .with_context(|| format!("parameter message: no tensor {name}"))?;
        if t.dtype() != DType::F64 || t.dims() != [len] {
            anyhow::bail!(
                "parameter message: {name} is {:?} {:?}, expected f64 [{len}]",
                t.dtype(),
                t.dims()
            );
        }
        Ok(t.to_vec1()?)
    };
    let d = net.obs_dim;
    let obs_norm = RunningMeanStd {
        mean: f64s("obs_norm.mean", d)?,
        var: f64s("obs_norm.var", d)?,
        count: f64s("obs_norm.count", 1)?[0],
    };
    let value_norm = RunningMeanStd {
        mean: f64s("value_norm.mean", 1)?,
        var: f64s("value_norm.var", 1)?,
        count: f64s("value_norm.count", 1)?[0],
    };
    Ok((
        version,
        Frozen::of(&ac, &obs_norm, &value_norm, layout_version)?,
    ))
}
