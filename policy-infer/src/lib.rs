//! # policy-infer — a trained policy flown without candle
//!
//! Everything needed to evaluate a checkpoint and nothing of training: the
//! checkpoint reader (JSON metadata + safetensors through the `safetensors` crate,
//! size, checksum, layout version and shapes checked), the actor's forward pass on
//! plain `f32` in a fixed order ([`actor`]: bit-reproducible on every x86-64 CPU),
//! the observation normaliser and [`PolicyController`], which flies a checkpoint
//! through the same [`flock::controllers::Controller`] trait as the rule-based
//! baselines. The `agent` binary (it ships onboard) and the sim-server depend on this
//! crate only; the `policy` crate (candle networks, PPO's pieces, checkpoint writing)
//! builds on it and re-exports it, so `trainer eval`, `trainer report` and the
//! end-of-training evaluation run this same code.
//!
//! | module | owns |
//! |---|---|
//! | [`actor`] | network sizes ([`actor::NetConfig`]), the plain actor and its forward pass, a reproducible `tanh` |
//! | [`norm`] | running mean/variance: observation (and value) normalisation |
//! | [`checkpoint`] | metadata, checked reads of the weights, [`ActorCheckpoint`] |
//! | [`controller`] | [`PolicyController`], `policy:PATH` controllers by name |
//! | [`error`] | [`CheckpointError`] |
//!
//! ```
//! use policy_infer::PolicyController;
//! use flock::scenario::Scenario;
//! let s = Scenario::load(std::path::Path::new("../configs/scenarios/obstacles-5.toml")).unwrap();
//! let mut c = PolicyController::load(std::path::Path::new("../policies/flock-mappo"), &s).unwrap();
//! let env = flock::env::Env::new(&s, 1);
//! let a = c.decide(&env.observations()[0]);
//! assert!(a.velocity_enu.norm() <= 3.0 * 3f64.sqrt());
//! ```

pub mod actor;
pub mod checkpoint;
pub mod controller;
pub mod error;
pub mod norm;

pub use checkpoint::ActorCheckpoint;
pub use controller::PolicyController;
pub use error::CheckpointError;
