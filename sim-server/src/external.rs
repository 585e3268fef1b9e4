//! `sim-server --vehicles external`: the world without dynamics, for vehicles flown by
//! real autopilots (PX4 or ArduPilot SITL, real drones) through `bridge-mavlink`.
//!
//! The drones' states come from the bridges' cell state batches (what the agents hear);
//! the model's physics is not run. Per episode:
//! 1. the mission (scenario, airframe, episode seed) is published (put + queryable); each
//!    bridge computes its drone's start pose from it, flies its vehicle there and reports
//!    [`EventKindMsg::Ready`] once holding it;
//! 2. the episode starts when every drone is ready (its bridge said so and its observed
//!    state is fresh and within [`START_TOLERANCE_M`] of the start pose), or after
//!    `--ready-timeout-s`: a drone not ready then sits the episode out (reported with the
//!    reason; it counts as not arrived) and the others fly;
//! 3. each tick, at the control rate on the wall clock: each drone's latest observed state,
//!    extrapolated from its own timestamp (`stamp_s`) to now with its velocity (at most
//!    [`MAX_EXTRAPOLATION_S`]), goes into [`Env::step_observed`]: the same detection as
//!    every other run (virtual obstacles, other drones, ground, ceiling, separation,
//!    corridor, arrival, timeout), the same scans; scans and the clock are published. A
//!    drone whose state is older than `--agent-timeout-s` (a lost link) or whose bridge
//!    reports a failsafe (its agent went silent) is recorded as [`EventKind::Failsafe`]
//!    and leaves the episode; the others fly on. Arrived and crashed drones are told to
//!    hold (an operator `hold` to that drone), so none is left flying into a virtual
//!    obstacle;
//! 4. at the end the bridges hold their vehicles (the episode-end clock) and fly them to
//!    the next mission's start poses; after the last episode the shutdown clock lands them.
//!
//! Metrics, CSVs and plots are those of every other run; the JSON adds the episodes' wall
//! clock windows (`episode_windows_unix_s`) and the drones that sat episodes out
//! (`not_ready`).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::anyhow;
use flock::dynamics::QuadState;
use flock::env::{Env, Status};
use flock::episode::{EpisodeResult, Trajectory};
use flock::metrics::{Event, EventKind};
use flock::rng::episode_seed;
use flock::scenario::Scenario;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use wire::{
    ClockPhase, CommandKindMsg, CommandMsg, DroneStateMsg, EventKindMsg, EventMsg, Keys, Role,
    StateBatchMsg, WireMsg,
};
use zenoh::sample::{Locality, SampleKind};

use crate::sim::{
    publish_events, publish_mission, publish_shutdown, put, runtime_event, RunOutcome, Shared,
    TickPublishers,
};
use crate::Args;

/// A drone counts as at its start pose within this distance (m) of it.
pub const START_TOLERANCE_M: f64 = 1.0;
/// A state is extrapolated from its timestamp by at most this long (s).
pub const MAX_EXTRAPOLATION_S: f64 = 0.2;

/// The latest state heard of one drone.
#[derive(Debug, Clone)]
struct Heard {
    state: DroneStateMsg,
    received: Instant,
}

/// What the Zenoh callbacks collect.
#[derive(Default)]
struct Inbox {
    latest: BTreeMap<u32, Heard>,
    /// (episode, drone) pairs whose bridge reported ready.
    ready: BTreeSet<(u32, u32)>,
    /// Bridge events of the running episode not yet taken: (drone, kind).
    bridge_events: Vec<(u32, EventKindMsg)>,
    bridges: BTreeSet<u32>,
}

struct Collected {
    inbox: Mutex<Inbox>,
}

impl Collected {
    fn lock(&self) -> MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The model state of an observed drone at `now_unix_s`.
fn observed_state(h: &DroneStateMsg, now_unix_s: f64, scenario: &Scenario) -> QuadState {
    let age = (now_unix_s - h.stamp_s).clamp(0.0, MAX_EXTRAPOLATION_S);
    let v = Vector3::from(h.velocity_enu_m_s);
    let p = Vector3::from(h.position_enu_m) + v * age;
    let [w, x, y, z] = h.attitude_wxyz;
    let mut s = QuadState::hover(p, 0.0, &scenario.airframe);
    s.velocity_enu = v;
    s.attitude = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    s.angular_velocity_flu = Vector3::from(h.angular_velocity_flu_rad_s);
    s
}

fn command(session: &zenoh::Session, keys: &Keys, id: u32, c: CommandKindMsg) {
    let m = CommandMsg {
        target: Some(id),
        command: c,
    };
    if let Err(e) = put(session, keys.command(), m.to_bytes(), false) {
        eprintln!("sim-server: {c:?} to drone {id}: {e}");
    }
}

/// Why drone `i` is not ready for `episode`, or `None` if it is.
fn not_ready(
    ib: &Inbox,
    i: u32,
    episode: u32,
    start: &Vector3<f64>,
    stale_s: f64,
) -> Option<String> {
    let Some(h) = ib.latest.get(&i) else {
        return Some(if ib.bridges.contains(&i) {
            "its bridge is up but no state came from it (no autopilot link?)".into()
        } else {
            "no bridge and no state (is its bridge running on this swarm?)".into()
        });
    };
    let age = h.received.elapsed().as_secs_f64();
    if age > stale_s {
        return Some(format!(
            "its state is {age:.1} s old (link to the autopilot lost?)"
        ));
    }
    let p = Vector3::from(h.state.position_enu_m);
    let d = (p - start).norm();
    if !ib.ready.contains(&(episode, i)) {
        return Some(format!(
            "its bridge has not reported ready: {} at ({:.1}, {:.1}, {:.1}), {d:.1} m from its start pose \
             (not armed / not in OFFBOARD or GUIDED / still flying there? see its bridge's log)",
            if h.state.flying { "flying" } else { "on the ground" },
            p.x,
            p.y,
            p.z
        ));
    }
    if d > START_TOLERANCE_M {
        return Some(format!(
            "reported ready but observed {d:.2} m from its start pose (wrong --origin-enu?)"
        ));
    }
    None
}

/// Runs every episode with externally flown vehicles.
pub fn serve(
    session: &zenoh::Session,
    keys: &Keys,
    scenario: &Scenario,
    args: &Args,
    shared: &Shared,
) -> anyhow::Result<RunOutcome> {
    let n = scenario.config.agents;
    let collected = Arc::new(Collected {
        inbox: Mutex::new(Inbox::default()),
    });
    let c2 = Arc::clone(&collected);
    let _states = session
        .declare_subscriber(keys.cell_state_all())
        .allowed_origin(Locality::Remote)
        .callback(move |s| {
            let Ok(b) = StateBatchMsg::decode(&s.payload().to_bytes()) else {
                return;
            };
            let now = Instant::now();
            let mut ib = c2.lock();
            for st in b.states {
                if (st.id as usize) < n {
                    ib.latest.insert(
                        st.id,
                        Heard {
                            state: st,
                            received: now,
                        },
                    );
                }
            }
        })
        .wait_sync()?;
    let c2 = Arc::clone(&collected);
    let k2 = keys.clone();
    let _events = session
        .declare_subscriber(keys.event_all())
        .allowed_origin(Locality::Remote)
        .callback(move |s| {
            let Ok(e) = EventMsg::decode(&s.payload().to_bytes()) else {
                return;
            };
            if k2.parse_uav_id(s.key_expr().as_str()) != Some(e.id) || e.id as usize >= n {
                return;
            }
            let mut ib = c2.lock();
            match e.kind {
                EventKindMsg::Ready => {
                    ib.ready.insert((e.episode, e.id));
                }
                EventKindMsg::Failsafe | EventKindMsg::AgentRejoined | EventKindMsg::LinkLost => {
                    ib.bridge_events.push((e.id, e.kind));
                }
                _ => {}
            }
        })
        .wait_sync()?;
    let c2 = Arc::clone(&collected);
    let k2 = keys.clone();
    let _bridges = session
        .liveliness()
        .declare_subscriber(keys.alive_all(Role::Bridge))
        .history(true)
        .callback(move |s| {
            if let Some((Role::Bridge, id)) = k2.parse_alive(s.key_expr().as_str()) {
                let mut ib = c2.lock();
                match s.kind() {
                    SampleKind::Put => ib.bridges.insert(id),
                    SampleKind::Delete => ib.bridges.remove(&id),
                };
            }
        })
        .wait_sync()?;

    let period = Duration::from_secs_f64(scenario.control_dt_s());
    let stale_s = args.agent_timeout_s;
    let mut results = Vec::with_capacity(args.episodes);
    let mut total_ticks = 0u64;
    let mut missed = 0u64;
    let mut failsafes = 0usize;
    let mut windows = Vec::new();
    let mut not_ready_report = Vec::new();
    let t_run = Instant::now();
    let mut recording =
        crate::sim::Recording::open(args, scenario, "sim-server --vehicles external")?;
    let mut tick_pub = TickPublishers::new(session, keys, true);
    for ep in 0..args.episodes {
        let episode = ep as u32;
        let seed = episode_seed(args.seed, ep as u64);
        let mut env = Env::new(scenario, seed);
        let starts = env.world().starts.clone();
        shared.lock().episode = episode;
        publish_mission(session, keys, shared, scenario, episode, seed, false)?;
        collected.lock().bridge_events.clear();

        // Wait until every drone is at its start pose, holding (or the timeout).
        let deadline = Instant::now() + Duration::from_secs_f64(args.ready_timeout_s);
        let mut last_note = Instant::now();
        let reasons: Vec<Option<String>> = loop {
            let reasons: Vec<Option<String>> = {
                let ib = collected.lock();
                (0..n)
                    .map(|i| not_ready(&ib, i as u32, episode, &starts[i], stale_s))
                    .collect()
            };
            let waiting = reasons.iter().filter(|r| r.is_some()).count();
            if waiting == 0 || Instant::now() >= deadline {
                break reasons;
            }
            if last_note.elapsed() >= Duration::from_secs(10) {
                eprintln!(
                    "sim-server: episode {ep}: {} of {n} vehicles at their start poses",
                    n - waiting
                );
                last_note = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut runtime_events: Vec<Event> = Vec::new();
        for (i, r) in reasons.iter().enumerate() {
            if let Some(why) = r {
                eprintln!("sim-server: episode {ep}: drone {i} sits this episode out: {why}");
                not_ready_report.push(serde_json::json!({"episode": ep, "id": i, "reason": why}));
                env.land(i);
                command(session, keys, i as u32, CommandKindMsg::Hold);
            }
        }
        let sat_out: Vec<usize> = (0..n).filter(|&i| reasons[i].is_some()).collect();
        let ready = reasons.iter().filter(|r| r.is_none()).count();
        eprintln!("sim-server: episode {ep}: starting with {ready} of {n} vehicles");

        let mut traj =
            (args.out.is_some() && ep == 0).then(|| Trajectory::new(5, scenario.control_dt_s()));
        let t0 = wire::unix_now_s();
        let mut rec = recording.episode(scenario, ep, args.record_every);
        // Tick 0: the observed start states, published with the first running clock.
        {
            let now_unix = wire::unix_now_s();
            let ib = collected.lock();
            let seen: Vec<Option<QuadState>> = (0..n)
                .map(|i| {
                    ib.latest
                        .get(&(i as u32))
                        .map(|h| observed_state(&h.state, now_unix, scenario))
                })
                .collect();
            drop(ib);
            env.reset_observed(&seen);
            if let Some(r) = rec.as_mut() {
                r.start(&env, &sat_out, Some(&seen));
            }
        }
        if let Some(t) = traj.as_mut() {
            t.observe(&env);
        }
        let mut published_events = 0usize;
        let mut held = vec![false; n];
        let mut next = Instant::now();
        while !env.done() {
            tick_pub.publish_tick(&env, episode, ClockPhase::Running, false)?;
            crate::vehicle::serve::pace(&mut next, period, &mut missed);
            let k = env.tick();
            let now_unix = wire::unix_now_s();
            let (seen, bridge_events) = {
                let mut ib = collected.lock();
                let seen: Vec<Option<(QuadState, f64)>> = (0..n)
                    .map(|i| {
                        ib.latest.get(&(i as u32)).map(|h| {
                            (
                                observed_state(&h.state, now_unix, scenario),
                                h.received.elapsed().as_secs_f64(),
                            )
                        })
                    })
                    .collect();
                (seen, std::mem::take(&mut ib.bridge_events))
            };
            let flying: Vec<bool> = env.status().iter().map(|s| *s == Status::Flying).collect();
            let mut leave = Vec::new();
            for (i, s) in seen.iter().enumerate() {
                if !flying[i] {
                    continue;
                }
                let stale = s.as_ref().is_none_or(|(_, age)| *age > stale_s);
                if stale {
                    leave.push((i, "its state stopped coming".to_string()));
                }
            }
            for (id, kind) in &bridge_events {
                let i = *id as usize;
                if *kind == EventKindMsg::Failsafe && flying[i] {
                    leave.push((i, "its bridge went to failsafe (agent silent)".to_string()));
                }
            }
            let left: Vec<usize> = leave.iter().map(|(i, _)| *i).collect();
            for (i, why) in leave {
                if env.land(i) {
                    let p = env.states()[i].position_enu;
                    failsafes += 1;
                    eprintln!("sim-server: episode {ep}: drone {i} failsafe at tick {k}: {why}");
                    let e = runtime_event(k, i, EventKind::Failsafe, &p);
                    if let Some(r) = rec.as_mut() {
                        r.runtime_event(&e, scenario.control_dt_s());
                    }
                    runtime_events.push(e);
                }
            }
            let observed: Vec<Option<QuadState>> =
                seen.into_iter().map(|s| s.map(|(q, _)| q)).collect();
            env.step_observed(&observed);
            if let Some(r) = rec.as_mut() {
                r.tick(&env, Some(&observed), &left, &[], None);
            }
            total_ticks += 1;
            if let Some(t) = traj.as_mut() {
                t.observe(&env);
            }
            for (i, st) in env.status().iter().enumerate() {
                if !held[i] && matches!(st, Status::Arrived(_) | Status::Crashed(_)) {
                    held[i] = true;
                    command(session, keys, i as u32, CommandKindMsg::Hold);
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
        }
        tick_pub.publish_tick(&env, episode, ClockPhase::EpisodeEnd, false)?;
        windows.push([t0, wire::unix_now_s()]);
        let result = EpisodeResult::from_env(ep, &env, traj, &runtime_events);
        recording.end_episode(rec, &env, &result)?;
        results.push(result);
    }
    recording.finish()?;
    publish_shutdown(session, keys, args.episodes)?;
    let mut extra = BTreeMap::new();
    extra.insert("vehicles".to_string(), serde_json::json!("external"));
    extra.insert(
        "episode_windows_unix_s".to_string(),
        serde_json::json!(windows),
    );
    extra.insert("not_ready".to_string(), serde_json::json!(not_ready_report));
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

/// Blocking declaration helper (the loop runs on a blocking thread).
trait WaitSync<T> {
    fn wait_sync(self) -> anyhow::Result<T>;
}

impl<B, T> WaitSync<T> for B
where
    B: zenoh::Wait<To = zenoh::Result<T>>,
{
    fn wait_sync(self) -> anyhow::Result<T> {
        zenoh::Wait::wait(self).map_err(|e| anyhow!("zenoh declaration: {e}"))
    }
}
