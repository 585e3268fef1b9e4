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

/// What the decision thread talks to Zenoh with.
struct Io<'a> {
    session: &'a zenoh::Session,
    keys: &'a Keys,
    /// The callbacks' channel (new cell subscriptions feed it too).
    tx: mpsc::Sender<Inbound>,
    setpoint_key: String,
}

impl Io<'_> {
    fn publish(&self, m: &SetpointMsg) -> anyhow::Result<()> {
        self.session
            .put(self.setpoint_key.clone(), m.to_bytes())
            .encoding(wire::encoding())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow!("publishing the setpoint: {e}"))
    }

    fn subscribe_cells(&self, center: Option<(i32, i32)>) -> anyhow::Result<Vec<Subscriber<()>>> {
        let exprs: Vec<String> = match center {
            None => vec![self.keys.cell_state_all()],
            Some(c) => cells::block(c, 1)
                .into_iter()
                .map(|(x, y)| self.keys.cell_state(x, y))
                .collect(),
        };
        let mut subs = Vec::with_capacity(exprs.len());
        for e in exprs {
            let t = self.tx.clone();
            let s = self
                .session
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
}

impl Cells {
    /// Subscribes to the block around `center` (every cell when `None`), dropping the
    /// old subscriptions; nothing happens if it is the current one.
    fn move_to(&mut self, io: &Io<'_>, center: Option<(i32, i32)>) -> anyhow::Result<()> {
        if self.center != center || self.subs.is_empty() {
            self.subs = io.subscribe_cells(center)?;
            self.center = center;
        }
        Ok(())
    }
}

/// The decision thread's state: the mission, the cells it listens to, and what it has
/// heard (the latest batch per cell, tick-tagged; its own scan; in real time the
/// latest state per drone).
struct Decider<'a> {
    me: u32,
    args: &'a Args,
    io: Io<'a>,
    cells: Cells,
    flight: Option<Flight>,
    batches: BTreeMap<(i32, i32), StateBatchMsg>,
    scan: Option<(ScanMsg, Instant)>,
    latest: BTreeMap<u32, Latest>,
    stale: std::time::Duration,
    /// Seconds from each clock to its setpoint being put.
    latencies: Vec<f64>,
}

impl<'a> Decider<'a> {
    fn new(io: Io<'a>, args: &'a Args) -> anyhow::Result<Self> {
        let mut cells = Cells {
            center: None,
            subs: Vec::new(),
        };
        cells.move_to(&io, None)?;
        Ok(Self {
            me: args.id,
            args,
            io,
            cells,
            flight: None,
            batches: BTreeMap::new(),
            scan: None,
            latest: BTreeMap::new(),
            stale: std::time::Duration::from_secs_f64(args.stale_s),
            latencies: Vec::new(),
        })
    }

    /// A new mission: build its scenario and controller, listen around the drone's
    /// start cell, forget what was heard, answer READY.
    fn start_mission(&mut self, m: &MissionMsg) -> anyhow::Result<()> {
        let me = self.me;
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
        let controller = policy_infer::controller::by_name(&self.args.controller, &scenario)
            .map_err(|e| anyhow!("--controller {}: {e}", self.args.controller))?;
        // Our own start cell: where the episode's drones start is part of the
        // mission (the drone knows where it is before take-off).
        let start = Env::world_of(&scenario, m.episode_seed).starts[me as usize];
        let side = scenario.config.sensing.d_com_m;
        self.cells
            .move_to(&self.io, Some(cells::cell_of(start.x, start.y, side)))?;
        self.batches.clear();
        self.latest.clear();
        self.scan = None;
        let observer = HeardObserver::new(me as usize, &scenario, m.episode_seed);
        self.flight = Some(Flight {
            episode: m.episode,
            lockstep: m.lockstep,
            observer: if m.lockstep {
                observer
            } else {
                observer.with_hold_tolerance(HOLD_TOLERANCE_M)
            },
            scenario,
            controller,
        });
        self.io.publish(&SetpointMsg {
            episode: m.episode,
            tick: wire::READY_TICK,
            id: me,
            setpoint: SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::FollowVelocity,
            },
        })
    }

    /// Keeps a state batch if it is the newest of its cell (and, in real time, each
    /// drone's state in it).
    fn take_batch(&mut self, b: StateBatchMsg) {
        // The per-drone latest states serve real-time missions only.
        if self.flight.as_ref().is_some_and(|f| !f.lockstep) {
            record_latest(&mut self.latest, &b, Instant::now(), self.stale);
        }
        let newer = self.batches.get(&b.cell).is_none_or(|old| {
            (old.episode, old.tick) <= (b.episode, b.tick) || old.episode != b.episode
        });
        if newer {
            self.batches.insert(b.cell, b);
        }
    }

    /// One running clock tick: the states it decides on, its own among them, its
    /// rays, the observation and the controller's action; the cell subscriptions
    /// follow the drone before the setpoint is put (see the crate docs).
    fn decide(&mut self, c: &ClockMsg) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let Some(f) = self.flight.as_mut().filter(|f| f.episode == c.episode) else {
            return Ok(());
        };
        let k = c.tick;
        let current: Vec<&DroneStateMsg> = if f.lockstep {
            lockstep_states(&self.batches, c.episode, k)
        } else {
            // Real time: the newest state of each drone, if fresh (the sim-server's
            // batches or bridges' batches of one).
            fresh_states(&self.latest, c.episode, t0, self.stale)
        };
        let Some(own) = current.iter().find(|s| s.id == self.me).copied() else {
            // Not found where we looked (we joined late or moved far): look everywhere
            // until we find ourselves.
            return self.cells.move_to(&self.io, None);
        };
        if !own.flying {
            return Ok(());
        }
        let rays = match &self.scan {
            Some((s, at))
                if s.episode == c.episode
                    && (s.tick == k || (!f.lockstep && t0 - *at <= self.stale)) =>
            {
                Some(s.rays_m.as_slice())
            }
            _ => None,
        };
        let o = observe(&mut f.observer, k, own, &current, rays);
        let mut a = [Action::default()];
        f.controller.act(std::slice::from_ref(&o), &mut a);
        let [x, y, _] = own.position_enu_m;
        let cell = cells::cell_of(x, y, f.scenario.config.sensing.d_com_m);
        self.cells.move_to(&self.io, Some(cell))?;
        let v = a[0].velocity_enu;
        self.io.publish(&SetpointMsg {
            episode: c.episode,
            tick: k,
            id: self.me,
            setpoint: SetpointKindMsg::Velocity {
                velocity_enu_m_s: [v.x, v.y, v.z],
                yaw: YawMsg::FollowVelocity,
            },
        })?;
        self.latencies.push(t0.elapsed().as_secs_f64());
        Ok(())
    }

    /// Prints the decision latencies' p50 and p99 (stderr).
    fn report_latencies(&mut self) {
        let l = &mut self.latencies;
        if l.is_empty() {
            return;
        }
        l.sort_by(f64::total_cmp);
        let q = |x: f64| l[((l.len() - 1) as f64 * x).round() as usize] * 1e6;
        eprintln!(
            "agent {}: {} decisions, decision latency p50 {:.1} µs, p99 {:.1} µs",
            self.me,
            l.len(),
            q(0.5),
            q(0.99)
        );
    }
}

fn decide_loop(
    session: &zenoh::Session,
    keys: &Keys,
    args: &Args,
    rx: mpsc::Receiver<Inbound>,
    tx: mpsc::Sender<Inbound>,
) -> anyhow::Result<()> {
    let io = Io {
        session,
        keys,
        tx,
        setpoint_key: keys.setpoint(args.id),
    };
    let mut d = Decider::new(io, args)?;
    while let Ok(msg) = rx.recv() {
        match msg {
            Inbound::Mission(m) => d.start_mission(&m)?,
            Inbound::Batch(b) => d.take_batch(b),
            Inbound::Scan(s) => d.scan = Some((s, Instant::now())),
            Inbound::Clock(c) => match c.phase {
                ClockPhase::Shutdown => break,
                ClockPhase::EpisodeEnd => {}
                ClockPhase::Running => d.decide(&c)?,
            },
        }
    }
    d.report_latencies();
    Ok(())
}
