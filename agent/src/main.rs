//! `agent`: one drone's decision loop, the same binary in simulation and onboard.
//!
//! ```text
//! agent --id I [--swarm NAME] --controller NAME [--connect ENDPOINT | --zenoh-config FILE]
//! ```
//!
//! It gets the mission (scenario and episode seed) from the sim-server's
//! queryable and mission key and subscribes to the clock and its own view
//! ([`wire::ViewMsg`]: the states of the 3 × 3 cells around its own and its scan, one
//! message per tick from a server that simulates the vehicles). Until a view comes
//! (and for vehicles whose states come from bridges, always) it listens to its scan
//! and the state cells its d_com disc touches (3 × 3 cells of side d_com around its
//! own cell, moved when it changes cell; all cells until it has found itself); the
//! first view of an episode stops the cell subscriptions. It builds its
//! observation with the model crate (`observe`: `flock::neighbours` and `flock::obs`,
//! the same communication model — range, K nearest, seeded packet loss, delay — as the
//! in-process environment), decides with its controller and publishes its setpoint
//! tagged with the tick. A `policy:PATH` controller runs `policy_infer` (no candle, no
//! training code in this binary).
//! In a lockstep mission it decides on the states of exactly the clock's tick; in a
//! real-time mission on the newest state heard of each drone (from the sim-server's
//! batches or from bridges' batches of one, see `bridge-mavlink`), dropping those older
//! than `--stale-s`.
//!
//! A tick is decided and its setpoint put in the clock's Zenoh callback (no hop to
//! another thread); declaring subscriptions, which may not be done there, is the
//! control thread's. Cell subscriptions move before the setpoint of the tick is
//! published (the control thread puts it after the move): declarations
//! and data travel in order on the link to the server, which publishes the next
//! tick only after that setpoint, so in lockstep no sample is missed. On every new
//! mission it answers `READY` ([`wire::READY_TICK`]) once its subscriptions are in
//! place. It exits on the shutdown clock and prints its decision latency.

mod decide;
mod observe;

use std::path::PathBuf;

use anyhow::{anyhow, Context};
use clap::Parser;

/// A Starling drone agent.
#[derive(Debug, Parser, Clone)]
#[command(name = "agent", version, about)]
pub struct Args {
    /// Drone id (0-based).
    #[arg(long)]
    pub id: u32,
    /// Swarm name.
    #[arg(long, default_value = "swarm")]
    pub swarm: String,
    /// Key prefix.
    #[arg(long, default_value = wire::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Controller: reynolds | olfati-saber | vasarhelyi | policy:PATH (a trained checkpoint).
    #[arg(long)]
    pub controller: String,
    /// Endpoint to connect to (the sim-server, a router, or the bridge's peer).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on (none by default).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh session mode: peer, client or router.
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// A zenoh JSON5 configuration file.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Real-time missions: states and scans older than this (s) are dropped (a
    /// neighbour heard no more is forgotten; the drone itself unheard → no decision).
    #[arg(long, default_value_t = 0.5)]
    pub stale_s: f64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if !policy_infer::controller::is_known(&args.controller) {
        anyhow::bail!(
            "unknown controller `{}`: expected one of {} or policy:PATH",
            args.controller,
            flock::controllers::NAMES.join(", ")
        );
    }
    if !(args.stale_s.is_finite() && args.stale_s > 0.0) {
        anyhow::bail!("--stale-s must be a positive number, got {}", args.stale_s);
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(decide::run(args))
        .map_err(|e| anyhow!("agent: {e:#}"))
}
