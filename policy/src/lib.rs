//! # policy — Starling's learned flocking policy
//!
//! Candle (CPU) networks, the action distribution, checkpoint writing and loading for
//! training. Inference — the checkpoint reader, the plain-number actor, the normaliser
//! and [`PolicyController`], which flies a checkpoint through the same
//! [`flock::controllers::Controller`] trait as the rule-based baselines — is the
//! candle-free `policy_infer` crate, re-exported here (`policy::controller`,
//! `policy::norm`), so every evaluation runs the agent's code. Training (PPO/MAPPO)
//! lives in the `trainer` binary; this crate has no I/O besides reading and writing
//! checkpoint files.
//!
//! | module | owns |
//! |---|---|
//! | [`act`] | the training networks' tanh: vectorised, the same bits on every CPU |
//! | [`net`] | parameter-shared actor, deep-set centralised critic (candle); the plain-number actor re-exported |
//! | [`gaussian`] | diagonal Gaussian log-density, entropy, sampling |
//! | [`norm`] | running mean/variance: observation and value normalisation (`policy_infer::norm`) |
//! | [`init`] | orthogonal initialisation from a seeded RNG |
//! | [`optim`] | Adam with saveable state, global-norm gradient clipping |
//! | [`plain`] | the rollout's actor and critic on plain numbers: each row's bits independent of its batch and of the CPU |
//! | [`checkpoint`] | safetensors + JSON metadata, atomic writes, checked loads |
//! | [`controller`] | [`PolicyController`] (`policy_infer::controller`) |
//!
//! Threading: candle's CPU matmul uses rayon with `RAYON_NUM_THREADS` threads;
//! small tensors pay heavily for that pool, so the trainer sets it to 1 and runs
//! its environments on its own pool, and [`PolicyController`] avoids candle
//! altogether.
//!
//! ```
//! use policy::net::{ActorCritic, NetConfig};
//! let net = ActorCritic::new(NetConfig::new(10), 7).unwrap();
//! let mut mu = [0.0f32; 3];
//! let mut scratch = [Vec::new(), Vec::new()];
//! net.actor_weights().unwrap().mean(&[0.0; 10], &mut scratch, &mut mu);
//! assert!(mu.iter().all(|x| x.abs() < 1e-6)); // zero biases: zero mean at zero input
//! ```

pub mod act;
pub mod checkpoint;
pub mod error;
pub mod gaussian;
pub mod init;
pub mod net;
pub mod optim;
pub mod plain;

pub use policy_infer::{controller, norm};

pub use checkpoint::Checkpoint;
pub use controller::PolicyController;
pub use error::PolicyError;
