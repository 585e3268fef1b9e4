//! Flight recordings: one MCAP file per run, in the formats the field's viewer reads.
//!
//! `trainer eval --record FILE.mcap` and `sim-server --record FILE.mcap` write every
//! episode of a run into one [MCAP](https://mcap.dev) file (lz4 chunks): Foxglove's
//! schemas in protobuf (`pb`: the schema records hold `FileDescriptorSet`s with
//! Foxglove's field names and numbers), Starling's own messages in JSON, and the per-tick
//! inputs in CBOR (MCAP's well-known binary encoding: exact floats without decimal
//! formatting on the tick path; a live view gets them as JSON).
//! The visual channels use Foxglove's well-known schemas, frames ENU with `world` as
//! the root, so Foxglove (or Lichtblick) shows the swarm among its obstacles with a 3D
//! panel and nothing else (`configs/foxglove/starling-layout.json` is such a layout):
//!
//! | topic | schema | when |
//! |---|---|---|
//! | `/world` | `foxglove.SceneUpdate` | each episode's start: obstacles (cylinders, cubes, full height), corridor segments (translucent boxes), goal sphere, start points |
//! | `/drones` | `foxglove.SceneUpdate` | the start and every tick at which a drone's status changed: per drone a sphere of its collision radius (blue flying, green arrived, red crashed, grey landed), its status as metadata; a flying drone's in its frame `drone_i`, frame-locked (it moves with `/tf`), one that stopped flying in `world` where it stopped |
//! | `/drones/vectors` | `foxglove.SceneUpdate` | every `--record-every` ticks (default 10 for `trainer eval`, 5 Hz at 50 Hz control; 5 for `sim-server`), the start and the last tick: per drone its velocity and its setpoint (segments 1 s long), its rays that hit something within d_scan, to the hit (a ray that sees nothing is not drawn), and its heard neighbours (lines) |
//! | `/tf` | `foxglove.FrameTransforms` | with `/drones/vectors`: `world` → `drone_i` of the flying drones, and of each that stopped flying once more, at its final pose |
//! | `/events` | `foxglove.Log` | each event (arrival, collision, corridor exit, failsafe, ...) |
//! | `/starling/episode` | `starling.Episode` | each episode's start: index, seed, the observed start states (external vehicles) and the drones that sat it out |
//! | `/starling/input` | `starling.TickInputs` (CBOR, no schema record: the channel's metadata `type`) | with each scene but the first, the ticks since the previous message, an array with one `starling.TickInput` per tick (a live view gets one JSON message per tick): what it stepped on, the velocity setpoints of every drone (`actions`: `trainer eval`, the model's own physics) or the exact states the model's detection ran on (`states`: the world server), the drones taken out by a failsafe before it, and those that touched down before it (`landed`, when any) |
//! | `/starling/metrics` | `starling.EpisodeMetrics` | each episode's end: the metrics the run reported |
//!
//! A metadata record `starling` holds the scenario and airframe TOML, the controller,
//! the root seed and which program wrote the file, so a recording is a complete record
//! of its run: [`replay`] rebuilds each episode's environment from the metadata and
//! steps it on the recorded actions ([`Env::step`]) or feeds it the recorded states
//! through [`Env::step_observed`] (the detection every run shares), which gives the
//! metrics, events and final positions of the run exactly; it checks them against
//! `/starling/metrics`. The inputs are CBOR floats (their bits) in `/starling/input` and
//! JSON numbers in Rust's shortest round-trip form in `/starling/episode` and
//! `/starling/metrics`, so what is read back is what was written, bit for bit; the
//! visual channels' doubles are exact too.
//!
//! Message log times: in `trainer eval`, simulated time with episode k starting at
//! k × (max_time_s + 10 s); in `sim-server`, UNIX time.
//!
//! The file is written as `FILE.mcap.partial` and renamed when finished: a run that
//! dies leaves no truncated file under the name asked for.
//!
//! [`live`] serves the same messages, as they are made, over the Foxglove WebSocket
//! protocol (`sim-server --foxglove`), with or without a file.
//!
//! [`vehicle`] is one vehicle's recording made by its MAVLink bridge (`bridge-mavlink
//! --record FILE.mcap`): its states, setpoints and log, beside the world server's.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context};
use flock::controllers::Action;
use flock::dynamics::QuadState;
use flock::env::{Env, Status};
use flock::episode::{EpisodeResult, Trajectory};
use flock::metrics::{EpisodeMetrics, Event, EventKind};
use flock::obs::ray_angle;
use flock::scenario::Scenario;
use flock::world::{Obstacle, World};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde_json::{json, Value};

mod cbor;
mod fox;
pub mod live;
mod pb;
mod schemas;
pub mod vehicle;

/// What a recording says about its run (the `starling` metadata record).
#[derive(Debug, Clone, PartialEq)]
pub struct RunMeta {
    /// Which program wrote it (`trainer eval`, `sim-server --vehicles external`, ...).
    pub source: String,
    /// Controller name.
    pub controller: String,
    /// Root seed.
    pub seed: u64,
}

/// The channels of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Topic {
    World,
    Drones,
    Vectors,
    Tf,
    Events,
    Episode,
    Input,
    Metrics,
}

/// The `starling` metadata's `format`: 2 since the visual channels are protobuf and a
/// tick of the model's physics records its actions; 3 since the drones' bodies
/// (`/drones`, frame-locked, sent when a status changes) and their vectors
/// (`/drones/vectors`, every `--record-every` ticks) are two channels. The `/starling/`
/// channels are those of format 2, which [`Recording::open`] still reads.
const FORMAT: &str = "starling-record 3";

/// Formats whose `/starling/` channels this build replays.
const READS: [&str; 2] = ["starling-record 2", FORMAT];

impl Topic {
    /// One of Foxglove's well-known schemas (protobuf), not Starling's own (JSON/CBOR).
    fn is_foxglove(self) -> bool {
        matches!(
            self,
            Topic::World | Topic::Drones | Topic::Vectors | Topic::Tf | Topic::Events
        )
    }
}

const TOPICS: [(Topic, &str, &str); 8] = [
    (Topic::World, "/world", "foxglove.SceneUpdate"),
    (Topic::Drones, "/drones", "foxglove.SceneUpdate"),
    (Topic::Vectors, "/drones/vectors", "foxglove.SceneUpdate"),
    (Topic::Tf, "/tf", "foxglove.FrameTransforms"),
    (Topic::Events, "/events", "foxglove.Log"),
    (Topic::Episode, "/starling/episode", "starling.Episode"),
    (Topic::Input, "/starling/input", "starling.TickInput"),
    (
        Topic::Metrics,
        "/starling/metrics",
        "starling.EpisodeMetrics",
    ),
];

/// The type of a `/starling/input` message (its channel's metadata `type`): an array of
/// `starling.TickInput`, the ticks since the previous message.
const TICK_INPUTS: &str = "starling.TickInputs";

/// A run of one episode's messages, in order ([`EpisodeRec::streamed`]); `last` ends
/// the episode.
#[derive(Debug)]
pub struct Part {
    episode: usize,
    msgs: Vec<(Topic, u64, Vec<u8>)>,
    last: bool,
}

/// One episode's messages, built where the episode runs (a worker thread in
/// `trainer eval`) and written by the [`Recorder`] (whole, or in parts as they are made:
/// [`EpisodeRec::streamed`]).
#[derive(Debug, Default)]
pub struct EpisodeRec {
    episode: usize,
    t0_ns: u64,
    dt_ns: u64,
    wall_clock: bool,
    every: u64,
    events_seen: usize,
    msgs: Vec<(Topic, u64, Vec<u8>)>,
    /// [`EpisodeRec::streamed`]: where the messages go as they are made, and after how
    /// many bytes held.
    stream: Option<(std::sync::mpsc::Sender<Part>, usize)>,
    held_bytes: usize,
    /// `--foxglove`: every message also goes out live.
    live: Option<live::Live>,
    /// Whether the messages are kept for the file (`false`: live only).
    drop_after_live: bool,
    /// The statuses of the last `/drones` message.
    bodies: Vec<Status>,
    /// The drones' frames, `drone_i`.
    ids: Vec<String>,
    /// The drones that no longer fly and whose final pose `/tf` has had.
    tf_done: Vec<bool>,
    /// The rays' points of the last scene (a buffer kept between scenes).
    rays: Vec<fox::V3>,
    /// The ticks' inputs not written yet (CBOR items), how many, the last one's time.
    inputs: (Vec<u8>, u64, u64),
}

fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A visual message built as JSON (a world scene, a log line), in protobuf. These are
/// this crate's own messages, which always fit their schema (`own_json_messages_fit_
/// their_schemas` checks each kind).
fn proto(schema: &str, v: &Value) -> Vec<u8> {
    pb::encode_json(schema, v).unwrap_or_default()
}

fn v3(v: &Vector3<f64>) -> Value {
    json!({"x": v.x, "y": v.y, "z": v.z})
}

fn quat(q: &UnitQuaternion<f64>) -> Value {
    json!({"x": q.i, "y": q.j, "z": q.k, "w": q.w})
}

fn pose(p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> Value {
    json!({"position": v3(p), "orientation": quat(q)})
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

fn yaw_q(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
}

/// One drone's exact state in `/starling/input` and `/starling/episode`.
#[derive(serde::Serialize)]
struct StateRec {
    p: [f64; 3],
    v: [f64; 3],
    q: [f64; 4],
    w: [f64; 3],
    r: [f64; 4],
}

fn state_rec(s: &QuadState) -> StateRec {
    let q = s.attitude.quaternion();
    StateRec {
        p: s.position_enu.into(),
        v: s.velocity_enu.into(),
        q: [q.w, q.i, q.j, q.k],
        w: s.angular_velocity_flu.into(),
        r: s.rotor_speed_rad_s,
    }
}

/// `/starling/input`: what the tick stepped on, one of `states` (observed vehicles, or
/// a server's physics) and `actions` (the model's own physics: the velocity setpoints
/// `Env::step` took, ENU m/s, one per drone: `null` for a drone that was no longer
/// flying, whose action `Env::step` ignores).
#[derive(serde::Serialize)]
struct TickInput<'a> {
    episode: usize,
    tick: u64,
    failsafe: &'a [usize],
    /// Drones that landed (touched down) before the step, not by a failsafe.
    #[serde(skip_serializing_if = "<[usize]>::is_empty")]
    landed: &'a [usize],
    #[serde(skip_serializing_if = "Option::is_none")]
    states: Option<Vec<Option<StateRec>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    actions: Option<Vec<Option<[f64; 3]>>>,
}

fn state_from_json(v: &Value, at: &str) -> anyhow::Result<QuadState> {
    let arr = |k: &str, n: usize| -> anyhow::Result<Vec<f64>> {
        let a = v[k]
            .as_array()
            .ok_or_else(|| anyhow!("{at}: state field `{k}` missing"))?;
        if a.len() != n {
            bail!(
                "{at}: state field `{k}` has {} numbers, expected {n}",
                a.len()
            );
        }
        a.iter()
            .map(|x| {
                x.as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| anyhow!("{at}: state field `{k}` holds a non-number"))
            })
            .collect()
    };
    let (p, vel, q, w, r) = (
        arr("p", 3)?,
        arr("v", 3)?,
        arr("q", 4)?,
        arr("w", 3)?,
        arr("r", 4)?,
    );
    Ok(QuadState {
        position_enu: Vector3::new(p[0], p[1], p[2]),
        velocity_enu: Vector3::new(vel[0], vel[1], vel[2]),
        attitude: UnitQuaternion::new_unchecked(Quaternion::new(q[0], q[1], q[2], q[3])),
        angular_velocity_flu: Vector3::new(w[0], w[1], w[2]),
        rotor_speed_rad_s: [r[0], r[1], r[2], r[3]],
    })
}

fn level(kind: &EventKind) -> u8 {
    match kind {
        EventKind::CollisionObstacle
        | EventKind::CollisionDrone(_)
        | EventKind::CollisionGround
        | EventKind::CollisionCeiling => 4,
        EventKind::LossOfSeparation(_) | EventKind::Failsafe | EventKind::Timeout => 3,
        _ => 2,
    }
}

/// The `/world` scene of an episode: everything static, replacing the last episode's.
fn world_scene(w: &World, ts: &Value) -> Value {
    let h = w.ceiling_m;
    let grey = color(0.55, 0.55, 0.6, 1.0);
    let mut cylinders = Vec::new();
    let mut cubes = Vec::new();
    for o in &w.obstacles {
        match *o {
            Obstacle::Cylinder { center, radius } => cylinders.push(json!({
                "pose": pose(&Vector3::new(center.x, center.y, h / 2.0), &UnitQuaternion::identity()),
                "size": {"x": 2.0 * radius, "y": 2.0 * radius, "z": h},
                "bottom_scale": 1.0, "top_scale": 1.0, "color": grey,
            })),
            Obstacle::Box { center, half } => cubes.push(json!({
                "pose": pose(&Vector3::new(center.x, center.y, h / 2.0), &UnitQuaternion::identity()),
                "size": {"x": 2.0 * half.x, "y": 2.0 * half.y, "z": h},
                "color": grey,
            })),
        }
    }
    let c = &w.corridor;
    let corridor: Vec<Value> = if c.enabled {
        c.segments
            .iter()
            .map(|s| {
                let mid = (s.a + s.b) / 2.0;
                json!({
                    "pose": pose(&mid, &yaw_q(s.dir_xy.y.atan2(s.dir_xy.x))),
                    "size": {"x": s.length_m, "y": 2.0 * c.half_width_m, "z": 2.0 * c.half_height_m},
                    "color": color(0.2, 0.6, 1.0, 0.08),
                })
            })
            .collect()
    } else {
        Vec::new()
    };
    let d = 2.0 * w.goal_radius_m;
    let mut spheres = vec![json!({
        "pose": pose(&w.goal, &UnitQuaternion::identity()),
        "size": {"x": d, "y": d, "z": d},
        "color": color(0.1, 0.8, 0.2, 0.25),
    })];
    spheres.extend(w.starts.iter().map(|p| {
        json!({
            "pose": pose(p, &UnitQuaternion::identity()),
            "size": {"x": 0.2, "y": 0.2, "z": 0.2},
            "color": color(1.0, 0.8, 0.1, 1.0),
        })
    }));
    let entity = |id: &str, key: &str, prims: Vec<Value>| {
        let mut e = json!({
            "timestamp": ts, "frame_id": "world", "id": id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        });
        e[key] = Value::Array(prims);
        e
    };
    let mut obstacles = entity("obstacles", "cylinders", cylinders);
    obstacles["cubes"] = Value::Array(cubes);
    json!({
        "deletions": [{"timestamp": ts, "type": 1, "id": ""}],
        "entities": [
            obstacles,
            entity("corridor", "cubes", corridor),
            entity("goal_and_starts", "spheres", spheres),
        ],
    })
}

impl EpisodeRec {
    /// An episode's recording. `t0_ns` is its start's log time; `wall_clock`: ticks are
    /// stamped with the real time of [`EpisodeRec::tick`] calls (sim-server), not with
    /// `t0_ns` + tick × control step (simulated time). The visual channels
    /// (`/drones/vectors`, `/tf`) get the start, every `every`-th tick and the last one;
    /// the bodies (`/drones`) the start and every status change; the inputs every tick.
    pub fn new(
        scenario: &Scenario,
        episode: usize,
        t0_ns: u64,
        wall_clock: bool,
        every: u64,
    ) -> Self {
        Self {
            episode,
            t0_ns,
            dt_ns: (scenario.control_dt_s() * 1e9).round() as u64,
            wall_clock,
            every: every.max(1),
            ..Self::default()
        }
    }

    /// The log time of episode `k` of a simulated-time run (`trainer eval`).
    pub fn sim_t0_ns(scenario: &Scenario, k: usize) -> u64 {
        ((scenario.config.max_time_s + 10.0) * 1e9).round() as u64 * k as u64
    }

    fn now_ns(&self, tick: u64) -> u64 {
        if self.wall_clock {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap_or_default();
            t.as_nanos() as u64
        } else {
            self.t0_ns + tick * self.dt_ns
        }
    }

    /// Also sends every message to `live` as it is made; with `keep` false nothing is
    /// kept for a file (a live view without `--record`).
    pub fn with_live(mut self, live: Option<live::Live>, keep: bool) -> Self {
        self.drop_after_live = live.is_some() && !keep;
        self.live = live;
        self
    }

    /// Hands the messages to `tx` in [`Part`]s of about `bytes` as they are made (the
    /// rest at [`EpisodeRec::close`]), for [`Recorder::write_parts`]: episodes flying in
    /// parallel are then written while they fly, not after.
    pub fn streamed(mut self, tx: std::sync::mpsc::Sender<Part>, bytes: usize) -> Self {
        self.stream = Some((tx, bytes.max(1)));
        self
    }

    /// The end of a streamed episode: its last messages go out. (A writer that stopped
    /// on an error reports it when it is joined.)
    pub fn close(&mut self) {
        self.flush_inputs();
        self.send(true);
    }

    fn send(&mut self, last: bool) {
        if let Some((tx, _)) = &self.stream {
            let _ = tx.send(Part {
                episode: self.episode,
                msgs: std::mem::take(&mut self.msgs),
                last,
            });
            self.held_bytes = 0;
        }
    }

    /// A message kept for the file.
    fn keep(&mut self, topic: Topic, t: u64, bytes: Vec<u8>) {
        self.held_bytes += bytes.len();
        self.msgs.push((topic, t, bytes));
        if self.stream.as_ref().is_some_and(|s| self.held_bytes >= s.1) {
            self.send(false);
        }
    }

    /// One message: to the live view, and kept for the file.
    fn emit(&mut self, topic: Topic, t: u64, bytes: Vec<u8>) {
        if let Some(l) = &self.live {
            l.publish(topic, t, &bytes);
        }
        if !self.drop_after_live {
            self.keep(topic, t, bytes);
        }
    }

    fn push(&mut self, topic: Topic, t: u64, v: &Value) {
        let bytes = match topic {
            Topic::World => proto("foxglove.SceneUpdate", v),
            Topic::Events => proto("foxglove.Log", v),
            // A Value always serialises.
            _ => serde_json::to_vec(v).unwrap_or_default(),
        };
        self.emit(topic, t, bytes);
    }

    /// The episode's start, after the environment was made (and, for external
    /// vehicles, after `sat_out` drones were landed and `reset` observed).
    pub fn start(&mut self, env: &Env, sat_out: &[usize], reset: Option<&[Option<QuadState>]>) {
        let t = self.now_ns(0);
        let ts = stamp(t);
        let scene = world_scene(env.world(), &ts);
        self.push(Topic::World, t, &scene);
        let reset = reset.map(|r| {
            r.iter()
                .map(|s| s.as_ref().map(state_rec))
                .collect::<Vec<_>>()
        });
        let ep = json!({
            "episode": self.episode, "seed": env.seed().to_string(),
            "sat_out": sat_out, "reset": reset,
        });
        self.push(Topic::Episode, t, &ep);
        self.visuals(env, None, t);
    }

    /// One tick, after the environment stepped: `observed` are the states it stepped
    /// on (`None`: the model's own physics, all of `env.states()`), `failsafe` the
    /// drones taken out by a failsafe before the step, `landed` those that touched
    /// down before it (a landing autopilot), `setpoints` the velocities commanded.
    pub fn tick(
        &mut self,
        env: &Env,
        observed: Option<&[Option<QuadState>]>,
        failsafe: &[usize],
        landed: &[usize],
        setpoints: Option<&[Vector3<f64>]>,
    ) {
        let k = env.tick();
        let t = self.now_ns(k);
        let states: Vec<Option<StateRec>> = match observed {
            Some(o) => o.iter().map(|s| s.as_ref().map(state_rec)).collect(),
            None => env.states().iter().map(|s| Some(state_rec(s))).collect(),
        };
        let input = TickInput {
            episode: self.episode,
            tick: k,
            failsafe,
            landed,
            states: Some(states),
            actions: None,
        };
        self.input(&input, t);
        if k % self.every == 0 || env.done() {
            self.flush_inputs();
            self.visuals(env, setpoints, t);
        } else {
            self.between(env, t);
        }
    }

    /// One tick of the model's own physics, after `env.step(actions)`: the actions are
    /// the input (a twentieth of the states' bytes), which [`replay`] steps again.
    pub fn tick_actions(&mut self, env: &Env, actions: &[Action]) {
        self.actions_tick(env, actions, &[], &[]);
    }

    /// A replayed tick ([`replay_to`]), after the environment stepped on its inputs.
    fn replayed(&mut self, env: &Env, t: &RecordedTick) {
        match &t.input {
            Stepped::States(o) => self.tick(env, Some(o), &t.failsafe, &t.landed, None),
            Stepped::Actions(a) => self.actions_tick(env, a, &t.failsafe, &t.landed),
        }
    }

    fn actions_tick(
        &mut self,
        env: &Env,
        actions: &[Action],
        failsafe: &[usize],
        landed: &[usize],
    ) {
        let k = env.tick();
        let t = self.now_ns(k);
        let input = TickInput {
            episode: self.episode,
            tick: k,
            failsafe,
            landed,
            states: None,
            // `bodies` still holds the statuses before this step.
            actions: Some(
                actions
                    .iter()
                    .enumerate()
                    .map(|(i, a)| {
                        self.bodies
                            .get(i)
                            .is_none_or(|s| *s == Status::Flying)
                            .then(|| a.velocity_enu.into())
                    })
                    .collect(),
            ),
        };
        self.input(&input, t);
        if k % self.every == 0 || env.done() {
            self.flush_inputs();
            let setpoints: Vec<Vector3<f64>> = actions.iter().map(|a| a.velocity_enu).collect();
            self.visuals(env, Some(&setpoints), t);
        } else {
            self.between(env, t);
        }
    }

    fn input(&mut self, input: &TickInput, t: u64) {
        // The file gets CBOR; a live view JSON (what Foxglove's WebSocket clients read).
        if let Some(l) = &self.live {
            // Plain data always serialises.
            l.publish(
                Topic::Input,
                t,
                &serde_json::to_vec(input).unwrap_or_default(),
            );
        }
        if !self.drop_after_live {
            cbor::put_tick_input(&mut self.inputs.0, input);
            self.inputs.1 += 1;
            self.inputs.2 = t;
        }
    }

    /// The inputs held since the last `/starling/input` message, as one (a CBOR array,
    /// at the log time of its last tick).
    fn flush_inputs(&mut self) {
        let (items, n, t) = std::mem::take(&mut self.inputs);
        if n > 0 {
            self.keep(Topic::Input, t, cbor::array(n, &items));
        }
        // The buffer is kept for the next ones.
        self.inputs.0 = items;
        self.inputs.0.clear();
    }

    fn visuals(&mut self, env: &Env, setpoints: Option<&[Vector3<f64>]>, t: u64) {
        use pb::Pb;
        let n = env.states().len();
        if self.ids.len() != n {
            self.ids = (0..n).map(|i| format!("drone_{i}")).collect();
            self.tf_done = vec![false; n];
        }
        // In /tf: the flying drones, and each other one once more, at its final pose.
        let in_tf: Vec<bool> = self.tf_done.iter().map(|d| !d).collect();
        for (d, st) in self.tf_done.iter_mut().zip(env.status()) {
            *d = *st != Status::Flying;
        }
        let (tf, scene) = drone_scene(env, &self.ids, &in_tf, setpoints, t, &mut self.rays);
        let tf = tf.encode();
        let scene = scene.encode();
        self.emit(Topic::Tf, t, tf);
        self.emit(Topic::Vectors, t, scene);
        self.bodies(env, t);
        self.events(env, t);
    }

    /// The bodies (`/drones`) at the episode's start and whenever a status changed.
    fn bodies(&mut self, env: &Env, t: u64) {
        use pb::Pb;
        if self.bodies.as_slice() != env.status() {
            self.bodies = env.status().to_vec();
            self.emit(Topic::Drones, t, drone_bodies(env, &self.ids, t).encode());
        }
    }

    /// Between visual ticks: the bodies if a status changed, and the events.
    fn between(&mut self, env: &Env, t: u64) {
        self.bodies(env, t);
        self.events(env, t);
    }

    fn events(&mut self, env: &Env, t: u64) {
        let dt = env.scenario().control_dt_s();
        let new: Vec<Event> = env.events()[self.events_seen..].to_vec();
        self.events_seen = env.events().len();
        for e in &new {
            self.log_event(e, dt, t);
        }
    }

    /// A runtime event (failsafe, agent rejoined) as a log message.
    pub fn runtime_event(&mut self, e: &Event, dt_s: f64) {
        let t = self.now_ns(e.tick);
        self.log_event(e, dt_s, t);
    }

    fn log_event(&mut self, e: &Event, dt_s: f64, t: u64) {
        let other = e
            .kind
            .other()
            .map_or(String::new(), |j| format!(" (drone {j})"));
        let msg = json!({
            "timestamp": stamp(t), "level": level(&e.kind),
            "message": format!(
                "episode {} tick {} ({:.2} s): drone {} {}{} at ({:.2}, {:.2}, {:.2})",
                self.episode, e.tick, e.tick as f64 * dt_s, e.agent, e.kind.name(), other,
                e.position_enu[0], e.position_enu[1], e.position_enu[2]
            ),
            "name": format!("drone_{}", e.agent), "file": "", "line": 0,
        });
        self.push(Topic::Events, t, &msg);
    }

    /// The episode's end: the metrics the run reports for it.
    pub fn end(&mut self, env: &Env, metrics: &EpisodeMetrics) {
        self.flush_inputs();
        let t = self.now_ns(env.tick());
        let m = json!({"episode": self.episode, "metrics": metrics});
        self.push(Topic::Metrics, t, &m);
    }
}

/// The colour of a drone's body by its status.
fn status_color(st: &Status) -> fox::Color {
    match st {
        Status::Flying => fox::Color::new(0.15, 0.45, 1.0, 1.0),
        Status::Arrived(_) => fox::Color::new(0.1, 0.8, 0.2, 1.0),
        Status::Crashed(_) => fox::Color::new(0.95, 0.1, 0.1, 1.0),
        Status::Landed(_) => fox::Color::new(0.5, 0.5, 0.5, 1.0),
    }
}

/// The drones' bodies at log time `t` (`/drones`): per drone a sphere of its collision
/// radius, sent again only when a status (its colour) changes, the status as metadata.
/// A flying drone's is in its own frame `drone_i`, frame-locked, so it moves with `/tf`;
/// one that no longer flies stands still, in `world` where it stopped (it leaves `/tf`).
fn drone_bodies<'a>(env: &Env, ids: &'a [String], t: u64) -> fox::SceneUpdate<'a> {
    use fox::*;
    use std::borrow::Cow;
    let ts = Time::of(t);
    let r = env.scenario().airframe.collision_radius_m();
    let entities = env
        .status()
        .iter()
        .enumerate()
        .zip(ids)
        .map(|((i, st), id)| {
            let flying = *st == Status::Flying;
            let at = if flying {
                Vector3::zeros()
            } else {
                env.states()[i].position_enu
            };
            Entity {
                timestamp: ts,
                frame_id: Cow::Borrowed(if flying { id.as_str() } else { "world" }),
                id: Cow::Borrowed(id.as_str()),
                lifetime: Time::default(),
                frame_locked: flying,
                metadata: Some(KeyValue {
                    key: "status",
                    // The tick of an arrival, crash or landing with it.
                    value: match st {
                        Status::Flying => Cow::Borrowed("Flying"),
                        _ => Cow::Owned(format!("{st:?}")),
                    },
                }),
                arrows: Vec::new(),
                // A sphere looks the same at any attitude.
                spheres: Some(Sphere {
                    pose: Pose::of(&at, &UnitQuaternion::identity()),
                    size: V3 {
                        x: 2.0 * r,
                        y: 2.0 * r,
                        z: 2.0 * r,
                    },
                    color: status_color(st),
                }),
                lines: Vec::new(),
            }
        })
        .collect();
    SceneUpdate {
        deletions: [],
        entities,
    }
}

/// The drones' transforms (`/tf`, those of `in_tf`) and vectors (`/drones/vectors`) at
/// log time `t`. The
/// vectors are one entity `vectors` in `world`, of the flying drones only (a drone that
/// arrived, crashed or landed is out of the world; its body shows it): velocity and
/// setpoint as segments 1 s long from the drone (two line lists), the rays that hit
/// something within d_scan, to the hit (one line per drone, from it), and a line to
/// each neighbour it heard (one indexed line list over the drones' positions: to the
/// neighbour's own position when the heard one is within 1 mm of it, else to the heard
/// position). Shared lists, not an entity per drone: a scene of 50 drones is half the
/// bytes.
fn drone_scene<'a>(
    env: &Env,
    ids: &'a [String],
    in_tf: &[bool],
    setpoints: Option<&[Vector3<f64>]>,
    t: u64,
    rays: &'a mut Vec<fox::V3>,
) -> (fox::FrameTransforms<'a>, fox::SceneUpdate<'a>) {
    use fox::*;
    use std::borrow::Cow;
    let ts = Time::of(t);

    let sc = env.scenario();
    let se = &sc.config.sensing;
    let fov = se.theta_scan_deg.to_radians();
    let states = env.states();
    let status = env.status();
    let n = states.len();
    let transforms = states
        .iter()
        .zip(ids)
        .zip(in_tf)
        .filter(|(_, in_tf)| **in_tf)
        .map(|((s, id), _)| FrameTransform {
            timestamp: ts,
            parent_frame_id: "world",
            child_frame_id: id,
            translation: V3::of(&s.position_enu),
            rotation: Q::of(&s.attitude),
        })
        .collect();
    // Each ray's direction from the heading (one sine and cosine per drone, not per ray).
    let offsets: Vec<(f64, f64)> = (0..se.rays)
        .map(|k| {
            let a = ray_angle(0.0, fov, se.rays, k);
            (a.cos(), a.sin())
        })
        .collect();
    let flying = |i: usize| status[i] == Status::Flying;
    let flyers = (0..n).filter(|&i| flying(i)).count();
    let mut velocity = Vec::with_capacity(2 * flyers);
    let mut setpoint = Vec::with_capacity(2 * flyers);
    // The links' vertices: the flying drones' positions, then heard positions that are
    // not a drone's own.
    let mut vertex = vec![u32::MAX; n];
    let mut link_pts = Vec::with_capacity(flyers);
    for (i, s) in states.iter().enumerate() {
        if flying(i) {
            vertex[i] = link_pts.len() as u32;
            link_pts.push(V3::of(&s.position_enu));
        }
    }
    let mut link_idx = Vec::new();
    // Each scanning drone's rays: its position and a range of `rays`.
    rays.clear();
    let mut scans = Vec::with_capacity(flyers);
    for (i, s) in states.iter().enumerate() {
        if !flying(i) {
            continue;
        }
        let p = s.position_enu;
        let segment = |to: &mut Vec<V3>, v: &Vector3<f64>| {
            let m = v.norm();
            if m.is_finite() && m > 1e-6 {
                to.push(V3::of(&p));
                to.push(V3::of(&(p + v)));
            }
        };
        segment(&mut velocity, &s.velocity_enu);
        if let Some(sp) = setpoints.and_then(|x| x.get(i)) {
            segment(&mut setpoint, sp);
        }
        let o = &env.observations()[i];
        let hits = o.rays_m.iter().filter(|d| **d < se.d_scan_m).count();
        if hits > 0 {
            let from = rays.len();
            let (sy, cy) = o.yaw_rad.sin_cos();
            for (d, (co, so)) in o.rays_m.iter().zip(&offsets) {
                if *d >= se.d_scan_m {
                    continue; // nothing within d_scan on this ray
                }
                rays.push(V3::ZERO);
                rays.push(V3 {
                    x: (cy * co - sy * so) * d,
                    y: (sy * co + cy * so) * d,
                    z: 0.0,
                });
            }
            scans.push((p, from..rays.len()));
        }
        for nb in &o.neighbours {
            let heard = p + nb.rel_position_enu;
            let own = states
                .get(nb.id)
                .filter(|q| vertex[nb.id] != u32::MAX && (q.position_enu - heard).norm() < 1e-3);
            let j = match own {
                Some(_) => vertex[nb.id],
                None => {
                    link_pts.push(V3::of(&heard));
                    link_pts.len() as u32 - 1
                }
            };
            link_idx.push(vertex[i]);
            link_idx.push(j);
        }
    }
    let rays: &'a [V3] = rays;
    let mut shared = Vec::with_capacity(3 + scans.len());
    if !velocity.is_empty() {
        shared.push(Line::list(velocity, 0.06, Color::new(0.15, 0.45, 1.0, 0.9)));
    }
    if !setpoint.is_empty() {
        shared.push(Line::list(setpoint, 0.06, Color::new(1.0, 0.55, 0.0, 0.9)));
    }
    if !link_idx.is_empty() {
        let mut l = Line::list(link_pts, 0.03, Color::new(0.2, 0.9, 0.9, 0.4));
        l.indices = link_idx;
        shared.push(l);
    }
    shared.extend(
        scans
            .into_iter()
            .map(|(p, r)| Line::at(&p, &rays[r], 0.02, Color::new(1.0, 0.2, 0.6, 0.5))),
    );
    (
        FrameTransforms { transforms },
        SceneUpdate {
            deletions: [],
            entities: vec![Entity {
                timestamp: ts,
                frame_id: Cow::Borrowed("world"),
                id: Cow::Borrowed("vectors"),
                lifetime: Time::default(),
                frame_locked: false,
                metadata: None,
                arrows: Vec::new(),
                spheres: None,
                lines: shared,
            }],
        },
    )
}

/// Writes a recording: [`Recorder::create`], then each episode's [`EpisodeRec`] in
/// order, then [`Recorder::finish`].
pub struct Recorder {
    w: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<Topic, u16>,
    seq: u32,
    partial: PathBuf,
    path: PathBuf,
}

/// How a recording's chunks are compressed (`--record-compression`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ChunkCompression {
    /// lz4 frames (the default).
    #[default]
    Lz4,
    /// Uncompressed chunks (as rosbag2 writes MCAP by default): twice the file, for
    /// about a third less of the recording's CPU time (lz4 and its frame checksum are
    /// the largest part of it).
    None,
}

impl std::str::FromStr for ChunkCompression {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "lz4" => Ok(Self::Lz4),
            other => Err(format!(
                "`{other}`: the chunk compression is `none` or `lz4`"
            )),
        }
    }
}

impl std::fmt::Display for ChunkCompression {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::Lz4 => "lz4",
        })
    }
}

impl Recorder {
    /// Starts `path` (written as `path.partial` until finished) for a run of `scenario`,
    /// its chunks compressed as `compression` says.
    pub fn create(
        path: &Path,
        scenario: &Scenario,
        meta: &RunMeta,
        compression: ChunkCompression,
    ) -> anyhow::Result<Self> {
        let partial = partial_path(path);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("--record: creating {}", dir.display()))?;
        }
        let f = File::create(&partial)
            .with_context(|| format!("--record: creating {}", partial.display()))?;
        let mut w = mcap::WriteOptions::new()
            .compression(match compression {
                ChunkCompression::None => None,
                ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
            })
            .profile("")
            .library(concat!("starling-record ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(f))
            .map_err(|e| anyhow!("--record {}: {e}", partial.display()))?;
        let mut channels = BTreeMap::new();
        for (topic, name, schema) in TOPICS {
            let cid = if topic == Topic::Input {
                // CBOR is self-describing: no schema record (MCAP's registry); the channel's
                // metadata names the message type: an array of `starling.TickInput`, the
                // ticks since the previous message.
                let md = BTreeMap::from([("type".to_string(), TICK_INPUTS.to_string())]);
                w.add_channel(0, name, "cbor", &md)
            } else if topic.is_foxglove() {
                let sid = w
                    .add_schema(schema, "protobuf", &pb::descriptor_set(schema))
                    .map_err(|e| anyhow!("--record: schema {schema}: {e}"))?;
                w.add_channel(sid, name, "protobuf", &BTreeMap::new())
            } else {
                let text = schemas::json_schema(schema);
                let sid = w
                    .add_schema(schema, "jsonschema", text.as_bytes())
                    .map_err(|e| anyhow!("--record: schema {schema}: {e}"))?;
                w.add_channel(sid, name, "json", &BTreeMap::new())
            }
            .map_err(|e| anyhow!("--record: channel {name}: {e}"))?;
            channels.insert(topic, cid);
        }
        let (scenario_toml, airframe_toml) = scenario.to_toml();
        let mut md = BTreeMap::new();
        md.insert("source".to_string(), meta.source.clone());
        md.insert("controller".to_string(), meta.controller.clone());
        md.insert("seed".to_string(), meta.seed.to_string());
        md.insert("scenario_toml".to_string(), scenario_toml);
        md.insert("airframe_toml".to_string(), airframe_toml);
        md.insert("format".to_string(), FORMAT.to_string());
        w.write_metadata(&mcap::records::Metadata {
            name: "starling".to_string(),
            metadata: md,
        })
        .map_err(|e| anyhow!("--record: metadata: {e}"))?;
        Ok(Self {
            w,
            channels,
            seq: 0,
            partial,
            path: path.to_path_buf(),
        })
    }

    /// Writes one episode's messages.
    pub fn write(&mut self, ep: EpisodeRec) -> anyhow::Result<()> {
        self.write_msgs(ep.msgs)
    }

    /// Writes the [`Part`]s of episodes flying in parallel as they come: the episodes
    /// interleave in the file, each one's messages in their order, each episode's log
    /// times in a range of their own (so a reader in log-time order, as Foxglove reads
    /// with the file's index, sees one episode after the other; [`Recording::open`]
    /// sorts them by index). Nothing waits in memory for a slower episode. Returns when
    /// every sender is gone; an episode left unfinished then is an error.
    pub fn write_parts(&mut self, rx: std::sync::mpsc::Receiver<Part>) -> anyhow::Result<()> {
        let mut open = std::collections::BTreeSet::new();
        for p in rx {
            if p.last {
                open.remove(&p.episode);
            } else {
                open.insert(p.episode);
            }
            self.write_msgs(p.msgs)?;
        }
        if let Some(e) = open.first() {
            bail!("--record: episode {e} never ended");
        }
        Ok(())
    }

    fn write_msgs(&mut self, msgs: Vec<(Topic, u64, Vec<u8>)>) -> anyhow::Result<()> {
        for (topic, t, bytes) in msgs {
            self.seq = self.seq.wrapping_add(1);
            let header = mcap::records::MessageHeader {
                channel_id: self.channels[&topic],
                sequence: self.seq,
                log_time: t,
                publish_time: t,
            };
            self.w
                .write_to_known_channel(&header, &bytes)
                .map_err(|e| anyhow!("--record {}: {e}", self.partial.display()))?;
        }
        Ok(())
    }

    /// Finishes the file and moves it to its name.
    pub fn finish(mut self) -> anyhow::Result<PathBuf> {
        self.w
            .finish()
            .map_err(|e| anyhow!("--record {}: {e}", self.partial.display()))?;
        drop(self.w);
        std::fs::rename(&self.partial, &self.path).with_context(|| {
            format!(
                "--record: moving {} to {}",
                self.partial.display(),
                self.path.display()
            )
        })?;
        Ok(self.path)
    }
}

/// A recording read back: its run and every episode's inputs and reported metrics.
#[derive(Debug)]
pub struct Recording {
    /// The run.
    pub meta: RunMeta,
    /// The scenario it flew (from the metadata).
    pub scenario: Scenario,
    /// The episodes, in order.
    pub episodes: Vec<RecordedEpisode>,
}

/// One recorded episode.
#[derive(Debug, Default)]
pub struct RecordedEpisode {
    /// Index within the run.
    pub index: usize,
    /// Episode seed.
    pub seed: u64,
    /// The log time of its start (ns).
    pub start_ns: u64,
    /// Drones landed before the episode started (not ready).
    pub sat_out: Vec<usize>,
    /// Observed start states (external vehicles).
    pub reset: Option<Vec<Option<QuadState>>>,
    /// Every tick's inputs, in order.
    pub ticks: Vec<RecordedTick>,
    /// The metrics the run reported (JSON).
    pub metrics: Option<Value>,
}

/// One tick's inputs read back.
#[derive(Debug)]
pub struct RecordedTick {
    /// Drones taken out by a failsafe before the step.
    pub failsafe: Vec<usize>,
    /// Drones that touched down before the step.
    pub landed: Vec<usize>,
    /// What the step took.
    pub input: Stepped,
}

/// What a recorded tick stepped on.
#[derive(Debug)]
pub enum Stepped {
    /// Observed states (`Env::step_observed`).
    States(Vec<Option<QuadState>>),
    /// Every drone's action (`Env::step`: the model's own physics).
    Actions(Vec<Action>),
}

fn actions(v: &Value, n: usize, at: &str) -> anyhow::Result<Vec<Action>> {
    let a = v
        .as_array()
        .filter(|a| a.len() == n)
        .ok_or_else(|| anyhow!("{at}: `actions` must hold one per drone ({n})"))?;
    a.iter()
        .enumerate()
        .map(|(i, x)| {
            if x.is_null() {
                // A drone no longer flying: `Env::step` ignores its action.
                return Ok(Action::default());
            }
            let c: Option<Vec<f64>> = x.as_array().filter(|c| c.len() == 3).and_then(|c| {
                c.iter()
                    .map(|x| x.as_f64().filter(|x| x.is_finite()))
                    .collect()
            });
            let c = c.ok_or_else(|| anyhow!("{at}: action {i} is not 3 finite numbers"))?;
            Ok(Action {
                velocity_enu: Vector3::new(c[0], c[1], c[2]),
            })
        })
        .collect()
}

fn ids(v: &Value, at: &str) -> anyhow::Result<Vec<usize>> {
    v.as_array()
        .ok_or_else(|| anyhow!("{at}: expected a list of drone ids"))?
        .iter()
        .map(|x| {
            x.as_u64()
                .map(|x| x as usize)
                .ok_or_else(|| anyhow!("{at}: a drone id is not a number"))
        })
        .collect()
}

fn states(v: &Value, n: usize, at: &str) -> anyhow::Result<Vec<Option<QuadState>>> {
    let a = v
        .as_array()
        .ok_or_else(|| anyhow!("{at}: `states` is not a list"))?;
    if a.len() != n {
        bail!("{at}: {} states for a {n}-drone scenario", a.len());
    }
    a.iter()
        .map(|s| {
            if s.is_null() {
                Ok(None)
            } else {
                state_from_json(s, at).map(Some)
            }
        })
        .collect()
}

impl Recording {
    /// Reads `path`.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let p = path.display();
        let summary = mcap::Summary::read(&bytes)
            .map_err(|e| anyhow!("{p}: not a readable MCAP file: {e}"))?
            .ok_or_else(|| anyhow!("{p}: no summary section (an unfinished recording?)"))?;
        let mut md = None;
        for idx in &summary.metadata_indexes {
            if idx.name == "starling" {
                let m =
                    mcap::read::metadata(&bytes, idx).map_err(|e| anyhow!("{p}: metadata: {e}"))?;
                md = Some(m.metadata);
            }
        }
        let md =
            md.ok_or_else(|| anyhow!("{p}: no `starling` metadata: not a Starling recording"))?;
        if md.get("format").map(String::as_str) == Some(vehicle::FORMAT) {
            bail!(
                "{p}: a vehicle's recording (bridge-mavlink, uav {}): it has no world to replay; \
                 open it in Foxglove, and replay the world server's recording (sim-server --record)",
                md.get("uav").map_or("?", String::as_str)
            );
        }
        match md.get("format").map(String::as_str) {
            Some(f) if READS.contains(&f) => {}
            f => bail!(
                "{p}: recorded in format {}; this build reads {} (record the run again)",
                f.map_or("(none)".to_string(), |f| format!("`{f}`")),
                READS.map(|r| format!("`{r}`")).join(" or ")
            ),
        }
        let get = |k: &str| {
            md.get(k)
                .cloned()
                .ok_or_else(|| anyhow!("{p}: metadata `{k}` missing"))
        };
        let scenario = Scenario::parse_with_airframe(
            &get("scenario_toml")?,
            &get("airframe_toml")?,
            Path::new("<recording>"),
        )
        .map_err(|e| anyhow!("{p}: the recorded scenario is invalid: {e}"))?;
        let meta = RunMeta {
            source: get("source")?,
            controller: get("controller")?,
            seed: get("seed")?
                .parse()
                .map_err(|e| anyhow!("{p}: metadata `seed`: {e}"))?,
        };
        let n = scenario.config.agents;
        // By index: `trainer eval` writes the parts of episodes flying in parallel as
        // they come, so episodes interleave in the file (each one's messages in order).
        let mut episodes: BTreeMap<usize, RecordedEpisode> = BTreeMap::new();
        let stream = mcap::MessageStream::new(&bytes).map_err(|e| anyhow!("{p}: {e}"))?;
        for m in stream {
            let m = m.map_err(|e| anyhow!("{p}: {e}"))?;
            let topic = m.channel.topic.as_str();
            if !topic.starts_with("/starling/") {
                continue;
            }
            let at = format!("{p}: {topic} message {}", m.sequence);
            let v: Value = if m.channel.message_encoding == "cbor" {
                ciborium::from_reader(&m.data[..]).map_err(|e| anyhow!("{at}: CBOR: {e}"))?
            } else {
                serde_json::from_slice(&m.data).map_err(|e| anyhow!("{at}: {e}"))?
            };
            // `/starling/input`: the ticks since the previous message (format 3), or one
            // tick (format 2).
            let items = match v {
                Value::Array(a) if topic == "/starling/input" => {
                    if a.is_empty() {
                        bail!("{at}: no ticks");
                    }
                    a
                }
                v => vec![v],
            };
            for (k, v) in items.iter().enumerate() {
                let at = if items.len() > 1 {
                    format!("{at}, tick {k} of it")
                } else {
                    at.clone()
                };
                let index = v["episode"]
                    .as_u64()
                    .ok_or_else(|| anyhow!("{at}: `episode` missing"))?
                    as usize;
                match topic {
                    "/starling/episode" => {
                        if episodes.contains_key(&index) {
                            bail!("{at}: episode {index} starts twice");
                        }
                        let seed = v["seed"]
                            .as_str()
                            .and_then(|s| s.parse().ok())
                            .ok_or_else(|| anyhow!("{at}: `seed` missing"))?;
                        let reset = if v["reset"].is_null() {
                            None
                        } else {
                            Some(states(&v["reset"], n, &at)?)
                        };
                        episodes.insert(
                            index,
                            RecordedEpisode {
                                index,
                                seed,
                                start_ns: m.log_time,
                                sat_out: ids(&v["sat_out"], &at)?,
                                reset,
                                ..RecordedEpisode::default()
                            },
                        );
                    }
                    "/starling/input" | "/starling/metrics" => {
                        let ep = episodes
                            .get_mut(&index)
                            .ok_or_else(|| anyhow!("{at}: episode {index} was never started"))?;
                        if topic == "/starling/input" {
                            let k = v["tick"]
                                .as_u64()
                                .ok_or_else(|| anyhow!("{at}: `tick` missing"))?;
                            if k != ep.ticks.len() as u64 + 1 {
                                bail!("{at}: tick {k} follows tick {}", ep.ticks.len());
                            }
                            let landed = match &v["landed"] {
                                Value::Null => Vec::new(),
                                l => ids(l, &at)?,
                            };
                            let input = match (&v["states"], &v["actions"]) {
                                (Value::Null, a @ Value::Array(_)) => {
                                    Stepped::Actions(actions(a, n, &at)?)
                                }
                                (s @ Value::Array(_), Value::Null) => {
                                    Stepped::States(states(s, n, &at)?)
                                }
                                _ => bail!("{at}: one of `states` and `actions` must be given"),
                            };
                            ep.ticks.push(RecordedTick {
                                failsafe: ids(&v["failsafe"], &at)?,
                                landed,
                                input,
                            });
                        } else {
                            ep.metrics = Some(v["metrics"].clone());
                        }
                    }
                    _ => {}
                }
            }
        }
        // Episodes 0, 1, ... with none missing.
        if let Some((k, _)) = episodes.iter().enumerate().find(|(k, (i, _))| *k != **i) {
            bail!("{p}: episode {k} is missing");
        }
        Ok(Self {
            meta,
            scenario,
            episodes: episodes.into_values().collect(),
        })
    }
}

/// Replays every episode of a recording through the model's detection: the results
/// the run had (metrics, events, final positions; episode 0's trajectory sampled every
/// 5 ticks, as runs record it for their plots). Fails if a replayed episode's metrics
/// differ from those the run recorded.
pub fn replay(rec: &Recording) -> anyhow::Result<Vec<EpisodeResult>> {
    let sc = &rec.scenario;
    let mut out = Vec::with_capacity(rec.episodes.len());
    for e in &rec.episodes {
        out.push(replay_episode(sc, e, None)?);
    }
    Ok(out)
}

/// How [`replay_to`] records the replay again.
#[derive(Debug, Clone, Copy)]
pub struct Rerecord<'a> {
    /// The new file.
    pub path: &'a Path,
    /// The scene and transforms every this many ticks (1: every tick).
    pub every: u64,
    /// The chunks' compression.
    pub compression: ChunkCompression,
}

/// [`replay`], recording the replayed episodes again into a new file with their scenes
/// and transforms every `to.every` ticks: a run recorded with few scenes (`--record-every
/// 10`) can be seen at every tick, as its inputs are all in the file. Each episode keeps
/// its start's log time; its ticks are stamped at that time plus tick × control step
/// (a wall-clock recording's ticks get their simulated times). The new file has the
/// same inputs and metrics, so it replays to the same results. Returns the results and
/// where the file went.
pub fn replay_to(
    rec: &Recording,
    to: Rerecord<'_>,
) -> anyhow::Result<(Vec<EpisodeResult>, PathBuf)> {
    let sc = &rec.scenario;
    let meta = RunMeta {
        source: format!("trainer replay (of {})", rec.meta.source),
        ..rec.meta.clone()
    };
    let mut recorder = Recorder::create(to.path, sc, &meta, to.compression)?;
    let (tx, rx) = std::sync::mpsc::channel::<Part>();
    let results = std::thread::scope(|scope| -> anyhow::Result<_> {
        let writer = scope.spawn(move || -> anyhow::Result<Recorder> {
            recorder.write_parts(rx)?;
            Ok(recorder)
        });
        let mut out = Vec::with_capacity(rec.episodes.len());
        let mut failed = None;
        for e in &rec.episodes {
            let r = EpisodeRec::new(sc, e.index, e.start_ns, false, to.every)
                .streamed(tx.clone(), PART_BYTES);
            match replay_episode(sc, e, Some(r)) {
                Ok(r) => out.push(r),
                Err(err) => {
                    failed = Some(err);
                    break;
                }
            }
        }
        drop(tx);
        let written = writer
            .join()
            .map_err(|_| anyhow!("--record: the writer thread panicked"))?;
        if let Some(e) = failed {
            return Err(e);
        }
        Ok((out, written?))
    });
    match results {
        Ok((out, recorder)) => Ok((out, recorder.finish()?)),
        Err(e) => {
            let _ = std::fs::remove_file(partial_path(to.path));
            Err(e)
        }
    }
}

/// Where a recording is written until it is finished: `<path>.partial`.
fn partial_path(path: &Path) -> PathBuf {
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    PathBuf::from(partial)
}

/// A streamed episode's messages go to the writer in parts of about this many bytes.
pub const PART_BYTES: usize = 1 << 20;

/// One episode of [`replay`], recorded again into `re` if given.
fn replay_episode(
    sc: &Scenario,
    e: &RecordedEpisode,
    mut re: Option<EpisodeRec>,
) -> anyhow::Result<EpisodeResult> {
    let mut env = Env::new(sc, e.seed);
    for &i in &e.sat_out {
        if i >= sc.config.agents {
            bail!(
                "episode {}: drone {i} sat out of a {}-drone scenario",
                e.index,
                sc.config.agents
            );
        }
        env.land(i);
    }
    if let Some(r) = &e.reset {
        env.reset_observed(r);
    }
    if let Some(r) = re.as_mut() {
        r.start(&env, &e.sat_out, e.reset.as_deref());
    }
    let mut traj = (e.index == 0).then(|| Trajectory::new(5, sc.control_dt_s()));
    if let Some(t) = traj.as_mut() {
        t.observe(&env);
    }
    let mut runtime = Vec::new();
    for tick in &e.ticks {
        let RecordedTick {
            failsafe,
            landed,
            input,
        } = tick;
        if env.done() {
            bail!(
                "episode {}: inputs recorded after the episode ended",
                e.index
            );
        }
        let k = env.tick();
        for &i in failsafe {
            if i >= sc.config.agents {
                bail!("episode {}: failsafe of drone {i}", e.index);
            }
            if env.land(i) {
                let p = env.states()[i].position_enu;
                let ev = Event {
                    tick: k,
                    agent: i,
                    kind: EventKind::Failsafe,
                    position_enu: [p.x, p.y, p.z],
                };
                if let Some(r) = re.as_mut() {
                    r.runtime_event(&ev, sc.control_dt_s());
                }
                runtime.push(ev);
            }
        }
        for &i in landed {
            if i >= sc.config.agents {
                bail!("episode {}: landing of drone {i}", e.index);
            }
            env.land(i);
        }
        match input {
            Stepped::States(observed) => env.step_observed(observed),
            Stepped::Actions(a) => env.step(a),
        }
        if let Some(r) = re.as_mut() {
            r.replayed(&env, tick);
        }
        if let Some(t) = traj.as_mut() {
            t.observe(&env);
        }
    }
    let r = EpisodeResult::from_env(e.index, &env, traj, &runtime);
    let got = serde_json::to_value(r.metrics)?;
    match &e.metrics {
        Some(m) if *m == got => {}
        Some(m) => bail!(
            "episode {}: the replayed metrics differ from the recorded ones:\nrecorded {m}\nreplayed {got}",
            e.index
        ),
        None => bail!("episode {}: no metrics recorded (an unfinished episode)", e.index),
    }
    if let Some(mut re) = re {
        re.end(&env, &r.metrics);
        re.close();
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// States written and read back are equal bit for bit, awkward decimals included
    /// (this needs serde_json's exact float parsing).
    #[test]
    fn a_state_round_trips_bit_for_bit() {
        let s = QuadState {
            position_enu: Vector3::new(0.1 + 0.2, -1e-300, 76.644_796_437_849_62),
            velocity_enu: Vector3::new(1.0 / 3.0, -0.0, 2.059_012_571_385_647_7),
            attitude: UnitQuaternion::from_euler_angles(0.1, -0.2, 2.9),
            angular_velocity_flu: Vector3::new(f64::MIN_POSITIVE, 1e17, -3.5),
            rotor_speed_rad_s: [612.345_678_901_234_5, 0.0, 1e-7, 999.999_999_999_999_9],
        };
        let text = serde_json::to_string(&state_rec(&s)).expect("serialise");
        let v: Value = serde_json::from_str(&text).expect("parse");
        let back = state_from_json(&v, "test").expect("state");
        let bits = |q: &QuadState| {
            let a = q.attitude.quaternion();
            [
                q.position_enu.as_slice(),
                q.velocity_enu.as_slice(),
                &[a.w, a.i, a.j, a.k],
                q.angular_velocity_flu.as_slice(),
                &q.rotor_speed_rad_s,
            ]
            .concat()
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>()
        };
        assert_eq!(bits(&back), bits(&s), "{text}");
    }

    /// A state with a missing or non-finite field is refused, naming the field.
    #[test]
    fn a_bad_state_is_refused_with_its_field() {
        let v: Value = serde_json::from_str(
            r#"{"p":[0,0,1],"v":[0,0,0],"q":[1,0,0,0],"w":[0,0,0],"r":[0,0,0]}"#,
        )
        .expect("parse");
        let e = state_from_json(&v, "here").expect_err("3 rotor speeds");
        assert!(e.to_string().contains("`r`"), "{e}");
        let v: Value = serde_json::from_str(r#"{"p":[0,0,"x"]}"#).expect("parse");
        let e = state_from_json(&v, "here").expect_err("not a number");
        assert!(e.to_string().contains("`p`"), "{e}");
    }

    /// The messages built as JSON (world scene, log lines) fit their protobuf schemas,
    /// and the hand-written encoding of the drones' scene and transforms equals the
    /// table-driven encoding of the same messages as JSON (two encoders, one wire).
    #[test]
    fn own_json_messages_fit_their_schemas() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/obstacles-5.toml");
        let sc = Scenario::load(&path).expect("scenario");
        let mut env = Env::new(&sc, 11);
        let mut rec = EpisodeRec::new(&sc, 0, 0, false, 1);
        rec.start(&env, &[], None);
        // Flown until some drone's rays hit an obstacle (so the scene has rays).
        let mut c = flock::controllers::by_name("vasarhelyi", &sc).expect("controller");
        let mut actions = vec![Action::default(); sc.config.agents];
        let d = sc.config.sensing.d_scan_m;
        let scanning = |env: &Env| {
            env.observations()
                .iter()
                .filter(|o| o.rays_m.iter().any(|r| *r < d))
                .count()
        };
        let mut ticks = 0;
        while ticks < 3 || scanning(&env) == 0 {
            c.act(env.observations(), &mut actions);
            env.step(&actions);
            rec.tick_actions(&env, &actions);
            ticks += 1;
            assert!(ticks < 2000 && !env.done(), "no obstacle seen");
        }
        let e = Event {
            tick: 3,
            agent: 1,
            kind: EventKind::Arrival,
            position_enu: [1.0, 2.0, 3.0],
        };
        rec.runtime_event(&e, 0.02);
        let world = world_scene(env.world(), &stamp(5));
        pb::encode_json("foxglove.SceneUpdate", &world).expect("world scene");
        let by_topic = |t: Topic| rec.msgs.iter().filter(move |m| m.0 == t).map(|m| &m.2);
        assert_eq!(by_topic(Topic::World).count(), 1);
        assert!(by_topic(Topic::World).all(|b| !b.is_empty()));
        assert!(by_topic(Topic::Events).all(|b| !b.is_empty()));
        assert_eq!(by_topic(Topic::Vectors).count(), ticks + 1);
        // Every drone still flies: the bodies were sent once, at the start.
        assert_eq!(env.flying(), sc.config.agents);
        assert_eq!(by_topic(Topic::Drones).count(), 1);
        // The last scene and transforms, and the bodies, again, through serde's JSON and
        // the table.
        use pb::Pb;
        let sp: Vec<Vector3<f64>> = actions.iter().map(|a| a.velocity_enu).collect();
        let mut rays = Vec::new();
        let all = vec![true; sc.config.agents];
        let (tf, scene) = drone_scene(
            &env,
            &rec.ids,
            &all,
            Some(&sp),
            rec.now_ns(env.tick()),
            &mut rays,
        );
        assert_eq!(Some(&tf.encode()), by_topic(Topic::Tf).next_back());
        assert_eq!(Some(&scene.encode()), by_topic(Topic::Vectors).next_back());
        let bodies = drone_bodies(&env, &rec.ids, rec.now_ns(0));
        assert_eq!(Some(&bodies.encode()), by_topic(Topic::Drones).next());
        assert_eq!(
            pb::encode_json(
                "foxglove.SceneUpdate",
                &serde_json::to_value(&bodies).expect("JSON")
            )
            .expect("bodies"),
            bodies.encode()
        );
        assert_eq!(
            pb::encode_json(
                "foxglove.FrameTransforms",
                &serde_json::to_value(&tf).expect("JSON")
            )
            .expect("tf"),
            tf.encode()
        );
        assert_eq!(
            pb::encode_json(
                "foxglove.SceneUpdate",
                &serde_json::to_value(&scene).expect("JSON")
            )
            .expect("scene"),
            scene.encode()
        );
        // Velocity, setpoint, the indexed links to neighbours, and one line of rays per
        // drone whose scan hit something.
        let lines = &scene.entities[0].lines;
        assert_eq!(lines.len(), 3 + scanning(&env));
        assert_eq!(lines.iter().filter(|l| !l.indices.is_empty()).count(), 1);
        let heard: usize = env.observations().iter().map(|o| o.neighbours.len()).sum();
        assert!(heard > 0, "neighbours heard");
        assert_eq!(lines[2].indices.len(), 2 * heard);
    }

    /// The hand-written CBOR of a tick's input decodes (with ciborium's decoder) to what
    /// serde writes for it, float bits included, in every shape: states with a missing
    /// drone, actions, failsafes and landings, counts past CBOR's one-byte forms.
    #[test]
    fn the_tick_input_cbor_is_what_serde_writes() {
        let s = QuadState {
            position_enu: Vector3::new(0.1 + 0.2, -1e-300, 76.644_796_437_849_62),
            velocity_enu: Vector3::new(1.0 / 3.0, -0.0, f64::MAX),
            attitude: UnitQuaternion::from_euler_angles(0.1, -0.2, 2.9),
            angular_velocity_flu: Vector3::new(f64::MIN_POSITIVE, 1e17, -3.5),
            rotor_speed_rad_s: [612.345_678_901_234_5, 0.0, 1e-7, 0.5],
        };
        let failsafe: Vec<usize> = (0..30).chain([300, 70_000]).collect();
        let many: Vec<Option<[f64; 3]>> = (0..300)
            .map(|i| (i % 7 != 3).then(|| [i as f64 * 0.1, -0.7, 1e-9]))
            .collect();
        let inputs = [
            TickInput {
                episode: 3,
                tick: 1,
                failsafe: &[],
                landed: &[],
                states: Some(vec![Some(state_rec(&s)), None, Some(state_rec(&s))]),
                actions: None,
            },
            TickInput {
                episode: 70_000,
                tick: 5_000_000_000,
                failsafe: &failsafe,
                landed: &[2, 24],
                states: None,
                actions: Some(many),
            },
        ];
        for t in &inputs {
            let bytes = cbor::tick_input(t);
            let got: Value = ciborium::from_reader(&bytes[..]).expect("CBOR");
            let want = serde_json::to_value(t).expect("JSON");
            // As text: shortest round-trip decimals, so -0.0 and 0.0 differ too.
            assert_eq!(got.to_string(), want.to_string());
        }
        // A scene's ticks in one message: an array of the ticks' maps.
        let items: Vec<u8> = inputs.iter().flat_map(cbor::tick_input).collect();
        let got: Value = ciborium::from_reader(&cbor::array(2, &items)[..]).expect("CBOR");
        let want = serde_json::to_value(&inputs).expect("JSON");
        assert_eq!(got.to_string(), want.to_string());
        // Floats in their shortest exact form (RFC 8949, 4.2.2's preferred one): an
        // action [x, x, x] ends the message as an array of three such floats.
        let ends = |x: f64, float: &[u8]| {
            let t = TickInput {
                episode: 0,
                tick: 0,
                failsafe: &[],
                landed: &[],
                states: None,
                actions: Some(vec![Some([x, x, x])]),
            };
            let mut want = vec![0x83];
            for _ in 0..3 {
                want.extend_from_slice(float);
            }
            assert!(cbor::tick_input(&t).ends_with(&want), "{x}");
        };
        ends(0.0, &[0xF9, 0, 0]);
        ends(-0.0, &[0xF9, 0x80, 0]);
        ends(0.5, &[0xFA, 0x3F, 0, 0, 0]);
        ends(
            f64::from(0.1f32),
            &[&[0xFA][..], &0.1f32.to_be_bytes()].concat(),
        );
        ends(0.1, &[&[0xFB][..], &0.1f64.to_be_bytes()].concat());
    }

    /// What a test writing a recording needs: obstacles-5, a folder of its own (`name`)
    /// and the run's metadata.
    fn file_test(name: &str, controller: &str, seed: u64) -> (Scenario, PathBuf, RunMeta) {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/obstacles-5.toml");
        let sc = Scenario::load(&path).expect("scenario");
        let dir = std::env::temp_dir().join(format!("starling-{name}-{}", std::process::id()));
        let meta = RunMeta {
            source: "test".into(),
            controller: controller.into(),
            seed,
        };
        (sc, dir, meta)
    }

    /// Parts go to the file as they come, episodes interleaved; an episode whose last
    /// part never came is an error.
    #[test]
    fn parts_are_written_as_they_come() {
        let (sc, dir, meta) = file_test("parts", "none", 1);
        let part = |episode: usize, t: u64, last: bool| Part {
            episode,
            msgs: vec![(Topic::Events, t, vec![])],
            last,
        };
        let file = dir.join("p.mcap");
        let mut r = Recorder::create(&file, &sc, &meta, ChunkCompression::Lz4).expect("create");
        let (tx, rx) = std::sync::mpsc::channel();
        for p in [
            part(1, 10, false),
            part(2, 20, true),
            part(0, 1, false),
            part(1, 11, true),
            part(0, 2, true),
        ] {
            tx.send(p).expect("send");
        }
        drop(tx);
        r.write_parts(rx).expect("write");
        r.finish().expect("finish");
        let bytes = std::fs::read(&file).expect("read");
        let times: Vec<u64> = mcap::MessageStream::new(&bytes)
            .expect("mcap")
            .map(|m| m.expect("message").log_time)
            .collect();
        assert_eq!(times, [10, 20, 1, 11, 2]);
        let mut r = Recorder::create(&dir.join("q.mcap"), &sc, &meta, ChunkCompression::None)
            .expect("create");
        let (tx, rx) = std::sync::mpsc::channel();
        tx.send(part(1, 10, true)).expect("send");
        tx.send(part(0, 1, false)).expect("send");
        drop(tx);
        let e = r.write_parts(rx).expect_err("episode 0 never ended");
        assert_eq!(e.to_string(), "--record: episode 0 never ended");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Two episodes recorded tick by tick in turn, every message its own part, so they
    /// interleave message by message in the file: the recording reads back as the two
    /// episodes in order, and replays them to the metrics their runs had.
    #[test]
    fn interleaved_episodes_read_back_and_replay() {
        let (sc, dir, meta) = file_test("interleave", "vasarhelyi", 2);
        let file = dir.join("i.mcap");
        let mut r = Recorder::create(&file, &sc, &meta, ChunkCompression::Lz4).expect("create");
        let (tx, rx) = std::sync::mpsc::channel();
        let mut runs: Vec<_> = (0..2)
            .map(|k| {
                let env = Env::new(&sc, 100 + k as u64);
                let mut rec = EpisodeRec::new(&sc, k, EpisodeRec::sim_t0_ns(&sc, k), false, 5)
                    .streamed(tx.clone(), 1);
                rec.start(&env, &[], None);
                let c = flock::controllers::by_name("vasarhelyi", &sc).expect("controller");
                (env, rec, c)
            })
            .collect();
        drop(tx);
        let mut actions = vec![Action::default(); sc.config.agents];
        // Episode 1 first, then turn by turn.
        while runs.iter().any(|(env, _, _)| !env.done()) {
            for (env, rec, c) in runs.iter_mut().rev() {
                if !env.done() {
                    c.act(env.observations(), &mut actions);
                    env.step(&actions);
                    rec.tick_actions(env, &actions);
                }
            }
        }
        let mut want = Vec::new();
        for (env, mut rec, _) in runs {
            let m = env.metrics();
            rec.end(&env, &m);
            rec.close();
            want.push(m);
        }
        r.write_parts(rx).expect("write");
        r.finish().expect("finish");
        let got = Recording::open(&file).expect("open");
        assert_eq!(
            got.episodes.iter().map(|e| e.index).collect::<Vec<_>>(),
            [0, 1]
        );
        let replayed = replay(&got).expect("replay");
        for (r, m) in replayed.iter().zip(&want) {
            assert_eq!(
                serde_json::to_value(r.metrics).expect("json"),
                serde_json::to_value(m).expect("json")
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// An arrow's orientation takes the x axis onto its direction (checked by rotating
    /// x with it), the degenerate −x included.
    #[test]
    fn arrow_orientations_point_along_their_vector() {
        for v in [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 2.0, 0.0),
            Vector3::new(-1.0, 1e-12, 0.0),
            Vector3::new(-1.0, 0.0, 0.0),
            Vector3::new(0.3, -0.4, 1.2),
            Vector3::new(-2.0, 0.1, -0.5),
        ] {
            let u = v / v.norm();
            let q = fox::Q::x_to(&u);
            let q = UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z));
            let got = q * Vector3::x();
            assert!((got - u).norm() < 1e-9, "{v:?}: {got:?}");
        }
    }

    /// Every schema is a JSON object titled with its name.
    #[test]
    fn schemas_are_json_titled_with_their_names() {
        for &(_, _, name) in TOPICS.iter().filter(|t| !t.0.is_foxglove()) {
            let v: Value = serde_json::from_str(&schemas::json_schema(name)).expect("JSON");
            assert_eq!(v["title"], name);
            assert_eq!(v["type"], "object");
        }
    }
}
