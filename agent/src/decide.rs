//! The agent's loop. The data path runs in Zenoh's callbacks: a state batch, a
//! scan or a clock is handled where it arrives (one receive thread per link, so
//! messages keep their arrival order), and a tick's setpoint is decided and put from
//! the clock's callback, with no hop to another thread. What may not run in a
//! callback, because it declares subscriptions, runs on the control thread: a new
//! mission (its scenario, controller and start cells), and a move of the cell
//! subscriptions, after which the control thread puts that tick's setpoint, so the
//! new subscriptions are in place before the server hears it (see the crate docs).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{mpsc, Arc, Mutex, MutexGuard};
use std::time::Instant;

use anyhow::{anyhow, Context};
use flock::controllers::{Action, Controller};
use flock::env::Env;
use flock::scenario::Scenario;
use wire::{
    cells, ClockMsg, ClockPhase, DroneStateMsg, Keys, MissionMsg, Role, ScanMsg, SessionOptions,
    SetpointKindMsg, SetpointMsg, StateBatchMsg, ViewMsg, WireMsg, YawMsg,
};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::Wait;

use crate::observe::{
    fresh_states, lockstep_states, observe, record_latest, record_states, HeardObserver, Latest,
};
use crate::Args;

/// Real time (real vehicles): how far beyond the goal radius a drone heard holding
/// still counts as arrived (`flock::neighbours::HeardObserver::with_hold_tolerance`).
const HOLD_TOLERANCE_M: f64 = 1.0;

/// Where the cell subscriptions are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Listen {
    /// Every cell, until the drone has found itself.
    All,
    /// The 3 × 3 block around a cell.
    Block((i32, i32)),
    /// None: the server publishes the drone's view.
    Off,
}

/// What the callbacks hand to the control thread.
enum Control {
    /// A new mission's flight is in place: listen to `to` (its start cells), then
    /// put `ready`.
    Ready {
        to: Listen,
        ready: SetpointMsg,
    },
    /// Move the cell subscriptions to `to`, then put `then` (a tick's setpoint,
    /// decided at `t0`).
    Move {
        to: Listen,
        then: Option<(SetpointMsg, Instant)>,
    },
    /// A callback failed (publishing): the agent stops with this error.
    Failed(String),
    Shutdown,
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
    let (ctl, rx) = mpsc::channel::<Control>();
    let publisher = session
        .declare_publisher(keys.setpoint(args.id))
        .encoding(wire::encoding())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow!("declaring the setpoint publisher: {e}"))?;
    let shared = Arc::new(Mutex::new(Decider::new(&args, publisher, ctl.clone())));

    let d = Arc::clone(&shared);
    let _mission_sub = session
        .declare_subscriber(keys.mission())
        .callback(move |s| match MissionMsg::decode(&s.payload().to_bytes()) {
            Ok(m) => lock(&d).on_mission(&m),
            Err(e) => eprintln!("agent: bad mission message: {e}"),
        })
        .await
        .map_err(|e| anyhow!("subscribing to the mission: {e}"))?;
    let d = Arc::clone(&shared);
    let _clock_sub = session
        .declare_subscriber(keys.clock())
        .callback(move |s| match ClockMsg::decode(&s.payload().to_bytes()) {
            Ok(c) => lock(&d).on_clock(&c),
            Err(e) => eprintln!("agent: bad clock message: {e}"),
        })
        .await
        .map_err(|e| anyhow!("subscribing to the clock: {e}"))?;
    let d = Arc::clone(&shared);
    let _view_sub = session
        .declare_subscriber(keys.view(args.id))
        .callback(move |s| match ViewMsg::decode(&s.payload().to_bytes()) {
            Ok(v) => lock(&d).take_view(v),
            Err(e) => eprintln!("agent: bad view message: {e}"),
        })
        .await
        .map_err(|e| anyhow!("subscribing to the view: {e}"))?;
    let d = Arc::clone(&shared);
    let _scan_sub = session
        .declare_subscriber(keys.scan(args.id))
        .callback(move |s| match ScanMsg::decode(&s.payload().to_bytes()) {
            Ok(m) => lock(&d).scan = Some((m, Instant::now())),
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
                    lock(&shared).on_mission(&m);
                }
            }
        }
    }
    drop(ctl);
    let sess = session.clone();
    let res = tokio::task::spawn_blocking(move || control_loop(&sess, &keys, &shared, rx))
        .await
        .context("control thread panicked")?;
    session
        .close()
        .await
        .map_err(|e| anyhow!("closing the zenoh session: {e}"))?;
    res
}

fn lock(d: &Mutex<Decider>) -> MutexGuard<'_, Decider> {
    d.lock().unwrap_or_else(|e| e.into_inner())
}

fn publish(p: &Publisher<'static>, m: &SetpointMsg) -> anyhow::Result<()> {
    p.put(m.to_bytes())
        .wait()
        .map_err(|e| anyhow!("publishing the setpoint: {e}"))
}

/// What the decision callbacks share: the mission, what has been heard (the latest
/// batch per cell, tick-tagged; its own scan; or its view; in real time the latest
/// state per drone), and where the cell subscriptions are or have been asked to be.
struct Decider {
    me: u32,
    /// The `--controller` each mission builds.
    controller: String,
    publisher: Arc<Publisher<'static>>,
    ctl: mpsc::Sender<Control>,
    /// Where the subscriptions are, or the control thread was asked to move them to.
    center: Listen,
    flight: Option<Flight>,
    batches: BTreeMap<(i32, i32), StateBatchMsg>,
    scan: Option<(ScanMsg, Instant)>,
    /// The latest view of the flight's episode, when the server publishes views
    /// (the flight then decides on them alone and listens to no cell).
    view: Option<(ViewMsg, Instant)>,
    latest: BTreeMap<u32, Latest>,
    stale: std::time::Duration,
    /// Seconds from each clock to its setpoint being put.
    latencies: Vec<f64>,
}

impl Decider {
    fn new(args: &Args, publisher: Publisher<'static>, ctl: mpsc::Sender<Control>) -> Self {
        Self {
            me: args.id,
            controller: args.controller.clone(),
            publisher: Arc::new(publisher),
            ctl,
            center: Listen::All,
            flight: None,
            batches: BTreeMap::new(),
            scan: None,
            view: None,
            latest: BTreeMap::new(),
            stale: std::time::Duration::from_secs_f64(args.stale_s),
            latencies: Vec::new(),
        }
    }

    /// A mission (put on its key, or the reply to the query): its flight is built
    /// here, in arrival order with the ticks (a mission answered twice, by the put and
    /// the query, is taken twice before its first tick).
    fn on_mission(&mut self, m: &MissionMsg) {
        if let Err(e) = self.start_mission(m) {
            let _ = self.ctl.send(Control::Failed(format!("{e:#}")));
        }
    }

    /// A new mission: build its scenario and controller, forget what was heard, and
    /// have the control thread listen around the drone's start cell and answer READY.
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
        let controller = policy_infer::controller::by_name(&self.controller, &scenario)
            .map_err(|e| anyhow!("--controller {}: {e}", self.controller))?;
        // Our own start cell: where the episode's drones start is part of the
        // mission (the drone knows where it is before take-off).
        let start = Env::world_of(&scenario, m.episode_seed).starts[me as usize];
        let side = scenario.config.sensing.d_com_m;
        let center = Listen::Block(cells::cell_of(start.x, start.y, side));
        let observer = HeardObserver::new(me as usize, &scenario, m.episode_seed);
        self.batches.clear();
        self.latest.clear();
        self.scan = None;
        self.view = None;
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
        self.center = center;
        let ready = SetpointMsg {
            episode: m.episode,
            tick: wire::READY_TICK,
            id: me,
            setpoint: SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0; 3],
                yaw: YawMsg::FollowVelocity,
            },
        };
        let _ = self.ctl.send(Control::Ready { to: center, ready });
        Ok(())
    }

    /// A clock: decide on a running tick, stop on the shutdown clock.
    fn on_clock(&mut self, c: &ClockMsg) {
        match c.phase {
            ClockPhase::Shutdown => {
                let _ = self.ctl.send(Control::Shutdown);
            }
            ClockPhase::EpisodeEnd => {}
            ClockPhase::Running => {
                if let Err(e) = self.decide(c) {
                    let _ = self.ctl.send(Control::Failed(format!("{e:#}")));
                }
            }
        }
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

    /// Keeps a view of the flight's episode; the first one stops the cell
    /// subscriptions (the views carry what they did).
    fn take_view(&mut self, v: ViewMsg) {
        let Some(f) = self.flight.as_ref().filter(|f| f.episode == v.episode) else {
            return;
        };
        let now = Instant::now();
        if !f.lockstep {
            record_states(
                &mut self.latest,
                v.episode,
                v.tick,
                &v.states,
                now,
                self.stale,
            );
        }
        if self.center != Listen::Off {
            self.move_to(Listen::Off, None);
        }
        self.view = Some((v, now));
    }

    /// Asks the control thread to move the cell subscriptions (once per move).
    fn move_to(&mut self, to: Listen, then: Option<(SetpointMsg, Instant)>) {
        self.center = to;
        let _ = self.ctl.send(Control::Move { to, then });
    }

    /// One running clock tick: the states it decides on, its own among them, its
    /// rays, the observation and the controller's action. The setpoint is put here,
    /// or, when the drone has changed cell, by the control thread once the
    /// subscriptions have followed it.
    fn decide(&mut self, c: &ClockMsg) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let Some(f) = self.flight.as_mut().filter(|f| f.episode == c.episode) else {
            return Ok(());
        };
        let k = c.tick;
        let views = self.center == Listen::Off;
        let stale = self.stale;
        let lockstep = f.lockstep;
        // A view or scan counts if it is of this tick, or in real time fresh.
        let counts = |episode: u32, tick: u64, at: Instant| {
            episode == c.episode && (tick == k || (!lockstep && t0 - at <= stale))
        };
        let current: Vec<&DroneStateMsg> = if !f.lockstep {
            // Real time: the newest state of each drone, if fresh (the sim-server's
            // batches or views, or bridges' batches of one).
            fresh_states(&self.latest, c.episode, t0, self.stale)
        } else if views {
            match &self.view {
                Some((v, _)) if v.episode == c.episode && v.tick == k => v.states.iter().collect(),
                _ => Vec::new(),
            }
        } else {
            lockstep_states(&self.batches, c.episode, k)
        };
        let Some(own) = current.iter().find(|s| s.id == self.me).copied() else {
            // Not found where we looked (we joined late or moved far): look everywhere
            // until we find ourselves (a view always holds its drone).
            if !views && self.center != Listen::All {
                self.move_to(Listen::All, None);
            }
            return Ok(());
        };
        if !own.flying {
            return Ok(());
        }
        let rays = if views {
            match &self.view {
                Some((v, at)) if counts(v.episode, v.tick, *at) => Some(v.rays_m.as_slice()),
                _ => None,
            }
        } else {
            match &self.scan {
                Some((s, at)) if counts(s.episode, s.tick, *at) => Some(s.rays_m.as_slice()),
                _ => None,
            }
        };
        let o = observe(&mut f.observer, k, own, &current, rays);
        let mut a = [Action::default()];
        f.controller.act(std::slice::from_ref(&o), &mut a);
        let [x, y, _] = own.position_enu_m;
        let cell = cells::cell_of(x, y, f.scenario.config.sensing.d_com_m);
        let v = a[0].velocity_enu;
        let m = SetpointMsg {
            episode: c.episode,
            tick: k,
            id: self.me,
            setpoint: SetpointKindMsg::Velocity {
                velocity_enu_m_s: [v.x, v.y, v.z],
                yaw: YawMsg::FollowVelocity,
            },
        };
        if !views && self.center != Listen::Block(cell) {
            self.move_to(Listen::Block(cell), Some((m, t0)));
            return Ok(());
        }
        publish(&self.publisher, &m)?;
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

/// The control thread's side: the cell subscriptions it declares (never in a
/// callback) and what it needs to build a mission's flight.
struct ControlThread<'a> {
    session: &'a zenoh::Session,
    keys: &'a Keys,
    shared: &'a Arc<Mutex<Decider>>,
    /// Where `subs` listen (`None`: not subscribed yet).
    subs_center: Option<Listen>,
    subs: Vec<Subscriber<()>>,
}

impl ControlThread<'_> {
    /// Subscribes to the cells of `to`, then drops the old subscriptions; nothing
    /// happens if it is the current one. The lock is not held: a new subscription's
    /// callback takes it.
    fn move_to(&mut self, to: Listen) -> anyhow::Result<()> {
        if self.subs_center == Some(to) {
            return Ok(());
        }
        let exprs: Vec<String> = match to {
            Listen::All => vec![self.keys.cell_state_all()],
            Listen::Block(c) => cells::block(c, 1)
                .into_iter()
                .map(|(x, y)| self.keys.cell_state(x, y))
                .collect(),
            Listen::Off => Vec::new(),
        };
        let mut subs = Vec::with_capacity(exprs.len());
        for e in exprs {
            let d = Arc::clone(self.shared);
            let s = self
                .session
                .declare_subscriber(e.clone())
                .callback(
                    move |s| match StateBatchMsg::decode(&s.payload().to_bytes()) {
                        Ok(m) => lock(&d).take_batch(m),
                        Err(err) => eprintln!("agent: bad state batch: {err}"),
                    },
                )
                .wait()
                .map_err(|err| anyhow!("subscribing to {e}: {err}"))?;
            subs.push(s);
        }
        self.subs = subs;
        self.subs_center = Some(to);
        Ok(())
    }

    /// Listens to `to`, then answers READY: the subscriptions are in place before the
    /// server hears it, so the drone misses nothing of tick 0.
    fn ready(&mut self, to: Listen, ready: &SetpointMsg) -> anyhow::Result<()> {
        self.move_to(to)?;
        let publisher = Arc::clone(&lock(self.shared).publisher);
        publish(&publisher, ready)
    }

    /// Moves the subscriptions, then puts the setpoint decided before the move.
    fn follow(&mut self, to: Listen, then: Option<(SetpointMsg, Instant)>) -> anyhow::Result<()> {
        self.move_to(to)?;
        if let Some((m, t0)) = then {
            let publisher = Arc::clone(&lock(self.shared).publisher);
            publish(&publisher, &m)?;
            lock(self.shared).latencies.push(t0.elapsed().as_secs_f64());
        }
        Ok(())
    }
}

fn control_loop(
    session: &zenoh::Session,
    keys: &Keys,
    shared: &Arc<Mutex<Decider>>,
    rx: mpsc::Receiver<Control>,
) -> anyhow::Result<()> {
    let mut c = ControlThread {
        session,
        keys,
        shared,
        subs_center: None,
        subs: Vec::new(),
    };
    c.move_to(Listen::All)?;
    let res = loop {
        let Ok(msg) = rx.recv() else {
            break Ok(());
        };
        let step = match msg {
            Control::Ready { to, ready } => c.ready(to, &ready),
            Control::Move { to, then } => c.follow(to, then),
            Control::Failed(e) => Err(anyhow!(e)),
            Control::Shutdown => break Ok(()),
        };
        if let Err(e) = step {
            break Err(e);
        }
    };
    // The subscriptions go before the report: no callback holds the lock after.
    c.subs.clear();
    lock(shared).report_latencies();
    res
}
