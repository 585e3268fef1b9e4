//! The server loop: Zenoh declarations, publishing a tick, collecting setpoints,
//! failsafe, and the episode loop for lockstep and real-time modes.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use flock::controllers::Action;
use flock::env::{Env, Status};
use flock::episode::{EpisodeResult, Trajectory};
use flock::metrics::{Event, EventKind, Summary};
use flock::rng::episode_seed;
use flock::scenario::Scenario;
use nalgebra::Vector3;
use wire::{
    cells, ClockMsg, ClockPhase, DroneStateMsg, EventKindMsg, EventMsg, Keys, MissionMsg, Role,
    ScanMsg, SessionOptions, SetpointKindMsg, SetpointMsg, StateBatchMsg, ViewMsg, WireMsg, YawMsg,
};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::agents::Agents;
use crate::Args;

/// Speed (m/s) and gain (1/s) of the position hold a failsafe drone flies.
const HOLD_GAIN_PER_S: f64 = 1.0;
const HOLD_MAX_SPEED_M_S: f64 = 1.0;

/// A setpoint as received.
#[derive(Debug, Clone, Copy)]
struct Received {
    tick: u64,
    velocity_enu: [f64; 3],
}

/// What the Zenoh callbacks share with the loop.
pub(crate) struct Inbox {
    pub(crate) episode: u32,
    latest: Vec<Option<Received>>,
    alive: BTreeSet<u32>,
    /// Agents that have taken the current episode's mission.
    ready: BTreeSet<u32>,
    /// Tick being collected and when its states were published (latency).
    current: Option<(u64, Instant)>,
    /// Lockstep: the drones whose setpoint for the current tick the loop waits for
    /// and has not had yet, and how many. Such a setpoint wakes the loop only if it
    /// is the last one (one wake per tick, not one per drone); any other wakes it.
    waiting: Vec<bool>,
    outstanding: usize,
    latencies_s: Vec<f64>,
}

impl Inbox {
    /// Lockstep: the setpoints tick `k` waits for (see [`Inbox::waiting`]): every
    /// flying, live drone not held by the failsafe and not yet answered.
    fn expect(&mut self, k: u64, flying: &[bool], hold: &[Option<Vector3<f64>>]) {
        let mut outstanding = 0;
        for (i, w) in self.waiting.iter_mut().enumerate() {
            *w = flying[i]
                && hold[i].is_none()
                && self.alive.contains(&(i as u32))
                && self.latest[i].is_none_or(|r| r.tick != k);
            outstanding += usize::from(*w);
        }
        self.outstanding = outstanding;
    }
}

pub(crate) struct Shared {
    inbox: Mutex<Inbox>,
    cv: Condvar,
    rejected: AtomicU64,
    pub(crate) mission: Mutex<Vec<u8>>,
}

impl Shared {
    pub(crate) fn lock(&self) -> MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn reject(shared: &Shared, key: &str, why: &str) {
    let c = shared.rejected.fetch_add(1, Ordering::Relaxed) + 1;
    if c <= 5 || c.is_power_of_two() {
        eprintln!("sim-server: rejected setpoint on {key}: {why} ({c} rejected so far)");
    }
}

/// Checks a decoded setpoint against what the simulator accepts.
fn accept(m: &SetpointMsg, key_id: Option<u32>, n: usize) -> Result<[f64; 3], String> {
    if key_id != Some(m.id) {
        return Err(format!("id {} does not match the key", m.id));
    }
    if m.id as usize >= n {
        return Err(format!("id {} out of range (swarm of {n})", m.id));
    }
    match m.setpoint {
        SetpointKindMsg::Velocity {
            velocity_enu_m_s,
            yaw: YawMsg::FollowVelocity,
        } => Ok(velocity_enu_m_s),
        SetpointKindMsg::Velocity { .. } => Err("the simulated swarm flies yaw-follows-velocity; explicit yaw setpoints are not supported".into()),
        SetpointKindMsg::Attitude { .. } => Err("attitude setpoints are not supported by the simulated swarm".into()),
    }
}

/// Outcome of the whole run.
pub(crate) struct RunOutcome {
    pub(crate) results: Vec<EpisodeResult>,
    pub(crate) ticks: u64,
    pub(crate) wall_s: f64,
    pub(crate) missed_deadlines: u64,
    pub(crate) latencies_s: Vec<f64>,
    pub(crate) failsafes: usize,
    /// Mode-specific runtime fields added to the report.
    pub(crate) extra: BTreeMap<String, serde_json::Value>,
}

/// Runs the server.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let mut scenario = Scenario::load(&args.scenario).map_err(anyhow::Error::new)?;
    if let Some(n) = args.agents {
        scenario = scenario
            .with_agents(n)
            .map_err(|e| anyhow!("--agents {n}: {e}"))?;
    }
    if args.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    if let Some(c) = &args.controller {
        policy_infer::controller::by_name(c, &scenario)
            .map_err(|e| anyhow!("--controller {c}: {e}"))?;
    }
    let n = scenario.config.agents;
    let keys =
        Keys::new(&args.prefix, &args.swarm).map_err(|e| anyhow!("--prefix/--swarm: {e}"))?;
    let mut listen = args.listen.clone();
    if args.spawn_agents && listen.is_empty() {
        listen.push(format!("tcp/127.0.0.1:{}", wire::free_tcp_port()));
    }
    let opts = SessionOptions {
        mode: args.mode.parse().map_err(|e| anyhow!("--mode: {e}"))?,
        listen: listen.clone(),
        connect: args.connect.clone(),
        config_file: args.zenoh_config.clone(),
    };
    let mut config = opts
        .to_config()
        .map_err(|e| anyhow!("zenoh configuration: {e}"))?;
    if args.zenoh_acl {
        let acl = wire::lockdown::agent_acl(&keys, n as u32);
        config
            .insert_json5("access_control", &acl)
            .map_err(|e| anyhow!("--zenoh-acl: {e}"))?;
    }
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;

    let shared = Arc::new(Shared {
        inbox: Mutex::new(Inbox {
            episode: 0,
            latest: vec![None; n],
            alive: BTreeSet::new(),
            ready: BTreeSet::new(),
            current: None,
            waiting: vec![false; n],
            outstanding: 0,
            latencies_s: Vec::new(),
        }),
        cv: Condvar::new(),
        rejected: AtomicU64::new(0),
        mission: Mutex::new(Vec::new()),
    });

    let sh = Arc::clone(&shared);
    let k2 = keys.clone();
    let _setpoints = session
        .declare_subscriber(keys.setpoint_all())
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let bytes = sample.payload().to_bytes();
            let m = match SetpointMsg::decode(&bytes) {
                Ok(m) => m,
                Err(e) => return reject(&sh, &key, &e.to_string()),
            };
            let v = match accept(&m, k2.parse_uav_id(&key), n) {
                Ok(v) => v,
                Err(why) => return reject(&sh, &key, &why),
            };
            let now = Instant::now();
            let mut ib = sh.lock();
            if m.episode != ib.episode {
                return; // a late answer from the previous episode
            }
            if m.tick == wire::READY_TICK {
                ib.ready.insert(m.id);
                drop(ib);
                sh.cv.notify_all();
                return;
            }
            if let Some((t, at)) = ib.current {
                if t == m.tick {
                    ib.latencies_s.push(now.duration_since(at).as_secs_f64());
                }
            }
            let slot = &mut ib.latest[m.id as usize];
            if slot.is_none_or(|r| r.tick <= m.tick) {
                *slot = Some(Received {
                    tick: m.tick,
                    velocity_enu: v,
                });
            }
            let counted = ib.current.is_some_and(|(t, _)| t == m.tick)
                && std::mem::take(&mut ib.waiting[m.id as usize]);
            if counted {
                ib.outstanding -= 1;
            }
            let wake = !counted || ib.outstanding == 0;
            drop(ib);
            if wake {
                sh.cv.notify_all();
            }
        })
        .await
        .map_err(|e| anyhow!("declaring the setpoint subscriber: {e}"))?;

    let sh = Arc::clone(&shared);
    let k2 = keys.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.alive_all(Role::Agent))
        .history(true)
        .callback(move |sample| {
            if let Some((Role::Agent, id)) = k2.parse_alive(sample.key_expr().as_str()) {
                let mut ib = sh.lock();
                match sample.kind() {
                    SampleKind::Put => ib.alive.insert(id),
                    SampleKind::Delete => ib.alive.remove(&id),
                };
                drop(ib);
                sh.cv.notify_all();
            }
        })
        .await
        .map_err(|e| anyhow!("declaring the liveliness subscriber: {e}"))?;

    let sh = Arc::clone(&shared);
    let mission_key = keys.mission();
    let _mission = session
        .declare_queryable(keys.mission())
        .callback(move |query| {
            let bytes = sh.mission.lock().unwrap_or_else(|e| e.into_inner()).clone();
            if !bytes.is_empty() {
                if let Err(e) = query
                    .reply(mission_key.clone(), bytes)
                    .encoding(wire::encoding())
                    .wait()
                {
                    eprintln!("sim-server: mission reply failed: {e}");
                }
            }
        })
        .await
        .map_err(|e| anyhow!("declaring the mission queryable: {e}"))?;

    let _token = session
        .liveliness()
        .declare_token(keys.alive(Role::Sim, 0))
        .await
        .map_err(|e| anyhow!("declaring the liveliness token: {e}"))?;

    let agents = match (&args.spawn_agents, &args.controller) {
        (true, Some(c)) => Some(Agents::spawn(
            n,
            &listen[0],
            &args.swarm,
            &args.prefix,
            c,
            args.agent_zenoh_config.as_deref(),
        )?),
        _ => None,
    };

    let sess = session.clone();
    let sc = scenario.clone();
    let a2 = args.clone();
    let sh = Arc::clone(&shared);
    let outcome = tokio::task::spawn_blocking(move || {
        if a2.vehicles == crate::Vehicles::External {
            crate::external::serve(&sess, &keys, &sc, &a2, &sh)
        } else if a2.mavlink_base_port.is_some() {
            crate::vehicle::serve::serve(&sess, &keys, &sc, &a2, &sh)
        } else {
            serve(&sess, &keys, &sc, &a2, &sh)
        }
    })
    .await
    .context("the simulation thread panicked")??;
    if let Some(a) = agents {
        a.stop(Duration::from_secs(3));
    }
    let rejected = shared.rejected.load(Ordering::Relaxed);
    report(&args, &scenario, &outcome, rejected)?;
    session
        .close()
        .await
        .map_err(|e| anyhow!("closing the zenoh session: {e}"))?;
    Ok(())
}

pub(crate) fn put(
    session: &zenoh::Session,
    key: String,
    bytes: Vec<u8>,
    realtime: bool,
) -> anyhow::Result<()> {
    let b = session.put(key.clone(), bytes).encoding(wire::encoding());
    let b = if realtime {
        b.congestion_control(CongestionControl::Drop)
    } else {
        b.congestion_control(CongestionControl::Block)
    };
    b.wait().map_err(|e| anyhow!("publishing on {key}: {e}"))
}

/// The publishers of a tick's messages, declared once per key and kept (a declared
/// key expression is routed from its cached route; a put on a string key is matched
/// against every subscription again): the clock, each cell's state batch, and each
/// drone's view (when the server simulates the states) or scan (when bridges publish
/// them), declared when first used. Real time drops under congestion, lockstep blocks.
pub(crate) struct TickPublishers<'s> {
    session: &'s zenoh::Session,
    keys: &'s Keys,
    realtime: bool,
    clock: Option<Publisher<'static>>,
    scans: HashMap<u32, Publisher<'static>>,
    views: HashMap<u32, Publisher<'static>>,
    cells: HashMap<(i32, i32), Publisher<'static>>,
}

impl<'s> TickPublishers<'s> {
    pub(crate) fn new(session: &'s zenoh::Session, keys: &'s Keys, realtime: bool) -> Self {
        Self {
            session,
            keys,
            realtime,
            clock: None,
            scans: HashMap::new(),
            views: HashMap::new(),
            cells: HashMap::new(),
        }
    }

    fn declare(&self, key: String) -> anyhow::Result<Publisher<'static>> {
        self.session
            .declare_publisher(key.clone())
            .encoding(wire::encoding())
            .congestion_control(if self.realtime {
                CongestionControl::Drop
            } else {
                CongestionControl::Block
            })
            .wait()
            .map_err(|e| anyhow!("declaring the publisher on {key}: {e}"))
    }

    /// Publishes the current tick: with `states` (the server simulates the vehicles),
    /// one state batch per occupied cell and each flying drone's [`ViewMsg`]; without
    /// (MAVLink and external vehicles: the bridges publish the states), each flying
    /// drone's scan; then the clock.
    pub(crate) fn publish_tick(
        &mut self,
        env: &Env,
        episode: u32,
        phase: ClockPhase,
        states: bool,
    ) -> anyhow::Result<()> {
        let tick = env.tick();
        let time_s = env.time_s();
        let side = env.scenario().config.sensing.d_com_m;
        let mut by_cell: BTreeMap<(i32, i32), Vec<DroneStateMsg>> = BTreeMap::new();
        let drones = if states { env.states().len() } else { 0 };
        for (i, (s, st)) in env
            .states()
            .iter()
            .zip(env.status())
            .enumerate()
            .take(drones)
        {
            let p = s.position_enu;
            let q = s.attitude.quaternion();
            by_cell
                .entry(cells::cell_of(p.x, p.y, side))
                .or_default()
                .push(DroneStateMsg {
                    id: i as u32,
                    flying: *st == Status::Flying,
                    position_enu_m: [p.x, p.y, p.z],
                    velocity_enu_m_s: [s.velocity_enu.x, s.velocity_enu.y, s.velocity_enu.z],
                    attitude_wxyz: [q.w, q.i, q.j, q.k],
                    angular_velocity_flu_rad_s: [
                        s.angular_velocity_flu.x,
                        s.angular_velocity_flu.y,
                        s.angular_velocity_flu.z,
                    ],
                    stamp_s: wire::unix_now_s(),
                });
        }
        for (&cell, states) in &by_cell {
            let m = StateBatchMsg {
                episode,
                tick,
                time_s,
                cell,
                states: states.clone(),
            };
            if !self.cells.contains_key(&cell) {
                let p = self.declare(self.keys.cell_state(cell.0, cell.1))?;
                self.cells.insert(cell, p);
            }
            put_on(&self.cells[&cell], m.to_bytes())?;
        }
        if phase == ClockPhase::Running && states {
            // Each flying drone's view: its block's states, in the order an agent
            // subscribed to the block's cells hears them (by cell, then id), and its scan.
            for (o, st) in env.observations().iter().zip(env.status()) {
                if *st != Status::Flying {
                    continue;
                }
                let id = o.id as u32;
                let p = env.states()[o.id].position_enu;
                let cell = cells::cell_of(p.x, p.y, side);
                let m = ViewMsg {
                    episode,
                    tick,
                    time_s,
                    id,
                    cell,
                    states: cells::block(cell, 1)
                        .iter()
                        .filter_map(|c| by_cell.get(c))
                        .flatten()
                        .cloned()
                        .collect(),
                    rays_m: o.rays_m.clone(),
                };
                if !self.views.contains_key(&id) {
                    let p = self.declare(self.keys.view(id))?;
                    self.views.insert(id, p);
                }
                put_on(&self.views[&id], m.to_bytes())?;
            }
        } else if phase == ClockPhase::Running {
            for (o, st) in env.observations().iter().zip(env.status()) {
                if *st == Status::Flying {
                    let id = o.id as u32;
                    let m = ScanMsg {
                        episode,
                        tick,
                        id,
                        rays_m: o.rays_m.clone(),
                    };
                    if !self.scans.contains_key(&id) {
                        let p = self.declare(self.keys.scan(id))?;
                        self.scans.insert(id, p);
                    }
                    put_on(&self.scans[&id], m.to_bytes())?;
                }
            }
        }
        let c = ClockMsg {
            episode,
            tick,
            time_s,
            phase,
        };
        if self.clock.is_none() {
            self.clock = Some(self.declare(self.keys.clock())?);
        }
        if let Some(p) = &self.clock {
            put_on(p, c.to_bytes())?;
        }
        Ok(())
    }
}

fn put_on(p: &Publisher<'static>, bytes: Vec<u8>) -> anyhow::Result<()> {
    p.put(bytes)
        .wait()
        .map_err(|e| anyhow!("publishing on {}: {e}", p.key_expr()))
}

/// Publishes episode `episode`'s mission: put on the mission key, and the answer of the
/// mission queryable from now on.
pub(crate) fn publish_mission(
    session: &zenoh::Session,
    keys: &Keys,
    shared: &Shared,
    scenario: &Scenario,
    episode: u32,
    seed: u64,
    lockstep: bool,
) -> anyhow::Result<()> {
    let (scenario_toml, airframe_toml) = scenario.to_toml();
    let mission = MissionMsg {
        episode,
        episode_seed: seed,
        agents: scenario.config.agents as u32,
        control_hz: scenario.config.control_hz,
        lockstep,
        scenario_toml,
        airframe_toml,
    }
    .to_bytes();
    *shared.mission.lock().unwrap_or_else(|e| e.into_inner()) = mission.clone();
    put(session, keys.mission(), mission, false)
}

/// Publishes a tick's events: the model's new ones, then the runtime's.
pub(crate) fn publish_events<'a>(
    session: &zenoh::Session,
    keys: &Keys,
    episode: u32,
    model: &'a [Event],
    runtime: impl Iterator<Item = &'a Event>,
    realtime: bool,
) -> anyhow::Result<()> {
    for e in model.iter().chain(runtime) {
        put(
            session,
            keys.event(e.agent as u32),
            event_msg(episode, e).to_bytes(),
            realtime,
        )?;
    }
    Ok(())
}

/// The shutdown clock, after the last of `episodes` episodes: agents and bridges exit.
pub(crate) fn publish_shutdown(
    session: &zenoh::Session,
    keys: &Keys,
    episodes: usize,
) -> anyhow::Result<()> {
    let c = ClockMsg {
        episode: episodes.saturating_sub(1) as u32,
        tick: 0,
        time_s: 0.0,
        phase: ClockPhase::Shutdown,
    };
    put(session, keys.clock(), c.to_bytes(), false)
}

/// A runtime event (failsafe, rejoin) of drone `agent` at `tick`, where it was.
pub(crate) fn runtime_event(tick: u64, agent: usize, kind: EventKind, p: &Vector3<f64>) -> Event {
    Event {
        tick,
        agent,
        kind,
        position_enu: [p.x, p.y, p.z],
    }
}

pub(crate) fn event_msg(episode: u32, e: &Event) -> EventMsg {
    let kind = match e.kind {
        EventKind::Arrival => EventKindMsg::Arrival,
        EventKind::CollisionObstacle => EventKindMsg::CollisionObstacle,
        EventKind::CollisionDrone(_) => EventKindMsg::CollisionDrone,
        EventKind::CollisionGround => EventKindMsg::CollisionGround,
        EventKind::CollisionCeiling => EventKindMsg::CollisionCeiling,
        EventKind::LossOfSeparation(_) => EventKindMsg::LossOfSeparation,
        EventKind::CorridorExit => EventKindMsg::CorridorExit,
        EventKind::CorridorReentry => EventKindMsg::CorridorReentry,
        EventKind::Timeout => EventKindMsg::Timeout,
        EventKind::Failsafe => EventKindMsg::Failsafe,
        EventKind::AgentRejoined => EventKindMsg::AgentRejoined,
    };
    EventMsg {
        episode,
        tick: e.tick,
        id: e.agent as u32,
        kind,
        other: e.kind.other().map(|j| j as u32),
        position_enu_m: e.position_enu,
    }
}

fn hold_action(hold: &Vector3<f64>, p: &Vector3<f64>) -> Action {
    let v = (hold - p) * HOLD_GAIN_PER_S;
    let s = v.norm();
    Action {
        velocity_enu: if s > HOLD_MAX_SPEED_M_S {
            v * (HOLD_MAX_SPEED_M_S / s)
        } else {
            v
        },
    }
}

/// `--record` and `--foxglove` of a run: the file's writer and the live server (each
/// `None` when not asked for).
pub(crate) struct Recording {
    pub(crate) file: Option<record::Recorder>,
    pub(crate) live: Option<record::live::Live>,
}

impl Recording {
    /// Opens what `args` asks for; `source` names the program in the file.
    pub(crate) fn open(args: &Args, scenario: &Scenario, source: &str) -> anyhow::Result<Self> {
        let file = match &args.record {
            Some(path) => Some(record::Recorder::create(
                path,
                scenario,
                &record::RunMeta {
                    source: source.to_string(),
                    controller: args.controller.clone().unwrap_or_else(|| "external".into()),
                    seed: args.seed,
                },
                args.record_compression,
            )?),
            None => None,
        };
        let live = match &args.foxglove {
            Some(a) => {
                let l = record::live::Live::serve(a, &format!("starling {source}"))?;
                eprintln!(
                    "sim-server: Foxglove live view on ws://{} (subprotocol {})",
                    l.addr(),
                    record::live::SUBPROTOCOL
                );
                Some(l)
            }
            None => None,
        };
        Ok(Self { file, live })
    }

    /// Episode `ep`'s recorder starting now (UNIX time), if anything is recorded.
    pub(crate) fn episode(
        &self,
        scenario: &Scenario,
        ep: usize,
        every: u64,
    ) -> Option<record::EpisodeRec> {
        if self.file.is_none() && self.live.is_none() {
            return None;
        }
        let t0 = (wire::unix_now_s() * 1e9) as u64;
        Some(
            record::EpisodeRec::new(scenario, ep, t0, true, every)
                .with_live(self.live.clone(), self.file.is_some()),
        )
    }

    /// Ends an episode's recording with the metrics the run reports and writes it to
    /// the file.
    pub(crate) fn end_episode(
        &mut self,
        rec: Option<record::EpisodeRec>,
        env: &Env,
        result: &EpisodeResult,
    ) -> anyhow::Result<()> {
        if let Some(mut r) = rec {
            r.end(env, &result.metrics);
            if let Some(w) = self.file.as_mut() {
                w.write(r)?;
            }
        }
        Ok(())
    }

    /// Finishes the file; says where it is and what the live view dropped.
    pub(crate) fn finish(self) -> anyhow::Result<()> {
        if let Some(w) = self.file {
            let path = w.finish()?;
            eprintln!("sim-server: recorded {}", path.display());
        }
        if let Some(l) = self.live {
            l.drain(Duration::from_secs(2));
            eprintln!(
                "sim-server: Foxglove live view: {} messages dropped for slow clients",
                l.dropped()
            );
        }
        Ok(())
    }
}

/// The episode loop (blocking; zenoh's synchronous API).
fn serve(
    session: &zenoh::Session,
    keys: &Keys,
    scenario: &Scenario,
    args: &Args,
    shared: &Shared,
) -> anyhow::Result<RunOutcome> {
    let n = scenario.config.agents;
    let realtime = args.realtime;
    // Before the agents come, so a viewer can connect and see the first tick.
    let mut recording = Recording::open(args, scenario, "sim-server")?;
    // Wait for the agents (those that never come fly the failsafe).
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait_agents_s);
    {
        let mut ib = shared.lock();
        while ib.alive.len() < n && Instant::now() < deadline {
            let left = deadline.saturating_duration_since(Instant::now());
            ib = shared
                .cv
                .wait_timeout(ib, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        if ib.alive.len() < n {
            eprintln!(
                "sim-server: {} of {n} agents present after {} s; the others fly the failsafe",
                ib.alive.len(),
                args.wait_agents_s
            );
        }
    }
    let timeout = Duration::from_secs_f64(args.agent_timeout_s);
    let stale_ticks = (args.agent_timeout_s * f64::from(scenario.config.control_hz)).ceil() as u64;
    let period = Duration::from_secs_f64(scenario.control_dt_s() / args.speed);
    let pace = args
        .max_speed
        .map(|x| Duration::from_secs_f64(scenario.control_dt_s() / x));
    let mut results = Vec::with_capacity(args.episodes);
    let mut total_ticks = 0u64;
    let mut missed = 0u64;
    let mut failsafes = 0usize;
    let t_run = Instant::now();
    let mut tick_pub = TickPublishers::new(session, keys, realtime);
    for ep in 0..args.episodes {
        let episode = ep as u32;
        let seed = episode_seed(args.seed, ep as u64);
        let mut env = Env::new(scenario, seed);
        {
            let mut ib = shared.lock();
            ib.episode = episode;
            ib.latest.iter_mut().for_each(|x| *x = None);
            ib.ready.clear();
        }
        publish_mission(session, keys, shared, scenario, episode, seed, !realtime)?;
        // Wait until every live agent has taken the mission (its subscriptions are
        // then in place, so it misses nothing of tick 0).
        {
            let deadline = Instant::now() + Duration::from_secs_f64(args.wait_agents_s);
            let mut ib = shared.lock();
            while !ib
                .alive
                .iter()
                .all(|id| ib.ready.contains(id) || *id as usize >= n)
                && Instant::now() < deadline
            {
                let left = deadline.saturating_duration_since(Instant::now());
                ib = shared
                    .cv
                    .wait_timeout(ib, left)
                    .unwrap_or_else(|e| e.into_inner())
                    .0;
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
        }
        let mut runtime_events: Vec<Event> = Vec::new();
        let mut hold: Vec<Option<Vector3<f64>>> = vec![None; n];
        let mut published_events = 0usize;
        let mut actions = vec![Action::default(); n];
        let mut next = Instant::now();
        while !env.done() {
            if let (false, Some(p)) = (realtime, pace) {
                next += p;
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                } else {
                    next = now; // slower than the cap: no catching up
                }
            }
            let k = env.tick();
            let flying: Vec<bool> = env.status().iter().map(|s| *s == Status::Flying).collect();
            let t_pub = Instant::now();
            {
                let mut ib = shared.lock();
                ib.current = Some((k, t_pub));
                if !realtime {
                    ib.expect(k, &flying, &hold);
                }
            }
            tick_pub.publish_tick(&env, episode, ClockPhase::Running, true)?;
            let mut ib = if realtime {
                next += period;
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                } else {
                    next = now; // fell behind: do not try to catch up
                }
                shared.lock()
            } else {
                let deadline = t_pub + timeout;
                let mut ib = shared.lock();
                loop {
                    let pending = (0..n).any(|i| {
                        flying[i]
                            && ib.alive.contains(&(i as u32))
                            && ib.latest[i].is_none_or(|r| r.tick != k)
                            && (hold[i].is_none() || ib.latest[i].is_some_and(|r| r.tick + 1 >= k))
                    });
                    let now = Instant::now();
                    if !pending || now >= deadline {
                        break ib;
                    }
                    ib = shared
                        .cv
                        .wait_timeout(ib, deadline - now)
                        .unwrap_or_else(|e| e.into_inner())
                        .0;
                }
            };
            ib.current = None;
            for i in 0..n {
                if !flying[i] {
                    continue;
                }
                let p = env.states()[i].position_enu;
                let fresh = if ib.alive.contains(&(i as u32)) {
                    ib.latest[i].filter(|r| {
                        if realtime {
                            r.tick + stale_ticks >= k
                        } else {
                            r.tick == k
                        }
                    })
                } else {
                    None
                };
                match fresh {
                    Some(r) => {
                        if realtime && r.tick != k {
                            missed += 1;
                        }
                        if hold[i].take().is_some() {
                            runtime_events.push(runtime_event(k, i, EventKind::AgentRejoined, &p));
                        }
                        actions[i] = Action {
                            velocity_enu: Vector3::from(r.velocity_enu),
                        };
                    }
                    None => {
                        if realtime {
                            missed += 1;
                        }
                        if hold[i].is_none() {
                            hold[i] = Some(p);
                            failsafes += 1;
                            runtime_events.push(runtime_event(k, i, EventKind::Failsafe, &p));
                        }
                        actions[i] = hold_action(&hold[i].unwrap_or(p), &p);
                    }
                }
            }
            drop(ib);
            env.step(&actions);
            total_ticks += 1;
            if let Some(r) = rec.as_mut() {
                for e in runtime_events.iter().filter(|e| e.tick == k) {
                    r.runtime_event(e, scenario.control_dt_s());
                }
                let sp: Vec<Vector3<f64>> = actions.iter().map(|a| a.velocity_enu).collect();
                r.tick(&env, None, &[], &[], Some(&sp));
            }
            if let Some(t) = traj.as_mut() {
                t.observe(&env);
            }
            publish_events(
                session,
                keys,
                episode,
                &env.events()[published_events..],
                runtime_events.iter().filter(|e| e.tick == k),
                realtime,
            )?;
            published_events = env.events().len();
        }
        tick_pub.publish_tick(&env, episode, ClockPhase::EpisodeEnd, true)?;
        let result = EpisodeResult::from_env(ep, &env, traj, &runtime_events);
        recording.end_episode(rec, &env, &result)?;
        results.push(result);
    }
    recording.finish()?;
    publish_shutdown(session, keys, args.episodes)?;
    let latencies_s = std::mem::take(&mut shared.lock().latencies_s);
    Ok(RunOutcome {
        results,
        ticks: total_ticks,
        wall_s: t_run.elapsed().as_secs_f64(),
        missed_deadlines: missed,
        latencies_s,
        failsafes,
        extra: BTreeMap::new(),
    })
}

fn report(args: &Args, scenario: &Scenario, o: &RunOutcome, rejected: u64) -> anyhow::Result<()> {
    let summary = Summary::of(&o.results.iter().map(|r| r.metrics).collect::<Vec<_>>());
    let info = report::RunInfo {
        controller: args.controller.clone().unwrap_or_else(|| "external".into()),
        seed: args.seed,
    };
    if let Some(dir) = &args.out {
        report::write_outputs(dir, scenario, &info, &o.results, &summary)?;
    }
    let mut lat = o.latencies_s.clone();
    lat.sort_by(f64::total_cmp);
    let ms = |v: Option<f64>| v.map(|x| x * 1e3);
    let runtime = serde_json::json!({
        "mode": if args.vehicles == crate::Vehicles::External {
            "external"
        } else if args.mavlink_base_port.is_some() {
            "mavlink"
        } else if args.realtime {
            "realtime"
        } else {
            "lockstep"
        },
        "ticks": o.ticks,
        "wall_s": o.wall_s,
        "ticks_per_s": o.ticks as f64 / o.wall_s.max(1e-9),
        "latency_p50_ms": ms(starling_util::percentile(&lat, 0.5)),
        "latency_p99_ms": ms(starling_util::percentile(&lat, 0.99)),
        "latency_samples": lat.len(),
        "missed_deadlines": o.missed_deadlines,
        "failsafe_events": o.failsafes,
        "rejected_setpoints": rejected,
    });
    let mut runtime = runtime;
    if let Some(obj) = runtime.as_object_mut() {
        obj.extend(o.extra.clone());
    }
    if args.json {
        let mut j = report::summary_json(&summary, scenario, &info);
        if let (Some(obj), Some(rt)) = (j.as_object_mut(), runtime.as_object()) {
            obj.extend(rt.clone());
        }
        println!("{}", serde_json::to_string(&j)?);
    } else {
        report::print_table(&summary, scenario, &info);
        println!("{}", serde_json::to_string_pretty(&runtime)?);
        if let Some(dir) = &args.out {
            println!("wrote {}", dir.display());
        }
    }
    Ok(())
}
