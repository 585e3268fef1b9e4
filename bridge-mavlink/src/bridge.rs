//! One vehicle's bridge at run time: two std threads and four Zenoh callbacks around the
//! shared [`Core`].
//!
//! - **receiver thread** — opens the MAVLink connection (again after an I/O error on TCP or
//!   serial), blocks in `recv`; learns the autopilot from its HEARTBEAT (component 1, autopilot
//!   ≠ INVALID) and then takes only that system's component-1 frames; publishes the drone's
//!   state on every ODOMETRY (from this thread, so the latency is one decode plus one put), or,
//!   for an autopilot without ODOMETRY (ArduPilot), on every LOCAL_POSITION_NED with the latest
//!   ATTITUDE_QUATERNION while no usable ODOMETRY came for [`ODOMETRY_FRESH_S`]; stamps each
//!   state with the message's autopilot time mapped to UNIX time ([`convert::ClockOffset`],
//!   one estimate per message, reset on link-up); feeds COMMAND_ACKs to the [`Handshake`];
//!   publishes Armed / Disarmed / ModeChanged.
//! - **stream thread** — a fixed-rate timer (`rate_hz`, deadline-based, no drift): link-loss
//!   watchdog, [`Handshake::step`], the setpoint stream, the 1 Hz HEARTBEAT.
//! - **callbacks** — setpoints (validated, then handed to the handshake), operator commands
//!   (acted on in the callback: `land` is on the wire before the callback returns), the clock
//!   (episode/tick/time of the states; `Shutdown` stops the process), the mission (cell side =
//!   `sensing.d_com_m` unless `--cell-side`).
//!
//! Events: Armed / Disarmed on the heartbeat's armed flag, ModeChanged on the first heartbeat
//! after every link-up (so a relink is visible) and on every custom_mode change, LinkLost when
//! no heartbeat came for `link_timeout_s`, Failsafe / AgentRejoined from the handshake. The
//! event's position is the latest state's.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use mav::mavlink::dialects::common::{MavLandedState, MavMessage, COMMAND_LONG_DATA};
use mav::mavlink::error::MessageReadError;
use mav::mavlink::{MAVLinkMessageRaw, MavConnection};
use mav::px4::flags;
use nalgebra::UnitQuaternion;
use wire::{
    cells, ClockMsg, ClockPhase, CommandMsg, DroneStateMsg, EventKindMsg, EventMsg, Keys,
    MissionMsg, Role, StateBatchMsg, WireMsg,
};
use zenoh::pubsub::Subscriber;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::config::{load_signing_key, BridgeConfig};
use crate::convert::{self, AttitudeNed, ClockOffset, Refusal, Target};
use crate::handshake::{Action, CommandSpec, Handshake, Stream, Timing, VehicleView};
use crate::link::{self, Conn, Framer};
use crate::stats::Stats;
use crate::tlog::Tlog;
use record::vehicle::{Level, VehicleRecorder, VehicleState};

/// Set once to stop every bridge of the process; `notify` wakes the main thread.
pub struct Stop {
    flag: AtomicBool,
    /// Woken when the flag is set.
    pub notify: tokio::sync::Notify,
}

impl Default for Stop {
    fn default() -> Self {
        Stop {
            flag: AtomicBool::new(false),
            notify: tokio::sync::Notify::new(),
        }
    }
}

impl Stop {
    /// Asks everything to stop.
    pub fn set(&self) {
        self.flag.store(true, Ordering::SeqCst);
        self.notify.notify_waiters();
        self.notify.notify_one();
    }

    /// Whether a stop was asked for.
    pub fn is_set(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }
}

/// Mutable state shared by the threads and callbacks.
struct Core {
    hs: Handshake,
    view: VehicleView,
    /// The autopilot's (system, component), once its heartbeat was seen.
    target: Option<(u8, u8)>,
    last_heartbeat: Option<Instant>,
    /// (armed, custom_mode) of the previous autopilot heartbeat since the link-up.
    prev_heartbeat: Option<(bool, u32)>,
    attitude: Option<AttitudeNed>,
    /// The heading reference of `FollowVelocity` setpoints.
    follow_yaw: convert::FollowYaw,
    have_quaternion: bool,
    /// When the last ODOMETRY that gave a state arrived.
    last_odometry: Option<Instant>,
    /// ODOMETRY messages refused for their frames.
    odometry_frames_refused: u64,
    /// ODOMETRY.time_usec → UNIX time.
    odometry_clock: ClockOffset,
    /// LOCAL_POSITION_NED.time_boot_ms → UNIX time.
    lpn_clock: ClockOffset,
    landed_state: Option<MavLandedState>,
    clock: Option<ClockMsg>,
    cell_side_m: Option<f64>,
    position_enu_m: [f64; 3],
    local_tick: u64,
    /// When the shutdown clock came.
    shutdown_at: Option<Instant>,
    /// Exit once the vehicle has disarmed (it was airborne at the shutdown clock).
    exit_when_landed: bool,
}

/// After the shutdown clock, how long a bridge waits for its vehicle to land and disarm
/// before it exits anyway.
pub const SHUTDOWN_LAND_LIMIT: Duration = Duration::from_secs(40);

struct Shared {
    cfg: BridgeConfig,
    keys: Keys,
    session: zenoh::Session,
    start: Instant,
    conn: Mutex<Option<Arc<Conn>>>,
    /// Frames what the bridge sends; held while framing and writing, so that sequence
    /// numbers, wire order and the log's order agree.
    framer: Mutex<Framer>,
    /// `--record FILE.tlog` (or FILE.mcap's telemetry log).
    tlog: Option<Tlog>,
    /// `--record FILE.mcap`: the vehicle's recording.
    vrec: Option<VehicleRecorder>,
    core: Mutex<Core>,
    stats: Mutex<Stats>,
    stop: Arc<Stop>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// While an ODOMETRY gave a state within this, LOCAL_POSITION_NED publishes nothing, s.
pub const ODOMETRY_FRESH_S: f64 = 0.5;

/// The message-interval requests made after each link-up, in order: ODOMETRY at 50 Hz (the
/// states' rate; PX4 streams it at 30 Hz on its offboard link), then LOCAL_POSITION_NED and
/// ATTITUDE_QUATERNION at 50 Hz (the fallback for autopilots without ODOMETRY, e.g.
/// ArduPilot), EXTENDED_SYS_STATE at 10 Hz (the landed state changes slowly; PX4's default is
/// 5 Hz). A refused request is a warning, not an error.
pub fn interval_requests() -> Vec<CommandSpec> {
    vec![
        CommandSpec::message_interval(331, 50.0),
        CommandSpec::message_interval(32, 50.0),
        CommandSpec::message_interval(31, 50.0),
        CommandSpec::message_interval(245, 10.0),
    ]
}

/// A running bridge for one vehicle.
pub struct Bridge {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
    _subscribers: Vec<Subscriber<()>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Shared {
    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn log(&self, line: &str) {
        self.log_at(Level::Info, line);
    }

    /// A log line, also into the vehicle's recording at `level`.
    fn log_at(&self, level: Level, line: &str) {
        eprintln!("bridge-mavlink uav {}: {line}", self.cfg.uav);
        if let Some(r) = &self.vrec {
            r.log(level, line);
        }
    }

    fn conn(&self) -> Option<Arc<Conn>> {
        lock(&self.conn).clone()
    }

    fn send(&self, msg: &MavMessage) -> bool {
        let Some(c) = self.conn() else {
            return false;
        };
        let framer = lock(&self.framer);
        let raw = MAVLinkMessageRaw::V2(framer.frame(msg));
        match c.send_raw(&raw) {
            Ok(0) => false, // udpin before the autopilot's first datagram
            Ok(_) => {
                if let Some(t) = &self.tlog {
                    t.frame(link::raw_bytes(&raw));
                }
                true
            }
            Err(e) => {
                self.log(&format!("send failed: {e}"));
                false
            }
        }
    }

    /// Runs the handshake's actions (commands, events, log lines).
    fn execute(
        &self,
        actions: Vec<Action>,
        target: Option<(u8, u8)>,
        episode_tick: (u32, u64),
        pos: [f64; 3],
    ) {
        for a in actions {
            match a {
                Action::Send(spec, confirmation) => {
                    let Some((system, component)) = target else {
                        continue;
                    };
                    let p = spec.params;
                    let m = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                        param1: p[0],
                        param2: p[1],
                        param3: p[2],
                        param4: p[3],
                        param5: p[4],
                        param6: p[5],
                        param7: p[6],
                        command: spec.command,
                        target_system: system,
                        target_component: component,
                        confirmation,
                    });
                    self.send(&m);
                    self.log(&format!(
                        "sent {} (attempt {})",
                        spec.describe(),
                        u32::from(confirmation) + 1
                    ));
                }
                Action::Event(kind) => self.event(kind, episode_tick, pos),
                Action::Ready(episode) => self.event(EventKindMsg::Ready, (episode, 0), pos),
                Action::Log(line) => self.log(&line),
            }
        }
    }

    fn event(&self, kind: EventKindMsg, (episode, tick): (u32, u64), pos: [f64; 3]) {
        let m = EventMsg {
            episode,
            tick,
            id: self.cfg.uav,
            kind,
            other: None,
            position_enu_m: pos,
        };
        let r = self
            .session
            .put(self.keys.event(self.cfg.uav), m.to_bytes())
            .encoding(wire::encoding())
            .congestion_control(CongestionControl::Block)
            .wait();
        if let Err(e) = r {
            self.log(&format!("publishing event {kind:?}: {e}"));
        }
        let level = match kind {
            EventKindMsg::Failsafe | EventKindMsg::LinkLost => Level::Warning,
            _ => Level::Info,
        };
        self.log_at(level, &format!("event {kind:?}"));
    }
}

impl Core {
    fn episode_tick(&self) -> (u32, u64) {
        match &self.clock {
            Some(c) => (c.episode, c.tick),
            None => (0, self.local_tick),
        }
    }

    /// Airborne and under control: armed and in the air (EXTENDED_SYS_STATE's landed state, or
    /// more than 0.5 m above the autopilot's local origin before one came).
    fn flying(&self, z_ned_m: f32) -> bool {
        let in_air = match self.landed_state {
            Some(s) => s == MavLandedState::MAV_LANDED_STATE_IN_AIR,
            None => -z_ned_m > 0.5,
        };
        self.view.armed && in_air
    }

    /// The latest position and velocity, world ENU, for the handshake and the events.
    fn note_position(&mut self, position_enu_m: [f64; 3], velocity_enu_m_s: [f64; 3]) {
        self.view.altitude_m = Some(position_enu_m[2]);
        self.view.position_enu_m = Some(position_enu_m);
        self.view.velocity_enu_m_s = Some(velocity_enu_m_s);
        self.position_enu_m = position_enu_m;
    }

    /// Whether an ODOMETRY gave a state within [`ODOMETRY_FRESH_S`] before `at`.
    fn odometry_fresh(&self, at: Instant) -> bool {
        self.last_odometry
            .is_some_and(|t| at.saturating_duration_since(t).as_secs_f64() < ODOMETRY_FRESH_S)
    }
}

impl Bridge {
    /// Starts the bridge of `cfg` on `session`.
    pub fn start(
        cfg: BridgeConfig,
        keys: Keys,
        session: zenoh::Session,
        stop: Arc<Stop>,
    ) -> anyhow::Result<Bridge> {
        cfg.validate("command line")?;
        let key = match &cfg.signing_key {
            Some(p) => Some(load_signing_key(p)?),
            None => None,
        };
        let timing = Timing {
            takeoff_alt_m: cfg.takeoff_alt_m,
            agent_hold_s: cfg.agent_hold_s,
            agent_land_s: cfg.agent_land_s,
            origin_z_m: cfg.origin_enu_m[2],
            ..Timing::default()
        };
        let hs = Handshake::new(cfg.autopilot, timing, cfg.arm, interval_requests());
        let core = Core {
            hs,
            view: VehicleView::default(),
            target: None,
            last_heartbeat: None,
            prev_heartbeat: None,
            attitude: None,
            follow_yaw: convert::FollowYaw::default(),
            have_quaternion: false,
            last_odometry: None,
            odometry_frames_refused: 0,
            odometry_clock: ClockOffset::new(),
            lpn_clock: ClockOffset::new(),
            landed_state: None,
            clock: None,
            cell_side_m: cfg.cell_side_m,
            position_enu_m: cfg.origin_enu_m,
            local_tick: 0,
            shutdown_at: None,
            exit_when_landed: false,
        };
        let uav = cfg.uav;
        let (tlog_path, mcap_path) = cfg.record_paths();
        let tlog = match &tlog_path {
            Some(p) => Some(Tlog::create(p).with_context(|| format!("--record {}", p.display()))?),
            None => None,
        };
        let vrec = match &mcap_path {
            Some(p) => Some(
                VehicleRecorder::create(
                    p,
                    uav,
                    &[
                        ("mavlink", cfg.mavlink.clone()),
                        ("origin_enu_m", format!("{:?}", cfg.origin_enu_m)),
                        ("swarm_key_prefix", keys.prefix().to_string()),
                    ],
                )
                .with_context(|| format!("--record {}", p.display()))?,
            ),
            None => None,
        };
        let framer = Mutex::new(Framer::new(cfg.system_id, key));
        let shared = Arc::new(Shared {
            cfg,
            keys: keys.clone(),
            session: session.clone(),
            start: Instant::now(),
            conn: Mutex::new(None),
            framer,
            tlog,
            vrec,
            core: Mutex::new(core),
            stats: Mutex::new(Stats::default()),
            stop,
        });
        let mut subs = Vec::new();

        let sh = Arc::clone(&shared);
        subs.push(
            session
                .declare_subscriber(keys.setpoint(uav))
                .callback(move |s| on_setpoint(&sh, s.key_expr().as_str(), &s.payload().to_bytes()))
                .wait()
                .map_err(|e| anyhow!("subscribing to {}: {e}", keys.setpoint(uav)))?,
        );
        let sh = Arc::clone(&shared);
        subs.push(
            session
                .declare_subscriber(keys.command())
                .callback(move |s| on_command(&sh, &s.payload().to_bytes()))
                .wait()
                .map_err(|e| anyhow!("subscribing to {}: {e}", keys.command()))?,
        );
        let sh = Arc::clone(&shared);
        subs.push(
            session
                .declare_subscriber(keys.clock())
                .callback(move |s| on_clock(&sh, &s.payload().to_bytes()))
                .wait()
                .map_err(|e| anyhow!("subscribing to {}: {e}", keys.clock()))?,
        );
        // Missions: the cell side (unless `--cell-side`) and this drone's start pose.
        let sh = Arc::clone(&shared);
        subs.push(
            session
                .declare_subscriber(keys.mission())
                .callback(move |s| on_mission(&sh, &s.payload().to_bytes()))
                .wait()
                .map_err(|e| anyhow!("subscribing to {}: {e}", keys.mission()))?,
        );
        let token = session
            .liveliness()
            .declare_token(keys.alive(Role::Bridge, uav))
            .wait()
            .map_err(|e| anyhow!("declaring the liveliness token: {e}"))?;

        let mut threads = Vec::new();
        let sh = Arc::clone(&shared);
        threads.push(
            std::thread::Builder::new()
                .name(format!("mission-{uav}"))
                .spawn(move || query_mission(&sh))
                .context("starting the mission query thread")?,
        );
        let sh = Arc::clone(&shared);
        threads.push(
            std::thread::Builder::new()
                .name(format!("mav-rx-{uav}"))
                .spawn(move || receive_loop(&sh, key))
                .context("starting the receiver thread")?,
        );
        let sh = Arc::clone(&shared);
        threads.push(
            std::thread::Builder::new()
                .name(format!("mav-tx-{uav}"))
                .spawn(move || stream_loop(&sh))
                .context("starting the stream thread")?,
        );
        Ok(Bridge {
            shared,
            threads,
            _subscribers: subs,
            _token: token,
        })
    }

    /// The one-line summary of what this bridge did.
    pub fn summary(&self) -> String {
        lock(&self.shared.stats).summary(self.shared.cfg.uav)
    }

    /// Waits up to `limit` for the threads to notice the stop (the receiver of a silent serial
    /// port may not; it is left to the process exit).
    /// Then closes the telemetry log (`FILE.partial` renamed to `FILE`) and says on
    /// stderr how many frames it holds.
    pub fn join(self, limit: Duration) {
        let t = Instant::now();
        for th in self.threads {
            while !th.is_finished() && t.elapsed() < limit {
                std::thread::sleep(Duration::from_millis(10));
            }
            if th.is_finished() {
                let _ = th.join();
            }
        }
        if let Some(vr) = &self.shared.vrec {
            match vr.finish() {
                Ok(c) => self.shared.log(&format!(
                    "recorded {} states, {} setpoints, {} log lines in {}",
                    c.states,
                    c.setpoints,
                    c.logs,
                    vr.path().display()
                )),
                Err(e) => self.shared.log(&format!("--record: {e}")),
            }
        }
        if let Some(tl) = &self.shared.tlog {
            match tl.finish() {
                Ok(n) => self.shared.log(&format!(
                    "recorded {n} MAVLink frames in {}",
                    tl.path().display()
                )),
                Err(e) => self.shared.log(&format!("--record: {e}")),
            }
        }
    }
}

fn on_setpoint(sh: &Shared, key: &str, bytes: &[u8]) {
    let key_id = sh.keys.parse_uav_id(key);
    match convert::validate_setpoint(bytes, key_id, sh.cfg.uav, sh.cfg.max_speed_m_s) {
        Ok(m) => {
            let now = sh.now();
            let mut c = lock(&sh.core);
            let actions = c.hs.on_agent_setpoint(now, m.setpoint);
            let (t, et, p) = (c.target, c.episode_tick(), c.position_enu_m);
            drop(c);
            sh.execute(actions, t, et, p);
        }
        Err(Refusal::Ready) => {}
        Err(Refusal::Rejected(why)) => {
            let n = {
                let mut s = lock(&sh.stats);
                s.setpoints_rejected += 1;
                s.setpoints_rejected
            };
            if n <= 5 || n.is_power_of_two() {
                sh.log(&format!(
                    "rejected setpoint on {key}: {why} ({n} rejected so far)"
                ));
            }
        }
    }
}

fn on_command(sh: &Shared, bytes: &[u8]) {
    let m = match CommandMsg::decode(bytes) {
        Ok(m) => m,
        Err(e) => return sh.log(&format!("undecodable operator command: {e}")),
    };
    if m.target.is_some_and(|t| t != sh.cfg.uav) {
        return;
    }
    sh.log(&format!("operator command {:?}", m.command));
    let now = sh.now();
    let mut c = lock(&sh.core);
    let actions = c.hs.command(now, m.command);
    let (t, et, p) = (c.target, c.episode_tick(), c.position_enu_m);
    drop(c);
    sh.execute(actions, t, et, p);
}

fn on_clock(sh: &Shared, bytes: &[u8]) {
    let m = match ClockMsg::decode(bytes) {
        Ok(m) => m,
        Err(e) => return sh.log(&format!("undecodable clock: {e}")),
    };
    let now = sh.now();
    let mut c = lock(&sh.core);
    let first_shutdown = m.phase == ClockPhase::Shutdown && c.shutdown_at.is_none();
    c.clock = Some(m.clone());
    let view = c.view;
    let mut actions = c.hs.on_clock(now, m.episode, m.phase, &view);
    if first_shutdown {
        c.shutdown_at = Some(Instant::now());
        // An airborne vehicle lands before the bridge exits; one on the ground (or without a
        // link) lets it exit at once.
        let airborne = c.target.is_some() && c.view.armed;
        if airborne {
            actions.push(Action::Log("shutdown clock: landing, then exiting".into()));
            actions.extend(c.hs.command(now, wire::CommandKindMsg::Land));
        } else {
            actions.push(Action::Log("shutdown clock".into()));
        }
        c.exit_when_landed = airborne;
    }
    let (t, et, p) = (c.target, c.episode_tick(), c.position_enu_m);
    let stop_now = first_shutdown && !c.exit_when_landed;
    drop(c);
    sh.execute(actions, t, et, p);
    if stop_now {
        sh.stop.set();
    }
}

/// `sensing.d_com_m` of a mission's scenario.
pub fn mission_cell_side(m: &MissionMsg) -> Result<f64, String> {
    let v: toml::Value =
        toml::from_str(&m.scenario_toml).map_err(|e| format!("mission scenario: {e}"))?;
    let side = v
        .get("sensing")
        .and_then(|s| s.get("d_com_m"))
        .and_then(|d| d.as_float().or_else(|| d.as_integer().map(|i| i as f64)))
        .ok_or("mission scenario has no sensing.d_com_m")?;
    if side.is_finite() && side > 0.0 {
        Ok(side)
    } else {
        Err(format!("mission sensing.d_com_m = {side} is not positive"))
    }
}

/// This drone's start pose in a mission's episode (world ENU, m): the scenario's start
/// lattice of that episode's world, exactly as the world server and the agent build it.
pub fn mission_start_pose(m: &MissionMsg, uav: u32) -> Result<[f64; 3], String> {
    let scenario = flock::scenario::Scenario::parse_with_airframe(
        &m.scenario_toml,
        &m.airframe_toml,
        std::path::Path::new("<mission>"),
    )
    .map_err(|e| format!("mission scenario: {e}"))?;
    let starts = flock::env::Env::world_of(&scenario, m.episode_seed).starts;
    let p = starts.get(uav as usize).ok_or_else(|| {
        format!(
            "uav {uav} is not in the mission (a swarm of {} drones)",
            starts.len()
        )
    })?;
    Ok([p.x, p.y, p.z])
}

fn on_mission(sh: &Shared, bytes: &[u8]) {
    let m = match MissionMsg::decode(bytes) {
        Ok(m) => m,
        Err(e) => return sh.log(&format!("ignoring mission: {e}")),
    };
    match mission_cell_side(&m) {
        Ok(side) => {
            let mut c = lock(&sh.core);
            if c.cell_side_m != Some(side) && sh.cfg.cell_side_m.is_none() {
                c.cell_side_m = Some(side);
                drop(c);
                sh.log(&format!("cell side {side} m (mission d_com_m)"));
            }
        }
        Err(e) => return sh.log(&format!("ignoring mission: {e}")),
    }
    let start = match mission_start_pose(&m, sh.cfg.uav) {
        Ok(p) => p,
        Err(e) => return sh.log(&format!("ignoring mission: {e}")),
    };
    let now = sh.now();
    let mut c = lock(&sh.core);
    let actions = c.hs.on_mission(now, m.episode, start);
    let (t, et, p) = (c.target, c.episode_tick(), c.position_enu_m);
    drop(c);
    sh.execute(actions, t, et, p);
}

fn query_mission(sh: &Shared) {
    let replies = match sh
        .session
        .get(sh.keys.mission())
        .timeout(Duration::from_secs(5))
        .wait()
    {
        Ok(r) => r,
        Err(e) => return sh.log(&format!("mission query: {e}")),
    };
    while let Ok(r) = replies.recv() {
        if let Ok(s) = r.result() {
            on_mission(sh, &s.payload().to_bytes());
        }
    }
}

fn receive_loop(sh: &Shared, key: Option<[u8; 32]>) {
    let mut warned = false;
    while !sh.stop.is_set() {
        let conn = match link::open(&sh.cfg.mavlink, key) {
            Ok(c) => Arc::new(c),
            Err(e) => {
                if !warned {
                    sh.log(&format!(
                        "opening {}: {e} (retrying every second)",
                        sh.cfg.mavlink
                    ));
                    warned = true;
                }
                std::thread::sleep(Duration::from_secs(1));
                continue;
            }
        };
        warned = false;
        sh.log(&format!("listening on {}", sh.cfg.mavlink));
        *lock(&sh.conn) = Some(Arc::clone(&conn));
        let udp = sh.cfg.mavlink.starts_with("udp");
        while !sh.stop.is_set() {
            match conn.recv_raw() {
                Ok(raw) => {
                    let received = Instant::now();
                    if let Some(t) = &sh.tlog {
                        t.frame(link::raw_bytes(&raw));
                    }
                    if let Some((h, m)) = link::parse(&raw) {
                        handle(sh, h.system_id, h.component_id, m, received);
                    }
                }
                Err(MessageReadError::Io(e)) if link::is_timeout(&e) => {}
                Err(MessageReadError::Io(e)) => {
                    if udp {
                        std::thread::sleep(Duration::from_millis(50));
                        continue;
                    }
                    sh.log(&format!("link error: {e}; reconnecting"));
                    break;
                }
                Err(MessageReadError::Parse(_)) => {}
            }
        }
        *lock(&sh.conn) = None;
        if !sh.stop.is_set() {
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

fn is_armed(base_mode: u8) -> bool {
    base_mode & flags::SAFETY_ARMED != 0
}

/// One received frame.
fn handle(sh: &Shared, system: u32, component: u8, msg: MavMessage, received: Instant) {
    let Ok(system) = u8::try_from(system) else {
        return;
    };
    let now = sh.now();
    let mut c = lock(&sh.core);
    if let MavMessage::HEARTBEAT(hb) = &msg {
        if !link::is_autopilot_heartbeat(component, hb) {
            return;
        }
        if c.target.is_some_and(|t| t != (system, component)) {
            return;
        }
        let mut actions = Vec::new();
        if c.target.is_none() {
            c.target = Some((system, component));
            c.prev_heartbeat = None;
            c.last_odometry = None;
            c.odometry_clock.reset();
            c.lpn_clock.reset();
            sh.log(&format!(
                "autopilot found: system {system}, component {component}, {:?}",
                hb.autopilot
            ));
            actions.extend(c.hs.link_up(now));
        }
        c.last_heartbeat = Some(received);
        let armed = is_armed(hb.base_mode.bits());
        c.view.armed = armed;
        c.view.custom_mode = hb.custom_mode;
        let prev = c.prev_heartbeat.replace((armed, hb.custom_mode));
        match prev {
            None => actions.push(Action::Event(EventKindMsg::ModeChanged)),
            Some((was_armed, was_mode)) => {
                if armed && !was_armed {
                    actions.push(Action::Event(EventKindMsg::Armed));
                }
                if !armed && was_armed {
                    actions.push(Action::Event(EventKindMsg::Disarmed));
                }
                if hb.custom_mode != was_mode {
                    actions.push(Action::Event(EventKindMsg::ModeChanged));
                    actions.push(Action::Log(format!(
                        "mode {:#010x} → {:#010x}",
                        was_mode, hb.custom_mode
                    )));
                }
            }
        }
        let view = c.view;
        actions.extend(c.hs.step(now, &view));
        let (t, et, p) = (c.target, c.episode_tick(), c.position_enu_m);
        drop(c);
        sh.execute(actions, t, et, p);
        return;
    }
    if c.target != Some((system, component)) {
        return;
    }
    match msg {
        MavMessage::COMMAND_ACK(ack) => {
            if ack.target_system != 0 && ack.target_system != sh.cfg.system_id {
                return; // another GCS's command
            }
            let view = c.view;
            let actions = c.hs.on_ack(now, ack.command, ack.result, &view);
            if ack.result != mav::mavlink::dialects::common::MavResult::MAV_RESULT_ACCEPTED {
                sh.log(&format!("{:?}: {:?}", ack.command, ack.result));
            }
            let (t, et, p) = (c.target, c.episode_tick(), c.position_enu_m);
            drop(c);
            sh.execute(actions, t, et, p);
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            if let Some(att) = AttitudeNed::from_quaternion(
                [a.q1, a.q2, a.q3, a.q4],
                [a.rollspeed, a.pitchspeed, a.yawspeed],
            ) {
                c.attitude = Some(att);
                c.have_quaternion = true;
            }
        }
        MavMessage::ATTITUDE(a) if !c.have_quaternion => {
            let q = UnitQuaternion::from_euler_angles(
                f64::from(a.roll),
                f64::from(a.pitch),
                f64::from(a.yaw),
            );
            let [w, i, j, k] = mav::frames::quaternion_to_wxyz(&q);
            c.attitude =
                AttitudeNed::from_quaternion([w, i, j, k], [a.rollspeed, a.pitchspeed, a.yawspeed]);
        }
        MavMessage::EXTENDED_SYS_STATE(e) => c.landed_state = Some(e.landed_state),
        MavMessage::ODOMETRY(odo) => {
            let received_unix_s = wire::unix_now_s() - received.elapsed().as_secs_f64();
            let stamp_s = c
                .odometry_clock
                .stamp(odo.time_usec as f64 * 1e-6, received_unix_s);
            if !convert::odometry_frames_supported(&odo) {
                c.odometry_frames_refused += 1;
                if c.odometry_frames_refused == 1 {
                    drop(c);
                    sh.log(&format!(
                        "ignoring ODOMETRY in frames {:?} / {:?} (reading MAV_FRAME_LOCAL_NED / \
                         MAV_FRAME_BODY_FRD or MAV_FRAME_LOCAL_NED; LOCAL_POSITION_NED stays \
                         the source)",
                        odo.frame_id, odo.child_frame_id
                    ));
                }
                return;
            }
            let flying = c.flying(odo.z);
            let origin = sh.cfg.origin_enu_m;
            let uav = sh.cfg.uav;
            let Some(state) =
                convert::drone_state_from_odometry(uav, origin, &odo, flying, stamp_s)
            else {
                return;
            };
            c.last_odometry = Some(received);
            // The yaw of FollowVelocity setpoints, also without ATTITUDE_QUATERNION.
            c.attitude =
                AttitudeNed::from_quaternion(odo.q, [odo.rollspeed, odo.pitchspeed, odo.yawspeed]);
            publish_state(sh, c, state, received, now);
        }
        MavMessage::LOCAL_POSITION_NED(lpn) => {
            let received_unix_s = wire::unix_now_s() - received.elapsed().as_secs_f64();
            let stamp_s = c
                .lpn_clock
                .stamp(f64::from(lpn.time_boot_ms) * 1e-3, received_unix_s);
            if c.odometry_fresh(received) {
                return; // ODOMETRY is the source
            }
            let origin = sh.cfg.origin_enu_m;
            let Some((p, v)) = convert::lpn_position_velocity_enu(origin, &lpn) else {
                return;
            };
            c.note_position(p, v);
            let flying = c.flying(lpn.z);
            let Some(att) = c.attitude else {
                return;
            };
            let uav = sh.cfg.uav;
            let Some(state) = convert::drone_state(uav, origin, &lpn, &att, flying, stamp_s) else {
                return;
            };
            publish_state(sh, c, state, received, now);
        }
        _ => {}
    }
}

/// Publishes the vehicle's state as a batch of one on the key of its cell (once the cell side
/// is known), tagged with the clock's episode and tick (or a local count and the bridge's time
/// before a clock came), and notes its position for the handshake and the events.
fn publish_state(
    sh: &Shared,
    mut c: MutexGuard<'_, Core>,
    state: DroneStateMsg,
    received: Instant,
    now: f64,
) {
    c.note_position(state.position_enu_m, state.velocity_enu_m_s);
    c.local_tick += 1;
    let (episode, tick, time_s) = match &c.clock {
        Some(k) => (k.episode, k.tick, k.time_s),
        None => (0, c.local_tick, now),
    };
    let side = c.cell_side_m;
    drop(c);
    if let Some(r) = &sh.vrec {
        r.state(&VehicleState {
            episode,
            tick,
            stamp_s: state.stamp_s,
            flying: state.flying,
            position_enu_m: state.position_enu_m,
            velocity_enu_m_s: state.velocity_enu_m_s,
            attitude_wxyz: state.attitude_wxyz,
            angular_velocity_flu_rad_s: state.angular_velocity_flu_rad_s,
        });
    }
    let Some(side) = side else {
        return;
    };
    let cell = cells::cell_of(state.position_enu_m[0], state.position_enu_m[1], side);
    let batch = StateBatchMsg {
        episode,
        tick,
        time_s,
        cell,
        states: vec![state],
    };
    let r = sh
        .session
        .put(sh.keys.cell_state(cell.0, cell.1), batch.to_bytes())
        .encoding(wire::encoding())
        .congestion_control(CongestionControl::Drop)
        .wait();
    match r {
        Ok(()) => lock(&sh.stats).published(received.elapsed().as_secs_f64()),
        Err(e) => sh.log(&format!("publishing the state: {e}")),
    }
}

fn stream_loop(sh: &Shared) {
    let period = Duration::from_secs_f64(1.0 / sh.cfg.rate_hz);
    let mut next = Instant::now();
    let mut last_heartbeat: Option<Instant> = None;
    while !sh.stop.is_set() {
        let now_i = Instant::now();
        if last_heartbeat.is_none_or(|t| now_i.duration_since(t) >= Duration::from_secs(1)) {
            sh.send(&link::heartbeat());
            last_heartbeat = Some(now_i);
            if let Some(t) = &sh.tlog {
                t.flush();
            }
        }
        let now = sh.now();
        let mut c = lock(&sh.core);
        let mut actions = Vec::new();
        if let (Some(_), Some(t)) = (c.target, c.last_heartbeat) {
            if t.elapsed().as_secs_f64() > sh.cfg.link_timeout_s {
                c.hs.link_lost();
                c.target = None;
                c.prev_heartbeat = None;
                actions.push(Action::Event(EventKindMsg::LinkLost));
                actions.push(Action::Log(format!(
                    "no heartbeat for {:.1} s: link lost, streaming stopped, waiting for the autopilot",
                    t.elapsed().as_secs_f64()
                )));
                let (et, p) = (c.episode_tick(), c.position_enu_m);
                drop(c);
                sh.execute(actions, None, et, p);
                c = lock(&sh.core);
                actions = Vec::new();
            }
        }
        let yaw = c.attitude.map(|a| a.yaw_enu());
        c.view.yaw_enu_rad = yaw;
        let view = c.view;
        actions.extend(c.hs.step(now, &view));
        let (t, et, p) = (c.target, c.episode_tick(), c.position_enu_m);
        // The message to stream, built under the lock that holds the follow-yaw reference.
        let msg = match (c.hs.stream(&view), t) {
            (Some(sp), Some((system, component))) => {
                let to = Target {
                    system,
                    component,
                    time_boot_ms: (now * 1000.0) as u32,
                };
                Some(match sp {
                    Stream::Setpoint(sp) => {
                        convert::setpoint_message(&sp, &mut c.follow_yaw, yaw, to)
                    }
                    Stream::Position {
                        position_enu_m,
                        yaw_enu_rad,
                    } => {
                        c.follow_yaw.reset();
                        convert::position_message(
                            position_enu_m,
                            yaw_enu_rad,
                            sh.cfg.origin_enu_m,
                            to,
                        )
                    }
                })
            }
            _ => None,
        };
        let landed_after_shutdown = c.exit_when_landed
            && (!c.view.armed
                || c.target.is_none()
                || c.shutdown_at
                    .is_some_and(|at| at.elapsed() > SHUTDOWN_LAND_LIMIT));
        drop(c);
        sh.execute(actions, t, et, p);
        if landed_after_shutdown {
            sh.log("landed (or gave up waiting) after the shutdown clock: exiting");
            sh.stop.set();
        }
        if let Some(msg) = msg {
            if sh.send(&msg) {
                lock(&sh.stats).sent(sh.now(), period.as_secs_f64());
                if let Some(r) = &sh.vrec {
                    if let Some(sp) = convert::recorded_setpoint(&msg, sh.cfg.origin_enu_m) {
                        r.setpoint(&sp);
                    }
                }
            }
        }
        next += period;
        let now_i = Instant::now();
        if next > now_i {
            std::thread::sleep(next - now_i);
        } else {
            next = now_i; // fell behind: no burst to catch up
        }
    }
}
