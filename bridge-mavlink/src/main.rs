//! `bridge-mavlink`: Zenoh ⇄ MAVLink bridge for Starling drones (PX4 OFFBOARD, ArduPilot
//! GUIDED).
//!
//! ```text
//! bridge-mavlink --uav I --mavlink URL [--swarm NAME] [--prefix P] [--autopilot px4|ardupilot]
//!     [--takeoff-alt M] [--signing-key FILE] [--zenoh-config FILE | --connect EP ... | --listen EP ...]
//!     [--arm] [--origin-enu X,Y,Z] [--cell-side M] [--agent-hold-s S] [--agent-land-s S]
//!     [--rate-hz HZ] [--max-speed-m-s V] [--system-id N] [--link-timeout-s S]
//!     [--record FILE.tlog | FILE.mcap]
//! bridge-mavlink --vehicles FILE [same options as defaults for every vehicle]
//! bridge-mavlink command arm|takeoff|start|hold|land --swarm NAME [--uav I] [--connect EP]
//! bridge-mavlink bench [--duration-s S] [--state-hz HZ] [--rate-hz HZ]
//! ```
//!
//! URL as rust-mavlink takes it: `udpin:127.0.0.1:14540` (PX4 SITL instance 0's offboard
//! link), `udpout:HOST:PORT`, `tcpout:HOST:PORT`, `serial:/dev/ttyACM0:921600`. Runs until
//! SIGINT/SIGTERM or the sim-server's shutdown clock, then prints one summary line per vehicle
//! on stdout. Log lines go to stderr. See the library docs for the behaviour.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, bail, Context};
use bridge_mavlink::bridge::{Bridge, Stop};
use bridge_mavlink::command::{self, Delivery};
use bridge_mavlink::config::{self, BridgeConfig};
use bridge_mavlink::handshake::Autopilot;
use clap::{Args, Parser, Subcommand};
use wire::{CommandMsg, Keys, SessionOptions};

#[derive(Debug, Parser)]
#[command(
    name = "bridge-mavlink",
    version,
    about,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    sub: Option<Sub>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Sub {
    /// Publish one operator command (arm, takeoff, start, hold, land) and exit.
    Command(CommandArgs),
    /// Measure the setpoint stream rate and the state latency against a fake autopilot.
    Bench(bridge_mavlink::bench::BenchArgs),
}

/// Zenoh session options shared by every mode.
#[derive(Debug, Args, Clone)]
struct ZenohArgs {
    /// Swarm name.
    #[arg(long, default_value = "swarm")]
    swarm: String,
    /// Key prefix.
    #[arg(long, default_value = wire::DEFAULT_PREFIX)]
    prefix: String,
    /// Endpoint to connect to (a router, the sim-server, …).
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoint to listen on (none by default).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh session mode: peer, client or router.
    #[arg(long, default_value = "peer")]
    mode: String,
    /// A zenoh JSON5 configuration file.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    fn keys(&self) -> anyhow::Result<Keys> {
        Keys::new(&self.prefix, &self.swarm).map_err(|e| anyhow!("--prefix/--swarm: {e}"))
    }

    fn options(&self) -> anyhow::Result<SessionOptions> {
        Ok(SessionOptions {
            mode: self.mode.parse().map_err(|e| anyhow!("--mode: {e}"))?,
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            config_file: self.zenoh_config.clone(),
        })
    }
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Drone id on the Zenoh side.
    #[arg(long)]
    uav: Option<u32>,
    /// MAVLink address, e.g. udpin:127.0.0.1:14540.
    #[arg(long)]
    mavlink: Option<String>,
    /// Several vehicles from a TOML file (one [[vehicle]] table each).
    #[arg(long, conflicts_with_all = ["uav", "mavlink"])]
    vehicles: Option<PathBuf>,
    /// px4 or ardupilot.
    #[arg(long, default_value = "px4")]
    autopilot: String,
    /// Take-off altitude, world ENU z, m.
    #[arg(long, default_value_t = 5.0)]
    takeoff_alt: f64,
    /// 32-byte MAVLink 2 signing key file.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Arm, switch mode, take off and start as soon as the link is up (SITL / HIL).
    #[arg(long)]
    arm: bool,
    /// World ENU position of the vehicle's local NED origin, m: X,Y,Z.
    #[arg(long, default_value = "0,0,0", allow_hyphen_values = true)]
    origin_enu: String,
    /// Side of the state cells, m (default: the mission's d_com_m).
    #[arg(long)]
    cell_side: Option<f64>,
    /// Agent silence before a position hold (where the silence began), s.
    #[arg(long, default_value_t = 0.5)]
    agent_hold_s: f64,
    /// Agent silence before landing, s.
    #[arg(long, default_value_t = 5.0)]
    agent_land_s: f64,
    /// Setpoint stream rate, Hz.
    #[arg(long, default_value_t = 30.0)]
    rate_hz: f64,
    /// Setpoints faster than this are rejected, m/s.
    #[arg(long, default_value_t = 15.0)]
    max_speed_m_s: f64,
    /// The bridge's MAVLink system id.
    #[arg(long, default_value_t = config::DEFAULT_SYSTEM_ID)]
    system_id: u8,
    /// No autopilot heartbeat for this long = link lost, s.
    #[arg(long, default_value_t = 3.0)]
    link_timeout_s: f64,
    /// Record the link's raw MAVLink traffic, both directions, in this telemetry log
    /// (FILE.tlog, as MAVProxy writes it), or give FILE.mcap: the vehicle's states,
    /// setpoints and log in Foxglove's schemas, and FILE.tlog beside it (with --vehicles:
    /// each vehicle's `record` key).
    #[arg(long, conflicts_with = "vehicles")]
    record: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(Debug, Args)]
struct CommandArgs {
    /// arm, takeoff, start, hold or land.
    #[arg(value_parser = command::parse_kind)]
    kind: wire::CommandKindMsg,
    /// The drone addressed (default: the whole swarm).
    #[arg(long)]
    uav: Option<u32>,
    /// How long to wait for a subscriber before publishing anyway, s.
    #[arg(long, default_value_t = 3.0)]
    wait_s: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn parse_origin(s: &str) -> anyhow::Result<[f64; 3]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("--origin-enu {s:?}: {e}; expected X,Y,Z in metres"))?;
    <[f64; 3]>::try_from(v.as_slice())
        .map_err(|_| anyhow!("--origin-enu {s:?}: expected three numbers X,Y,Z"))
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the tokio runtime")
}

fn run(a: RunArgs) -> anyhow::Result<()> {
    let keys = a.zenoh.keys()?;
    let defaults = BridgeConfig {
        uav: a.uav.unwrap_or(0),
        mavlink: a.mavlink.clone().unwrap_or_default(),
        autopilot: a
            .autopilot
            .parse::<Autopilot>()
            .map_err(|e| anyhow!("--autopilot: {e}"))?,
        takeoff_alt_m: a.takeoff_alt,
        signing_key: a.signing_key.clone(),
        arm: a.arm,
        origin_enu_m: parse_origin(&a.origin_enu)?,
        cell_side_m: a.cell_side,
        agent_hold_s: a.agent_hold_s,
        agent_land_s: a.agent_land_s,
        rate_hz: a.rate_hz,
        max_speed_m_s: a.max_speed_m_s,
        system_id: a.system_id,
        link_timeout_s: a.link_timeout_s,
        record: a.record.clone(),
    };
    let configs = match &a.vehicles {
        Some(path) => config::load_vehicles(path, &defaults)?,
        None => {
            if a.uav.is_none() || a.mavlink.is_none() {
                bail!("give --uav and --mavlink (or --vehicles FILE)");
            }
            defaults.validate("command line")?;
            vec![defaults]
        }
    };
    for c in &configs {
        if let Some(k) = &c.signing_key {
            config::load_signing_key(k)?;
        }
    }
    let rt = runtime()?;
    let opts = a.zenoh.options()?;
    let session = rt
        .block_on(opts.open())
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
    let stop = Arc::new(Stop::default());
    let mut bridges = Vec::new();
    for c in configs {
        let uav = c.uav;
        bridges.push(
            Bridge::start(c, keys.clone(), session.clone(), Arc::clone(&stop))
                .with_context(|| format!("starting the bridge of uav {uav}"))?,
        );
    }
    let st = Arc::clone(&stop);
    rt.block_on(async move {
        #[cfg(unix)]
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .context("installing the SIGTERM handler")?;
        #[cfg(unix)]
        let terminated = term.recv();
        #[cfg(not(unix))]
        let terminated = std::future::pending::<Option<()>>();
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = terminated => {}
            _ = st.notify.notified() => {}
        }
        anyhow::Ok(())
    })?;
    stop.set();
    let mut lines = Vec::new();
    for b in bridges {
        lines.push(b.summary());
        b.join(Duration::from_millis(500));
    }
    for l in lines {
        println!("{l}");
    }
    let _ = rt.block_on(async { session.close().await });
    Ok(())
}

fn send_command(a: CommandArgs) -> anyhow::Result<()> {
    let keys = a.zenoh.keys()?;
    if !(a.wait_s.is_finite() && a.wait_s >= 0.0) {
        bail!("--wait-s must be ≥ 0");
    }
    let rt = runtime()?;
    let session = rt
        .block_on(a.zenoh.options()?.open())
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
    let msg = CommandMsg {
        target: a.uav,
        command: a.kind,
    };
    let d = command::publish(&session, &keys, &msg, Duration::from_secs_f64(a.wait_s))?;
    let _ = rt.block_on(async { session.close().await });
    match d {
        Delivery::Matched => {
            eprintln!(
                "bridge-mavlink: published {:?} for {:?} on {}",
                msg.command,
                msg.target,
                keys.command()
            );
            Ok(())
        }
        Delivery::Unmatched => bail!(
            "published {:?} on {}, but no bridge or sim-server was subscribed within {} s",
            msg.command,
            keys.command(),
            a.wait_s
        ),
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let r = match cli.sub {
        Some(Sub::Command(a)) => send_command(a),
        Some(Sub::Bench(a)) => bridge_mavlink::bench::run(a),
        None => run(cli.run),
    };
    r.map_err(|e| anyhow!("bridge-mavlink: {e:#}"))
}
