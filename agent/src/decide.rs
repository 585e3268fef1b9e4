//! The agent's loop: Zenoh callbacks feed one channel (so messages keep their
//! arrival order); one thread builds observations, decides and publishes.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{anyhow, Context};
use flock::controllers::{Action, Controller};
use flock::env::Env;
use flock::scenario::Scenario;
use wire::{
    cells, ClockMsg, ClockPhase, DroneStateMsg, Keys, MissionMsg, Role, ScanMsg, SessionOptions,
    SetpointKindMsg, SetpointMsg, StateBatchMsg, WireMsg, YawMsg,
};
use zenoh::pubsub::Subscriber;
use zenoh::Wait;

use crate::observe::{
    fresh_states, lockstep_states, observe, record_latest, HeardObserver, Latest,
};
use crate::Args;

/// Real time (real vehicles): how far beyond the goal radius a drone heard holding
/// still counts as arrived (`flock::neighbours::HeardObserver::with_hold_tolerance`).
const HOLD_TOLERANCE_M: f64 = 1.0;

/// What the callbacks hand to the decision thread.
enum Inbound {
    Mission(Box<MissionMsg>),
    Batch(StateBatchMsg),
    Scan(ScanMsg),
    Clock(ClockMsg),
}

/// The current mission, ready to fly.
struct Flight {
    episode: u32,
    /// Lockstep: decide on the states of exactly the clock's tick. Real time: on the
    /// latest fresh state of each drone (see [`Latest`]).
    lockstep: bool,
    scenario: Scenario,
    observer: HeardObserver,
    controller: Box<dyn Controller>,
}

/// Cell subscriptions: either every cell (until the drone has found itself) or the
/// 3 × 3 block around its cell.
struct Cells {
    center: Option<(i32, i32)>,
    subs: Vec<Subscriber<()>>,
}

/// Runs the agent until the shutdown clock.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let keys =
        Keys::new(&args.prefix, &args.swarm).map_err(|e| anyhow!("--prefix/--swarm: {e}"))?;
    let opts = SessionOptions {
        mode: args.mode.parse().map_err(|e| anyhow!("--mode: {e}"))?,
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        config_file: args.zenoh_config.clone(),
    };
    let config = opts
        .to_config()
        .map_err(|e| anyhow!("zenoh configuration: {e}"))?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
    let (tx, rx) = mpsc::channel::<Inbound>();

    let t = tx.clone();
    let _mission_sub = session
        .declare_subscriber(keys.mission())
        .callback(move |s| match MissionMsg::decode(&s.payload().to_bytes()) {
            Ok(m) => {
                let _ = t.send(Inbound::Mission(Box::new(m)));
            }
            Err(e) => eprintln!("agent: bad mission message: {e}"),
        })
        .await
        .map_err(|e| anyhow!("subscribing to the mission: {e}"))?;
    let t = tx.clone();
    let _clock_sub = session
        .declare_subscriber(keys.clock())
        .callback(move |s| match ClockMsg::decode(&s.payload().to_bytes()) {
            Ok(m) => {
                let _ = t.send(Inbound::Clock(m));
            }
            Err(e) => eprintln!("agent: bad clock message: {e}"),
        })
        .await
        .map_err(|e| anyhow!("subscribing to the clock: {e}"))?;
    let t = tx.clone();
    let _scan_sub = session
        .declare_subscriber(keys.scan(args.id))
        .callback(move |s| match ScanMsg::decode(&s.payload().to_bytes()) {
            Ok(m) => {
                let _ = t.send(Inbound::Scan(m));
            }
            Err(e) => eprintln!("agent: bad scan message: {e}"),
        })
        .await
        .map_err(|e| anyhow!("subscribing to the scan: {e}"))?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive(Role::Agent, args.id))
        .await
        .map_err(|e| anyhow!("declaring the liveliness token: {e}"))?;
    // A server already running answers the mission query; a server that starts
    // later puts the mission on its key.
    if let Ok(replies) = session.get(keys.mission()).await {
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                if let Ok(m) = MissionMsg::decode(&s.payload().to_bytes()) {
                    let _ = tx.send(Inbound::Mission(Box::new(m)));
                }
            }
        }
    }
    let sess = session.clone();
    let res = tokio::task::spawn_blocking(move || decide_loop(&sess, &keys, &args, rx, tx))
        .await
        .context("decision thread panicked")?;
    session
        .close()
        .await
        .map_err(|e| anyhow!("closing the zenoh session: {e}"))?;
    res
}

fn subscribe_cells(
    session: &zenoh::Session,
    keys: &Keys,
    tx: &mpsc::Sender<Inbound>,
    center: Option<(i32, i32)>,
) -> anyhow::Result<Vec<Subscriber<()>>> {
    let exprs: Vec<String> = match center {
        None => vec![keys.cell_state_all()],
        Some(c) => cells::block(c, 1)
            .into_iter()
            .map(|(x, y)| keys.cell_state(x, y))
            .collect(),
    };
    let mut subs = Vec::with_capacity(exprs.len());
    for e in exprs {
        let t = tx.clone();
        let s = session
            .declare_subscriber(e.clone())
            .callback(
                move |s| match StateBatchMsg::decode(&s.payload().to_bytes()) {
                    Ok(m) => {
                        let _ = t.send(Inbound::Batch(m));
                    }
                    Err(err) => eprintln!("agent: bad state batch: {err}"),
                },
            )
            .wait()
            .map_err(|err| anyhow!("subscribing to {e}: {err}"))?;
        subs.push(s);
    }
    Ok(subs)
}

fn decide_loop(
    session: &zenoh::Session,
    keys: &Keys,
    args: &Args,
    rx: mpsc::Receiver<Inbound>,
    tx: mpsc::Sender<Inbound>,
) -> anyhow::Result<()> {
    let me = args.id;
    let mut flight: Option<Flight> = None;
    let mut cells = Cells {
        center: None,
        subs: subscribe_cells(session, keys, &tx, None)?,
    };
    // Latest batch per cell (tick-tagged), own scan, and the latest state per drone
    // (real time).
    let mut batches: BTreeMap<(i32, i32), StateBatchMsg> = BTreeMap::new();
    let mut scan: Option<(ScanMsg, Instant)> = None;
    let mut latest: BTreeMap<u32, Latest> = BTreeMap::new();
    let stale = std::time::Duration::from_secs_f64(args.stale_s);
    let mut latencies: Vec<f64> = Vec::new();
    let setpoint_key = keys.setpoint(me);
    let publish = |m: &SetpointMsg| -> anyhow::Result<()> {
        session
            .put(setpoint_key.clone(), m.to_bytes())
            .encoding(wire::encoding())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow!("publishing the setpoint: {e}"))
    };
    while let Ok(msg) = rx.recv() {
        match msg {
            Inbound::Mission(m) => {
                let scenario = Scenario::parse_with_airframe(
                    &m.scenario_toml,
                    &m.airframe_toml,
                    Path::new("<mission>"),
                )
                .map_err(|e| anyhow!("the mission's scenario is invalid: {e}"))?;
                if (me as usize) >= scenario.config.agents {
                    anyhow::bail!(
                        "--id {me} but the mission has {} drones",
                        scenario.config.agents
                    );
                }
                let controller = policy_infer::controller::by_name(&args.controller, &scenario)
                    .map_err(|e| anyhow!("--controller {}: {e}", args.controller))?;
                // Our own start cell: where the episode's drones start is part of the
                // mission (the drone knows where it is before take-off).
                let start = Env::world_of(&scenario, m.episode_seed).starts[me as usize];
                let side = scenario.config.sensing.d_com_m;
                let c = cells::cell_of(start.x, start.y, side);
                cells.subs = subscribe_cells(session, keys, &tx, Some(c))?;
                cells.center = Some(c);
                batches.clear();
                latest.clear();
                scan = None;
                flight = Some(Flight {
                    episode: m.episode,
                    lockstep: m.lockstep,
                    observer: if m.lockstep {
                        HeardObserver::new(me as usize, &scenario, m.episode_seed)
                    } else {
                        HeardObserver::new(me as usize, &scenario, m.episode_seed)
                            .with_hold_tolerance(HOLD_TOLERANCE_M)
                    },
                    scenario,
                    controller,
                });
                publish(&SetpointMsg {
                    episode: m.episode,
                    tick: wire::READY_TICK,
                    id: me,
                    setpoint: SetpointKindMsg::Velocity {
                        velocity_enu_m_s: [0.0; 3],
                        yaw: YawMsg::FollowVelocity,
                    },
                })?;
            }
            Inbound::Batch(b) => {
                let now = Instant::now();
                // The per-drone latest states serve real-time missions only.
                if flight.as_ref().is_some_and(|f| !f.lockstep) {
                    record_latest(&mut latest, &b, now, stale);
                }
                let newer = batches.get(&b.cell).is_none_or(|old| {
                    (old.episode, old.tick) <= (b.episode, b.tick) || old.episode != b.episode
                });
                if newer {
                    batches.insert(b.cell, b);
                }
            }
            Inbound::Scan(s) => scan = Some((s, Instant::now())),
            Inbound::Clock(c) => match c.phase {
                ClockPhase::Shutdown => break,
                ClockPhase::EpisodeEnd => {}
                ClockPhase::Running => {
                    let t0 = Instant::now();
                    let Some(f) = flight.as_mut().filter(|f| f.episode == c.episode) else {
                        continue;
                    };
                    let k = c.tick;
                    let current: Vec<&DroneStateMsg> = if f.lockstep {
                        lockstep_states(&batches, c.episode, k)
                    } else {
                        // Real time: the newest state of each drone, if fresh (the
                        // sim-server's batches or bridges' batches of one).
                        fresh_states(&latest, c.episode, t0, stale)
                    };
                    let Some(own) = current.iter().find(|s| s.id == me).copied() else {
                        // Not found where we looked (we joined late or moved far): look
                        // everywhere until we find ourselves.
                        if cells.center.is_some() {
                            cells.subs = subscribe_cells(session, keys, &tx, None)?;
                            cells.center = None;
                        }
                        continue;
                    };
                    if !own.flying {
                        continue;
                    }
                    let rays = match &scan {
                        Some((s, at))
                            if s.episode == c.episode
                                && (s.tick == k || (!f.lockstep && t0 - *at <= stale)) =>
                        {
                            Some(s.rays_m.as_slice())
                        }
                        _ => None,
                    };
                    let o = observe(&mut f.observer, k, own, &current, rays);
                    let mut a = [Action::default()];
                    f.controller.act(std::slice::from_ref(&o), &mut a);
                    // Move the cell subscriptions before answering (see the crate docs).
                    let [x, y, _] = own.position_enu_m;
                    let cell = cells::cell_of(x, y, f.scenario.config.sensing.d_com_m);
                    if cells.center != Some(cell) {
                        cells.subs = subscribe_cells(session, keys, &tx, Some(cell))?;
                        cells.center = Some(cell);
                    }
                    let v = a[0].velocity_enu;
                    publish(&SetpointMsg {
                        episode: c.episode,
                        tick: k,
                        id: me,
                        setpoint: SetpointKindMsg::Velocity {
                            velocity_enu_m_s: [v.x, v.y, v.z],
                            yaw: YawMsg::FollowVelocity,
                        },
                    })?;
                    latencies.push(t0.elapsed().as_secs_f64());
                }
            },
        }
    }
    if !latencies.is_empty() {
        latencies.sort_by(f64::total_cmp);
        let q = |x: f64| latencies[((latencies.len() - 1) as f64 * x).round() as usize] * 1e6;
        eprintln!(
            "agent {me}: {} decisions, decision latency p50 {:.1} µs, p99 {:.1} µs",
            latencies.len(),
            q(0.5),
            q(0.99)
        );
    }
    Ok(())
}
