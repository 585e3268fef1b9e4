//! # flock — Starling's simulation model
//!
//! Pure model code (no I/O besides config loading, no threads, no wall clock):
//! airframe dynamics, cascaded control, world generation, sensing, observation,
//! reward, events and metrics, and rule-based flocking controllers.
//!
//! | module | owns |
//! |---|---|
//! | [`airframe`] | airframe parameters and presets (`sih-quadx`, `cf2x`) |
//! | [`dynamics`] | Newton–Euler rigid body with rotors, motor lag, drag, ground |
//! | [`control`] | cascaded velocity → geometric attitude → mixer controller |
//! | [`scenario`] | strict scenario configs |
//! | [`world`] | obstacles, corridor, goal, start positions (seeded) |
//! | [`grid`] | spatial grids for neighbour and obstacle queries |
//! | [`obs`] | the observation and its versioned flat layout |
//! | [`neighbours`] | who a drone hears: the K nearest within d_com through the communication model (env and agent) |
//! | [`reward`] | reward terms |
//! | [`metrics`] | events, per-episode metrics, summaries |
//! | [`env`] | one episode: physics, sensing, events, reward |
//! | [`controllers`] | the controller trait and rule-based flocking |
//! | [`realism`] | wind, state-estimate and scan noise, airframe variation, domain randomization |
//! | [`rng`] | seeded random streams |

pub mod airframe;
pub mod control;
pub mod controllers;
pub mod dynamics;
pub mod env;
pub mod episode;
pub mod error;
pub mod grid;
pub mod metrics;
pub mod neighbours;
pub mod obs;
pub mod realism;
pub mod reward;
pub mod rng;
pub mod scenario;
pub mod world;

pub use error::ConfigError;
