//! The episode loop of MAVLink mode (`--mavlink-base-port P`), in real time at the
//! scenario's control rate.
//!
//! Per episode:
//! 1. A new [`Env`]; the mission is published (key + queryable, `lockstep = false`).
//!    Every vehicle is reset: disarmed, AUTO.LOITER, standing frozen at its start pose
//!    (the model has no ground phase: that pose is already in the air, ~6 m up, but the
//!    vehicle reports ON_GROUND). Heartbeats and telemetry flow; no physics.
//! 2. The episode starts when every vehicle is armed in OFFBOARD, or after
//!    `--wait-agents-s`: the vehicles not ready then are handed to the failsafe (armed,
//!    holding in AUTO.LOITER, landing after `--offboard-loss-land-s`; a Failsafe event).
//! 3. Each tick: scans and the clock go out on Zenoh (no cell state batches: the bridges
//!    publish the MAVLink drones' states, and Zenoh setpoints are not used); each
//!    vehicle's update gives its messages and what the model flies (its offboard setpoint,
//!    a hold, a landing); the model steps. A landing drone that touches down leaves the
//!    episode as [`flock::env::Status::Landed`]; arrived or crashed drones leave it as in
//!    the model; either way the vehicle reports landed and disarmed. Offboard losses are
//!    Failsafe events.
//! 4. At the end the next episode starts from step 1 (vehicles reset to the new start
//!    poses, disarmed). Results are reported as in the other modes.

use std::collections::BTreeMap;
use std::net::{Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use flock::env::{DroneCommand, Env, Status};
use flock::episode::{EpisodeResult, Trajectory};
use flock::metrics::{Event, EventKind};
use flock::rng::episode_seed;
use flock::scenario::Scenario;
use nalgebra::Vector3;
use wire::{ClockPhase, Keys};

use super::link::{self, Link};
use super::px4::{self, Control, DroneView, Phase, Px4Vehicle, VehicleConfig};
use crate::sim::{
    publish_events, publish_mission, publish_shutdown, runtime_event, RunOutcome, Shared,
    TickPublishers,
};
use crate::Args;

/// Height (m) above the model's ground-collision height (the collision radius) at which
/// a landing drone counts as touched down.
pub const TOUCHDOWN_MARGIN_M: f64 = 0.1;

/// The vehicle settings from the command line.
pub fn vehicle_config(args: &Args, scenario: &Scenario) -> anyhow::Result<VehicleConfig> {
    let touchdown = scenario.airframe.collision_radius_m() + TOUCHDOWN_MARGIN_M;
    let mut cfg = VehicleConfig::px4_defaults(touchdown, scenario.config.v_max_m_s);
    cfg.offboard_loss_s = args.offboard_loss_s;
    cfg.offboard_loss_land_s = args.offboard_loss_land_s;
    cfg.auto_disarm_s = args.auto_disarm_s;
    for spec in &args.mavlink_rate {
        let (name, hz) = spec
            .split_once('=')
            .ok_or_else(|| anyhow!("--mavlink-rate {spec}: expected NAME=HZ"))?;
        let id = px4::stream_id(name.trim()).ok_or_else(|| {
            let names: Vec<&str> = px4::STREAMS.iter().map(|s| s.0).collect();
            anyhow!(
                "--mavlink-rate {spec}: unknown message {name} (one of {})",
                names.join(", ")
            )
        })?;
        let hz: f64 = hz
            .trim()
            .parse()
            .map_err(|e| anyhow!("--mavlink-rate {spec}: {e}"))?;
        if !(hz.is_finite() && hz >= 0.0) {
            anyhow::bail!("--mavlink-rate {spec}: the rate must be ≥ 0 Hz (0 = off)");
        }
        cfg.rates_hz.insert(id, hz);
    }
    Ok(cfg)
}

/// The vehicles of a run and their receive threads (stopped on drop).
pub(crate) struct Fleet {
    /// udp 127.0.0.1:(base + i) is where vehicle i sends.
    pub(crate) base: u16,
    links: Vec<Arc<Link>>,
    vehicles: Vec<Arc<Mutex<Px4Vehicle>>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Fleet {
    /// Drone i as MAVLink system i + 1 sending to udp 127.0.0.1:(base + i), each with its
    /// receive thread (time in seconds since `epoch`).
    /// The vehicles of `--mavlink-base-port`, `--mavlink-signing-key` and the vehicle
    /// options, one per drone of `scenario`.
    pub(crate) fn from_args(
        args: &Args,
        scenario: &Scenario,
        epoch: Instant,
    ) -> anyhow::Result<Fleet> {
        let base = args
            .mavlink_base_port
            .context("MAVLink vehicles need --mavlink-base-port")?;
        let key = args
            .mavlink_signing_key
            .as_deref()
            .map(link::read_signing_key)
            .transpose()?;
        let cfg = vehicle_config(args, scenario)?;
        Fleet::open(scenario.config.agents, base, key, &cfg, epoch)
    }

    pub(crate) fn open(
        n: usize,
        base: u16,
        key: Option<[u8; 32]>,
        cfg: &VehicleConfig,
        epoch: Instant,
    ) -> anyhow::Result<Fleet> {
        if n > 254 {
            anyhow::bail!("MAVLink mode: at most 254 drones (system ids 1..=254), got {n}");
        }
        let mut fleet = Fleet {
            base,
            links: Vec::with_capacity(n),
            vehicles: Vec::with_capacity(n),
            stop: Arc::new(AtomicBool::new(false)),
            threads: Vec::with_capacity(n),
        };
        for i in 0..n {
            let sysid = (i + 1) as u8;
            let port = u16::try_from(usize::from(base) + i)
                .map_err(|_| anyhow!("--mavlink-base-port {base} + drone {i} exceeds 65535"))?;
            let target = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
            let l = Arc::new(
                Link::bind(sysid, target, key)
                    .with_context(|| format!("binding the UDP socket of vehicle {i}"))?,
            );
            let v = Arc::new(Mutex::new(Px4Vehicle::new(sysid, cfg.clone(), 0.0)));
            let t = link::spawn_receiver(
                Arc::clone(&l),
                Arc::clone(&v),
                epoch,
                Arc::clone(&fleet.stop),
            )
            .context("starting a MAVLink receive thread")?;
            eprintln!(
                "sim-server: drone {i} is MAVLink system {sysid} on udp {} -> {target}",
                l.local_addr().context("socket address")?
            );
            fleet.links.push(l);
            fleet.vehicles.push(v);
            fleet.threads.push(t);
        }
        Ok(fleet)
    }

    pub(crate) fn vehicle(&self, i: usize) -> MutexGuard<'_, Px4Vehicle> {
        self.vehicles[i].lock().unwrap_or_else(|e| e.into_inner())
    }

    pub(crate) fn send(&self, i: usize, msgs: &[mav::mavlink::dialects::common::MavMessage]) {
        self.links[i].send(msgs);
    }

    /// Frames dropped by the links (undecodable, unsigned or wrongly signed).
    pub(crate) fn dropped_frames(&self) -> u64 {
        self.links
            .iter()
            .map(|l| l.dropped.load(Ordering::Relaxed))
            .sum()
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn view_of(env: &Env, i: usize) -> DroneView {
    let s = &env.states()[i];
    DroneView {
        position_enu: s.position_enu,
        velocity_enu: s.velocity_enu,
        attitude_enu_flu: s.attitude,
        angular_velocity_flu: s.angular_velocity_flu,
    }
}

/// Sleeps until `next` (then advances it by `period`); counts a missed deadline when the
/// loop is already late.
pub(crate) fn pace(next: &mut Instant, period: Duration, missed: &mut u64) {
    *next += period;
    let now = Instant::now();
    if *next > now {
        std::thread::sleep(*next - now);
    } else {
        *missed += 1;
        *next = now;
    }
}

/// Runs every episode with the drones as MAVLink vehicles.
pub fn serve(
    session: &zenoh::Session,
    keys: &Keys,
    scenario: &Scenario,
    args: &Args,
    shared: &Shared,
) -> anyhow::Result<RunOutcome> {
    let n = scenario.config.agents;
    let epoch = Instant::now();
    let fleet = Fleet::from_args(args, scenario, epoch)?;
    let base = fleet.base;

    let period = Duration::from_secs_f64(scenario.control_dt_s());
    let mut results = Vec::with_capacity(args.episodes);
    let mut total_ticks = 0u64;
    let mut missed = 0u64;
    let mut failsafes = 0usize;
    let t_run = Instant::now();
    let mut recording =
        crate::sim::Recording::open(args, scenario, "sim-server --mavlink-base-port")?;
    let mut tick_pub = TickPublishers::new(session, keys, true);
    for ep in 0..args.episodes {
        let episode = ep as u32;
        let seed = episode_seed(args.seed, ep as u64);
        let mut env = Env::new(scenario, seed);
        shared.lock().episode = episode;
        publish_mission(session, keys, shared, scenario, episode, seed, false)?;
        for i in 0..n {
            fleet.vehicle(i).reset();
        }

        // Before the episode: frozen, waiting for every vehicle to be armed in OFFBOARD.
        let deadline = Instant::now() + Duration::from_secs_f64(args.wait_agents_s);
        let mut next = Instant::now();
        loop {
            let now = epoch.elapsed().as_secs_f64();
            let mut ready = 0;
            for i in 0..n {
                let (out, ready_i) = {
                    let mut v = fleet.vehicle(i);
                    let (out, _) = v.update(now, &view_of(&env, i));
                    (out, v.ready())
                };
                fleet.links[i].send(&out);
                ready += usize::from(ready_i);
            }
            if ready == n {
                break;
            }
            if Instant::now() >= deadline {
                eprintln!(
                    "sim-server: episode {ep}: {ready} of {n} vehicles armed in OFFBOARD after {} s; \
                     the others start in failsafe hold",
                    args.wait_agents_s
                );
                break;
            }
            let mut ignore = 0;
            pace(&mut next, period, &mut ignore);
        }

        let mut runtime_events: Vec<Event> = Vec::new();
        let now = epoch.elapsed().as_secs_f64();
        let mut seen_failsafes = vec![0u64; n];
        for (i, seen) in seen_failsafes.iter_mut().enumerate() {
            let mut v = fleet.vehicle(i);
            let before = v.failsafes();
            v.start_flight(now);
            *seen = v.failsafes();
            if *seen > before {
                let p = env.states()[i].position_enu;
                failsafes += 1;
                runtime_events.push(runtime_event(0, i, EventKind::Failsafe, &p));
            }
        }

        let mut traj =
            (args.out.is_some() && ep == 0).then(|| Trajectory::new(5, scenario.control_dt_s()));
        if let Some(t) = traj.as_mut() {
            t.observe(&env);
        }
        let mut rec = recording.episode(scenario, ep, args.record_every);
        if let Some(r) = rec.as_mut() {
            r.start(&env, &[], None);
            for e in &runtime_events {
                r.runtime_event(e, scenario.control_dt_s());
            }
        }
        let mut published_events = 0usize;
        let mut commands = vec![DroneCommand::Velocity(Vector3::zeros()); n];
        let mut next = Instant::now();
        while !env.done() {
            let k = env.tick();
            tick_pub.publish_tick(&env, episode, ClockPhase::Running, false)?;
            let now = epoch.elapsed().as_secs_f64();
            let mut landed = Vec::new();
            for i in 0..n {
                let view = view_of(&env, i);
                let (out, control) = {
                    let mut v = fleet.vehicle(i);
                    let (out, control) = v.update(now, &view);
                    if v.failsafes() > seen_failsafes[i] {
                        seen_failsafes[i] = v.failsafes();
                        failsafes += 1;
                        let p = view.position_enu;
                        runtime_events.push(runtime_event(k, i, EventKind::Failsafe, &p));
                    }
                    if control == Control::Touchdown && env.land(i) {
                        v.leave(true);
                        landed.push(i);
                    }
                    (out, control)
                };
                fleet.links[i].send(&out);
                commands[i] = match control {
                    Control::Velocity(v) => DroneCommand::Velocity(v),
                    Control::Attitude {
                        attitude_enu_flu,
                        thrust_normalised,
                    } => DroneCommand::Attitude {
                        attitude_enu_flu,
                        thrust_normalised,
                    },
                    Control::Frozen | Control::Touchdown => {
                        DroneCommand::Velocity(Vector3::zeros())
                    }
                };
            }
            env.step_commands(&commands);
            total_ticks += 1;
            if let Some(r) = rec.as_mut() {
                for e in runtime_events.iter().filter(|e| e.tick == k) {
                    r.runtime_event(e, scenario.control_dt_s());
                }
                let sp: Vec<Vector3<f64>> = commands
                    .iter()
                    .map(|c| match c {
                        DroneCommand::Velocity(v) => *v,
                        DroneCommand::Attitude { .. } => Vector3::zeros(),
                    })
                    .collect();
                r.tick(&env, None, &[], &landed, Some(&sp));
            }
            if let Some(t) = traj.as_mut() {
                t.observe(&env);
            }
            for i in 0..n {
                if env.status()[i] != Status::Flying {
                    let mut v = fleet.vehicle(i);
                    if v.phase() == Phase::Air {
                        v.leave(false);
                    }
                }
            }
            publish_events(
                session,
                keys,
                episode,
                &env.events()[published_events..],
                runtime_events.iter().filter(|e| e.tick == k),
                true,
            )?;
            published_events = env.events().len();
            pace(&mut next, period, &mut missed);
        }
        tick_pub.publish_tick(&env, episode, ClockPhase::EpisodeEnd, false)?;
        let result = EpisodeResult::from_env(ep, &env, traj, &runtime_events);
        recording.end_episode(rec, &env, &result)?;
        results.push(result);
    }
    recording.finish()?;
    publish_shutdown(session, keys, args.episodes)?;
    let mut extra = BTreeMap::new();
    let ignored: u64 = (0..n).map(|i| fleet.vehicle(i).ignored_setpoints()).sum();
    let dropped = fleet.dropped_frames();
    extra.insert("mavlink_base_port".to_string(), serde_json::json!(base));
    extra.insert(
        "mavlink_ignored_setpoints".to_string(),
        serde_json::json!(ignored),
    );
    extra.insert(
        "mavlink_dropped_frames".to_string(),
        serde_json::json!(dropped),
    );
    drop(fleet);
    Ok(RunOutcome {
        results,
        ticks: total_ticks,
        wall_s: t_run.elapsed().as_secs_f64(),
        missed_deadlines: missed,
        latencies_s: Vec::new(),
        failsafes,
        extra,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn args(extra: &[&str]) -> Result<Args, clap::Error> {
        let mut v = vec![
            "sim-server",
            "--scenario",
            "../configs/scenarios/open-5.toml",
            "--mavlink-base-port",
            "14540",
        ];
        v.extend_from_slice(extra);
        Args::try_parse_from(v)
    }

    fn scenario() -> Scenario {
        Scenario::load(std::path::Path::new("../configs/scenarios/open-5.toml")).expect("open-5")
    }

    #[test]
    fn vehicle_config_from_the_command_line() {
        let a = args(&[
            "--mavlink-rate",
            "odometry=50",
            "--mavlink-rate",
            "ATTITUDE=0",
            "--offboard-loss-land-s",
            "2",
        ])
        .expect("args");
        let c = vehicle_config(&a, &scenario()).expect("config");
        assert_eq!(c.rates_hz[&px4::ids::ODOMETRY], 50.0);
        assert_eq!(c.rates_hz[&px4::ids::ATTITUDE], 0.0);
        assert_eq!(c.rates_hz[&px4::ids::LOCAL_POSITION_NED], 30.0);
        assert_eq!(c.offboard_loss_s, 1.0);
        assert_eq!(c.offboard_loss_land_s, 2.0);
        assert_eq!(c.auto_disarm_s, 10.0);
        // sih-quadx collision radius 0.3 m + 0.1 m.
        assert!((c.touchdown_height_m - 0.4).abs() < 1e-12);
        for bad in ["ODOMETRY", "NOPE=5", "ODOMETRY=-1", "ODOMETRY=x"] {
            let a = args(&["--mavlink-rate", bad]).expect("args");
            assert!(vehicle_config(&a, &scenario()).is_err(), "{bad}");
        }
    }

    #[test]
    fn mavlink_mode_excludes_lockstep_and_spawned_agents() {
        assert!(args(&["--lockstep"]).is_err());
        assert!(args(&["--spawn-agents", "--controller", "reynolds"]).is_err());
        assert!(args(&["--realtime"]).is_ok());
        let no_port = Args::try_parse_from([
            "sim-server",
            "--scenario",
            "x.toml",
            "--mavlink-rate",
            "ODOMETRY=5",
        ]);
        assert!(no_port.is_err(), "--mavlink-rate needs --mavlink-base-port");
    }
}
