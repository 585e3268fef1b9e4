//! `sim-server`: runs Starling's flock model and serves it over Zenoh.
//!
//! Each control tick it publishes one [`wire::StateBatchMsg`] per occupied spatial
//! cell, one [`wire::ViewMsg`] per flying drone (the states of the 3 × 3 cells around
//! its own and its scan: what its agent decides on), the drones' events and the clock;
//! it takes one [`wire::SetpointMsg`] per drone from the agents (one process per
//! drone, found through liveliness tokens), and steps the model.
//!
//! - `--lockstep` (default): after the clock of tick k it waits until every live
//!   agent of a flying drone has answered with a setpoint tagged k (or the agent
//!   timeout hands that drone to the failsafe), then steps. Deterministic: the same
//!   seed reproduces `trainer eval` exactly. `--max-speed X` caps it at X times real
//!   time (same trajectory, slower wall clock).
//! - `--realtime [--speed X]`: ticks on the wall clock at the control rate × X and
//!   uses each drone's latest setpoint; setpoints older than the agent timeout hand
//!   the drone to the failsafe.
//!
//! Failsafe: a drone whose agent is silent (no answer within `--agent-timeout-s`,
//! or its liveliness token is gone) holds the position where it went silent; when
//! the agent answers again it takes over. Malformed, wrong-version, non-finite or
//! unsupported setpoints are rejected and counted, never applied.
//!
//! - `--mavlink-base-port P`: drone i is a simulated PX4-style MAVLink 2 vehicle
//!   (system id i + 1) that sends to udp 127.0.0.1:(P + i) like PX4 SITL instance i, so a
//!   `bridge-mavlink` (or MAVSDK, pymavlink) listening there flies it; real time at the
//!   control rate; an episode starts once every vehicle is armed in OFFBOARD (see the
//!   `vehicle` module). Cell state batches are then published by the bridges, not here
//!   (so each drone gets its [`wire::ScanMsg`], not a view), and Zenoh setpoints are not
//!   used. Agents and bridges then talk to each other through
//!   this process: run it with `--mode router` and start agents and bridges with
//!   `--mode client` (with the default peer mode, gossip off, they only reach this
//!   process, not each other; checked with zenoh 1.10).
//!
//! - `--vehicles external`: the world without dynamics, for vehicles flown by real
//!   autopilots (PX4 / ArduPilot SITL, real drones) through `bridge-mavlink`: drone states
//!   come from the bridges, the server serves the mission, clock and scans, measures the
//!   flight and writes the same outputs (see the `external` module).
//! - `--vehicles sitl --mavlink-base-port P --spawn-enu X,Y,Z ...`: only simulated
//!   PX4-style vehicles standing on the ground, no world and no Zenoh — the stand-in for
//!   PX4 SITL instances in tests (see `vehicle::sitl`).
//!
//! With `--spawn-agents --controller NAME` it starts one `agent` process per drone
//! (the `agent` binary beside its own executable) and stops them at the end; the
//! metrics table / JSON and `--out` files are those of `trainer eval`.

mod agents;
mod external;
mod sim;
mod vehicle;

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;

/// Where the drones' dynamics come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Vehicles {
    /// Starling's model flies them (in-process physics; with `--mavlink-base-port` as
    /// PX4-style MAVLink vehicles).
    Model,
    /// Real autopilots fly them through `bridge-mavlink`: the world without dynamics.
    External,
    /// Only simulated PX4-style vehicles on the ground (the PX4 SITL stand-in): no world,
    /// no Zenoh.
    Sitl,
}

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
    /// Lockstep: never run faster than X times real time (a real-time-factor cap, like
    /// Gazebo's `real_time_factor`); without it, as fast as the agents answer. The
    /// trajectory is the same either way.
    #[arg(long, value_name = "X", conflicts_with_all = ["realtime", "mavlink_base_port"])]
    pub max_speed: Option<f64>,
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
    /// Insert zenoh access control for this run's agents into the session's
    /// configuration (with `--zenoh-config` setting up mutual TLS): the agent of drone i,
    /// whose certificate's common name is `agent-<i>`, may put only on its own setpoint
    /// key; everything not allowed is denied (`wire::lockdown`). Agents only: not with
    /// MAVLink bridges (`--mavlink-base-port`, `--vehicles external`).
    #[arg(long, requires = "zenoh_config")]
    pub zenoh_acl: bool,
    /// Start one agent process per drone.
    #[arg(long, requires = "controller")]
    pub spawn_agents: bool,
    /// With `--spawn-agents`: agent i's zenoh configuration file, `{id}` replaced by i
    /// (e.g. `certs/agent-{id}.json5`, with that agent's TLS certificate and key).
    #[arg(long, value_name = "TEMPLATE", requires = "spawn_agents")]
    pub agent_zenoh_config: Option<String>,
    /// Controller of the spawned agents (reynolds, olfati-saber, vasarhelyi, or
    /// policy:PATH, a trained checkpoint each agent loads).
    #[arg(long)]
    pub controller: Option<String>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write per-episode CSV, the event log, final positions and plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Record every episode, every tick, into this MCAP file (Foxglove's schemas;
    /// `trainer replay` recomputes the metrics from it): every mode with a world (not
    /// `--vehicles sitl`).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Serve the recording's channels live over the Foxglove WebSocket protocol on
    /// `[ADDR:]PORT` (a bare port: 127.0.0.1 only), e.g. `--foxglove 8765`, then open
    /// ws://127.0.0.1:8765 in Foxglove. Same runs as `--record`.
    #[arg(long, value_name = "[ADDR:]PORT")]
    pub foxglove: Option<String>,
    /// With `--record`: the scene and transforms every this many ticks (and at each
    /// episode's start and end); the exact inputs are recorded every tick.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: u64,
    /// With `--record`: the chunks' compression, `lz4` or `none` (twice the file, for
    /// about a third less of the recording's CPU time).
    #[arg(long, default_value_t = record::ChunkCompression::Lz4)]
    pub record_compression: record::ChunkCompression,
    /// An agent silent this long (s) hands its drone to the failsafe.
    #[arg(long, default_value_t = 1.0)]
    pub agent_timeout_s: f64,
    /// How long to wait for every agent before the first episode (s); in MAVLink mode,
    /// for every vehicle to be armed in OFFBOARD before each episode (the others then
    /// start in failsafe hold).
    #[arg(long, default_value_t = 30.0)]
    pub wait_agents_s: f64,
    /// MAVLink mode: drone i is a PX4-style vehicle (system id i + 1) sending to udp
    /// 127.0.0.1:(P + i). Real time at the control rate.
    #[arg(long, value_name = "P", conflicts_with_all = ["lockstep", "spawn_agents"])]
    pub mavlink_base_port: Option<u16>,
    /// MAVLink mode: default rate of a streamed message, NAME=HZ (0 = off; capped by the
    /// control rate), e.g. `ODOMETRY=50`; repeatable. Names: ATTITUDE, ATTITUDE_QUATERNION,
    /// GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ODOMETRY, SYS_STATUS, EXTENDED_SYS_STATE,
    /// HOME_POSITION.
    #[arg(long, value_name = "NAME=HZ", requires = "mavlink_base_port")]
    pub mavlink_rate: Vec<String>,
    /// MAVLink mode: a 32-byte MAVLink 2 signing key; every frame sent is signed and only
    /// correctly signed frames are accepted.
    #[arg(long, value_name = "FILE", requires = "mavlink_base_port")]
    pub mavlink_signing_key: Option<PathBuf>,
    /// MAVLink mode: offboard-loss timeout (s), PX4's COM_OF_LOSS_T.
    #[arg(long, default_value_t = 1.0)]
    pub offboard_loss_s: f64,
    /// MAVLink mode: after an offboard loss, hold this long (s) before landing.
    #[arg(long, default_value_t = 5.0)]
    pub offboard_loss_land_s: f64,
    /// MAVLink mode: disarm a vehicle armed but not flying for this long (s); 0 = never.
    #[arg(long, default_value_t = 10.0)]
    pub auto_disarm_s: f64,
    /// Where the drones' dynamics come from: `model` (default), `external` (real
    /// autopilots through bridges) or `sitl` (the PX4 SITL stand-in).
    #[arg(long, value_enum, default_value = "model")]
    pub vehicles: Vehicles,
    /// `--vehicles external`: how long to wait for every vehicle to be at its start pose
    /// before each episode (s); the others then sit the episode out.
    #[arg(long, default_value_t = 240.0)]
    pub ready_timeout_s: f64,
    /// `--vehicles sitl`: vehicle i's spawn point on the ground, swarm ENU frame, m
    /// (its local NED origin, as PX4's home); one per vehicle, in order.
    #[arg(long, value_name = "X,Y,Z")]
    pub spawn_enu: Vec<String>,
    /// `--vehicles sitl`: write the vehicles' true states (swarm frame) to this CSV.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// `--vehicles sitl`: stop after this long (s); default: run until stopped.
    #[arg(long)]
    pub duration_s: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if !(args.speed.is_finite() && args.speed > 0.0) {
        anyhow::bail!("--speed must be a positive number, got {}", args.speed);
    }
    if let Some(x) = args.max_speed {
        if !(x.is_finite() && x > 0.0) {
            anyhow::bail!("--max-speed must be a positive number, got {x}");
        }
    }
    if !(args.agent_timeout_s.is_finite() && args.agent_timeout_s > 0.0) {
        anyhow::bail!(
            "--agent-timeout-s must be a positive number, got {}",
            args.agent_timeout_s
        );
    }
    if args.mavlink_base_port.is_some() {
        if args.speed != 1.0 {
            anyhow::bail!("--mavlink-base-port runs in real time: --speed must be 1");
        }
        for (name, v) in [
            ("--offboard-loss-s", args.offboard_loss_s),
            ("--offboard-loss-land-s", args.offboard_loss_land_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                anyhow::bail!("{name} must be a positive number, got {v}");
            }
        }
        if !(args.auto_disarm_s.is_finite() && args.auto_disarm_s >= 0.0) {
            anyhow::bail!(
                "--auto-disarm-s must be ≥ 0 (0 = never), got {}",
                args.auto_disarm_s
            );
        }
        if !(args.wait_agents_s.is_finite() && args.wait_agents_s >= 0.0) {
            anyhow::bail!("--wait-agents-s must be ≥ 0, got {}", args.wait_agents_s);
        }
    }
    if (args.record.is_some() || args.foxglove.is_some()) && args.vehicles == Vehicles::Sitl {
        anyhow::bail!(
            "--record and --foxglove show the world, and --vehicles sitl has none (only \
             PX4-style vehicles on the ground): record the world server \
             (sim-server --vehicles external --record) and the MAVLink traffic \
             (bridge-mavlink --record FILE.tlog)"
        );
    }
    if let Some(f) = &args.foxglove {
        record::live::parse_addr(f)?;
    }
    if args.zenoh_acl && (args.mavlink_base_port.is_some() || args.vehicles != Vehicles::Model) {
        anyhow::bail!(
            "--zenoh-acl gives access to agents only: MAVLink bridges (--mavlink-base-port, \
             --vehicles external) would be denied; write their rules into --zenoh-config"
        );
    }
    if let Some(t) = &args.agent_zenoh_config {
        if !t.contains("{id}") {
            anyhow::bail!(
                "--agent-zenoh-config {t}: the template must contain {{id}} (each agent has its \
                 own file, e.g. certs/agent-{{id}}.json5)"
            );
        }
    }
    match args.vehicles {
        Vehicles::Model => {}
        Vehicles::External => {
            if args.mavlink_base_port.is_some() || args.spawn_agents || args.lockstep {
                anyhow::bail!(
                    "--vehicles external flies real autopilots in real time: no --mavlink-base-port, \
                     --spawn-agents or --lockstep"
                );
            }
            if !(args.ready_timeout_s.is_finite() && args.ready_timeout_s >= 0.0) {
                anyhow::bail!(
                    "--ready-timeout-s must be ≥ 0, got {}",
                    args.ready_timeout_s
                );
            }
        }
        Vehicles::Sitl => {
            if args.mavlink_base_port.is_none() {
                anyhow::bail!("--vehicles sitl needs --mavlink-base-port P");
            }
            if let Some(d) = args.duration_s {
                if !(d.is_finite() && d > 0.0) {
                    anyhow::bail!("--duration-s must be a positive number, got {d}");
                }
            }
            return run_sitl(&args);
        }
    }
    if args.vehicles != Vehicles::Sitl
        && (!args.spawn_enu.is_empty() || args.truth.is_some() || args.duration_s.is_some())
    {
        anyhow::bail!("--spawn-enu, --truth and --duration-s belong to --vehicles sitl");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(sim::run(args))
}

/// `--vehicles sitl`: the vehicles until Ctrl-C, SIGTERM or `--duration-s`.
fn run_sitl(args: &Args) -> anyhow::Result<()> {
    let mut scenario =
        flock::scenario::Scenario::load(&args.scenario).map_err(anyhow::Error::new)?;
    if let Some(n) = args.agents {
        scenario = scenario
            .with_agents(n)
            .map_err(|e| anyhow::anyhow!("--agents {n}: {e}"))?;
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let s2 = std::sync::Arc::clone(&stop);
    rt.spawn(async move {
        let term = async {
            #[cfg(unix)]
            {
                if let Ok(mut t) =
                    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                {
                    t.recv().await;
                }
            }
            #[cfg(not(unix))]
            std::future::pending::<()>().await;
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {},
            _ = term => {},
        }
        s2.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    vehicle::sitl::run(args, &scenario, stop)
}
