//! `sim-server`: runs Starling's flock model and serves it over Zenoh.
//!
//! Each control tick it publishes one [`wire::StateBatchMsg`] per occupied spatial
//! cell, one [`wire::ScanMsg`] per flying drone, the drones' events and the clock;
//! it takes one [`wire::SetpointMsg`] per drone from the agents (one process per
//! drone, found through liveliness tokens), and steps the model.
//!
//! - `--lockstep` (default): after the clock of tick k it waits until every live
//!   agent of a flying drone has answered with a setpoint tagged k (or the agent
//!   timeout hands that drone to the failsafe), then steps. Deterministic: the same
//!   seed reproduces `trainer eval` exactly.
//! - `--realtime [--speed X]`: ticks on the wall clock at the control rate × X and
//!   uses each drone's latest setpoint; setpoints older than the agent timeout hand
//!   the drone to the failsafe.
//!
//! Failsafe: a drone whose agent is silent (no answer within `--agent-timeout-s`,
//! or its liveliness token is gone) holds the position where it went silent; when
//! the agent answers again it takes over. Malformed, wrong-version, non-finite or
//! unsupported setpoints are rejected and counted, never applied.
//!
//! With `--spawn-agents --controller NAME` it starts one `agent` process per drone
//! (the `agent` binary beside its own executable) and stops them at the end; the
//! metrics table / JSON and `--out` files are those of `trainer eval`.

mod agents;
mod sim;

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;

/// Starling simulation server.
#[derive(Debug, Parser, Clone)]
#[command(name = "sim-server", version, about)]
pub struct Args {
    /// Scenario TOML file.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Root seed (episode k uses the same derived seed as `trainer eval`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Override the scenario's drone count.
    #[arg(long)]
    pub agents: Option<usize>,
    /// Swarm name (the second level of every key).
    #[arg(long, default_value = "swarm")]
    pub swarm: String,
    /// Key prefix.
    #[arg(long, default_value = wire::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Lockstep mode (the default): deterministic, as fast as the agents answer.
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Real-time mode: paced by the wall clock.
    #[arg(long)]
    pub realtime: bool,
    /// Real-time speed factor.
    #[arg(long, default_value_t = 1.0, requires = "realtime")]
    pub speed: f64,
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    pub episodes: usize,
    /// Endpoint to listen on (default with --spawn-agents: tcp/127.0.0.1 on a free port).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (a router or another peer).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh session mode: peer, client or router.
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// A zenoh JSON5 configuration file (TLS, access control, ...).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Start one agent process per drone.
    #[arg(long, requires = "controller")]
    pub spawn_agents: bool,
    /// Controller of the spawned agents (reynolds, olfati-saber, vasarhelyi).
    #[arg(long)]
    pub controller: Option<String>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write per-episode CSV, the event log, final positions and plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// An agent silent this long (s) hands its drone to the failsafe.
    #[arg(long, default_value_t = 1.0)]
    pub agent_timeout_s: f64,
    /// How long to wait for every agent before the first episode (s).
    #[arg(long, default_value_t = 30.0)]
    pub wait_agents_s: f64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if !(args.speed.is_finite() && args.speed > 0.0) {
        anyhow::bail!("--speed must be a positive number, got {}", args.speed);
    }
    if !(args.agent_timeout_s.is_finite() && args.agent_timeout_s > 0.0) {
        anyhow::bail!(
            "--agent-timeout-s must be a positive number, got {}",
            args.agent_timeout_s
        );
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(sim::run(args))
}
