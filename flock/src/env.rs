//! The swarm environment: one episode of N drones in a [`World`], stepped at the
//! control rate with the physics sub-stepped at the physics rate.
//!
//! `Env` owns every drone's rigid-body state and cascade controller, the sensing
//! model (communication range, K nearest, packet loss, delay; rays over the field of
//! view), the reward and the episode statistics. It is pure: no threads, no clock,
//! no I/O. The same seed gives the same episode, bit for bit.
//!
//! One control tick ([`Env::step`]):
//! 1. each flying drone's action (a velocity setpoint, norm clipped to v_max;
//!    non-finite actions become a hover) is handed to its cascade controller, which
//!    runs with the rigid-body dynamics for `physics_hz / control_hz` sub-steps; the
//!    yaw setpoint follows the commanded horizontal velocity (held below 0.3 m/s); with
//!    `[realism]` the body flies in wind, its plant may be a perturbed airframe and the
//!    controller flies on the velocity estimate ([`crate::realism`]);
//! 2. collisions (obstacle, drone–drone at 2 × collision radius, ground, ceiling),
//!    arrivals (within d_max^g of the goal), losses of separation, corridor exits and
//!    re-entries are detected on true positions; drones that arrive or collide stop flying and
//!    leave the world (they are no longer neighbours or obstacles);
//! 3. new observations are built and the reward terms computed; then the observation
//!    noise of [`crate::realism`] (off by default) is applied to what the drones observe.
//!
//! ```
//! use flock::{env::Env, scenario::Scenario, controllers};
//! let s = Scenario::load(std::path::Path::new("../configs/scenarios/demo.toml")).unwrap();
//! let mut env = Env::new(&s, 7);
//! let mut c = controllers::by_name("reynolds", &s).unwrap();
//! let mut actions = vec![controllers::Action::default(); s.config.agents];
//! while !env.done() {
//!     c.act(env.observations(), &mut actions);
//!     env.step(&actions);
//! }
//! let m = env.metrics();
//! assert!(m.success_rate >= 0.0);
//! ```

use std::collections::VecDeque;
use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector2, Vector3};

use crate::control::{CascadeController, Setpoint, YawCommand};
use crate::controllers::Action;
use crate::dynamics::{self, QuadState};
use crate::grid::{ObstacleGrid, PointGrid};
use crate::metrics::{EpisodeMetrics, EpisodeStats, Event, EventKind};
use crate::obs::{ray_angle, CommModel, Observation};
use crate::realism::Realism;
use crate::reward::{self, RewardInputs, RewardTerms};
use crate::rng::derive_seed;
use crate::scenario::Scenario;
use crate::world::World;

/// Whether a drone is still flying.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Flying.
    Flying,
    /// Reached the goal at this tick.
    Arrived(u64),
    /// Collided at this tick.
    Crashed(u64),
    /// Taken out of the episode at this tick by the runtime with [`Env::land`] (a
    /// controlled touchdown, e.g. a MAVLink vehicle's failsafe landing): neither an
    /// arrival nor a collision. [`Env::step`] never sets it.
    Landed(u64),
}

/// One drone's command for [`Env::step_commands`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DroneCommand {
    /// A velocity setpoint (world ENU, m/s), exactly like an [`Action`].
    Velocity(Vector3<f64>),
    /// An attitude + collective thrust setpoint (body rates not commanded); non-finite
    /// values become a hover.
    Attitude {
        /// Desired attitude, body FLU → world ENU.
        attitude_enu_flu: UnitQuaternion<f64>,
        /// Collective thrust as a fraction (clamped to 0..1) of the airframe's maximum.
        thrust_normalised: f64,
    },
}

/// Seed label for world generation.
const WORLD_STREAM: u64 = 1;

/// One episode of the swarm.
#[derive(Debug, Clone)]
pub struct Env {
    scenario: Arc<Scenario>,
    world: World,
    obstacle_grid: ObstacleGrid,
    seed: u64,
    tick: u64,
    states: Vec<QuadState>,
    controllers: Vec<CascadeController>,
    yaw_ref: Vec<f64>,
    status: Vec<Status>,
    positions: Vec<Vector3<f64>>,
    /// Past (position, velocity) snapshots for delayed communication, newest last.
    history: VecDeque<Vec<(Vector3<f64>, Vector3<f64>)>>,
    grid: PointGrid,
    delayed_grid: PointGrid,
    delayed_positions: Vec<Vector3<f64>>,
    obs: Vec<Observation>,
    rewards: Vec<RewardTerms>,
    nearest_obstacle: Vec<f64>,
    /// `nearest_obstacle` one control tick earlier (the obstacle approach rate of r_c).
    prev_nearest_obstacle: Vec<f64>,
    goal_distance: Vec<f64>,
    stats: EpisodeStats,
    events: Vec<Event>,
    scratch: Vec<u32>,
    candidates: Vec<(f64, usize)>,
    comm: CommModel,
    realism: Realism,
}

impl Env {
    /// A new episode of `scenario` with episode seed `seed` (derive it from the root
    /// seed with [`crate::rng::derive_seed`]).
    pub fn new(scenario: &Scenario, seed: u64) -> Self {
        Self::with_shared(Arc::new(scenario.clone()), seed)
    }

    /// The world of the episode with seed `seed` (what [`Env::new`] flies in); a
    /// drone's agent uses it only for its own start position.
    pub fn world_of(scenario: &Scenario, seed: u64) -> World {
        World::generate(scenario, derive_seed(seed, &[WORLD_STREAM]))
    }

    /// Like [`Env::new`] but shares the scenario (cheap for many episodes).
    pub fn with_shared(scenario: Arc<Scenario>, seed: u64) -> Self {
        let world = Self::world_of(&scenario, seed);
        let cell = scenario.config.sensing.d_scan_m.max(1.0);
        let obstacle_grid = ObstacleGrid::new(&world.obstacles, cell);
        let n = world.starts.len();
        let yaw0 = world.corridor.axis_xy.y.atan2(world.corridor.axis_xy.x);
        let states: Vec<QuadState> = world
            .starts
            .iter()
            .map(|p| QuadState::hover(*p, yaw0, &scenario.airframe))
            .collect();
        let positions = world.starts.clone();
        let goal_distance = positions
            .iter()
            .map(|p| world.corridor.progress_distance(p, &world.goal))
            .collect();
        let stats = EpisodeStats::new(&world.starts);
        let mut env = Env {
            obstacle_grid,
            seed,
            tick: 0,
            controllers: vec![CascadeController::new(); n],
            yaw_ref: vec![yaw0; n],
            status: vec![Status::Flying; n],
            history: VecDeque::new(),
            grid: PointGrid::default(),
            delayed_grid: PointGrid::default(),
            delayed_positions: Vec::new(),
            obs: vec![Observation::default(); n],
            rewards: vec![RewardTerms::default(); n],
            nearest_obstacle: vec![f64::INFINITY; n],
            prev_nearest_obstacle: vec![f64::INFINITY; n],
            goal_distance,
            stats,
            events: Vec::new(),
            scratch: Vec::new(),
            candidates: Vec::new(),
            comm: CommModel::new(&scenario.config.sensing, seed),
            realism: Realism::new(&scenario, seed, n),
            states,
            positions,
            world,
            scenario,
        };
        env.push_history();
        env.sense(&vec![false; n], &vec![false; n]);
        env
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }
    /// Control ticks elapsed.
    pub fn tick(&self) -> u64 {
        self.tick
    }
    /// Simulated time (s).
    pub fn time_s(&self) -> f64 {
        self.tick as f64 * self.scenario.control_dt_s()
    }
    /// The episode seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// The episode's realism: its wind, airframe factors and estimate errors.
    pub fn realism(&self) -> &Realism {
        &self.realism
    }
    /// The episode's communication model (packet loss and delay as drawn).
    pub fn comm(&self) -> &CommModel {
        &self.comm
    }
    /// Rigid-body states (index = drone id).
    pub fn states(&self) -> &[QuadState] {
        &self.states
    }
    /// Status of each drone.
    pub fn status(&self) -> &[Status] {
        &self.status
    }
    /// Observations of the current tick.
    pub fn observations(&self) -> &[Observation] {
        &self.obs
    }
    /// Reward terms of the last step.
    pub fn rewards(&self) -> &[RewardTerms] {
        &self.rewards
    }
    /// Events so far.
    pub fn events(&self) -> &[Event] {
        &self.events
    }
    /// Statistics so far.
    pub fn stats(&self) -> &EpisodeStats {
        &self.stats
    }
    /// Number of drones still flying.
    pub fn flying(&self) -> usize {
        self.status.iter().filter(|s| **s == Status::Flying).count()
    }
    /// The episode is over: every drone arrived or crashed, or the timeout passed.
    pub fn done(&self) -> bool {
        self.tick >= self.scenario.max_ticks() || self.status.iter().all(|s| *s != Status::Flying)
    }
    /// Metrics of the episode so far.
    pub fn metrics(&self) -> EpisodeMetrics {
        self.stats.finish(self.scenario.control_dt_s(), self.tick)
    }

    /// Takes flying drone `i` out of the episode as landed ([`Status::Landed`] at the
    /// current tick): it stops flying and leaves the world like an arrived drone, but
    /// counts as neither an arrival nor a collision. Used by runtimes whose vehicles land
    /// on their own (a failsafe landing touching down). Returns whether drone `i` was
    /// flying; out-of-range ids and drones that no longer fly are left alone. Nothing
    /// changes for episodes that never call it.
    pub fn land(&mut self, i: usize) -> bool {
        if self.status.get(i) != Some(&Status::Flying) {
            return false;
        }
        self.status[i] = Status::Landed(self.tick);
        true
    }

    fn push_history(&mut self) {
        let d = self.comm.delay_ticks;
        if d == 0 {
            return;
        }
        let snap: Vec<_> = self
            .states
            .iter()
            .map(|s| (s.position_enu, s.velocity_enu))
            .collect();
        self.history.push_back(snap);
        while self.history.len() > d + 1 {
            self.history.pop_front();
        }
    }

    /// Advances one control tick with one action per drone (actions of drones that
    /// no longer fly are ignored).
    ///
    /// # Panics
    /// If `actions.len()` differs from the number of drones.
    pub fn step(&mut self, actions: &[Action]) {
        assert_eq!(actions.len(), self.states.len(), "one action per drone");
        self.step_each(|env, i| env.velocity_setpoint(i, actions[i].velocity_enu));
    }

    /// Like [`Env::step`], but each drone's command may also be an attitude + thrust
    /// setpoint ([`DroneCommand::Attitude`], what an autopilot takes from
    /// SET_ATTITUDE_TARGET); velocity commands are handled exactly as in `step`, so a
    /// tick of all-velocity commands is bit-identical to `step` with those actions.
    /// While a drone flies attitude setpoints its heading reference follows its actual
    /// heading (a later velocity command then holds it until the commanded horizontal
    /// speed exceeds 0.3 m/s).
    ///
    /// # Panics
    /// If `commands.len()` differs from the number of drones.
    pub fn step_commands(&mut self, commands: &[DroneCommand]) {
        assert_eq!(commands.len(), self.states.len(), "one command per drone");
        self.step_each(|env, i| match commands[i] {
            DroneCommand::Velocity(v) => env.velocity_setpoint(i, v),
            DroneCommand::Attitude {
                attitude_enu_flu,
                thrust_normalised,
            } => {
                let ok = attitude_enu_flu.coords.iter().all(|x| x.is_finite())
                    && thrust_normalised.is_finite();
                if ok {
                    Setpoint::Attitude {
                        attitude: attitude_enu_flu,
                        thrust_normalised,
                    }
                } else {
                    env.velocity_setpoint(i, Vector3::zeros())
                }
            }
        });
    }

    /// Before the first tick of a world without dynamics: the drones stand where they were
    /// observed (within a tolerance of their start lattice, where their autopilots put
    /// them), not exactly on it. `observed[i] = None` keeps drone i's start state. The tick-0
    /// observations, scans and rewards are rebuilt from these states.
    ///
    /// # Panics
    /// If `observed.len()` differs from the number of drones, or after the first tick.
    pub fn reset_observed(&mut self, observed: &[Option<QuadState>]) {
        assert_eq!(observed.len(), self.states.len(), "one state per drone");
        assert_eq!(self.tick, 0, "reset_observed before the first tick only");
        for (i, o) in observed.iter().enumerate() {
            if let Some(s) = o {
                self.states[i] = *s;
                self.positions[i] = s.position_enu;
                self.goal_distance[i] = self
                    .world
                    .corridor
                    .progress_distance(&s.position_enu, &self.world.goal);
            }
        }
        self.history.clear();
        self.push_history();
        let n = self.states.len();
        self.sense(&vec![false; n], &vec![false; n]);
    }

    /// One control tick of a world without dynamics: the drones' states come from
    /// outside (vehicles flown by real autopilots, observed through their telemetry)
    /// instead of the model's physics. `observed[i]` is drone i's state at the new
    /// tick; `None` keeps its previous state (no fresh telemetry). Everything after the
    /// physics is exactly what [`Env::step`] does: the tick advances, collisions (with
    /// the scenario's virtual obstacles, other drones, the ground and the ceiling),
    /// losses of separation, corridor exits, arrivals and timeouts are detected on these
    /// positions, and observations, scans and rewards are built. Path lengths add the
    /// observed displacements.
    ///
    /// # Panics
    /// If `observed.len()` differs from the number of drones.
    pub fn step_observed(&mut self, observed: &[Option<QuadState>]) {
        assert_eq!(observed.len(), self.states.len(), "one state per drone");
        if self.done() {
            return;
        }
        for (i, o) in observed.iter().enumerate() {
            if self.status[i] != Status::Flying {
                continue;
            }
            if let Some(s) = o {
                let before = self.states[i].position_enu;
                self.states[i] = *s;
                self.stats.agents[i].path_length_m += (s.position_enu - before).norm();
                self.positions[i] = s.position_enu;
            }
        }
        self.tick += 1;
        self.push_history();
        let ground = vec![false; self.states.len()];
        self.detect_and_sense(&ground);
    }

    /// One control tick: every flying drone flies the setpoint `setpoint_of` gives it,
    /// then time advances and the world is sensed. A drone on an attitude setpoint
    /// takes its actual heading as its heading reference.
    fn step_each(&mut self, mut setpoint_of: impl FnMut(&mut Env, usize) -> Setpoint) {
        if self.done() {
            return;
        }
        let mut ground = vec![false; self.states.len()];
        self.realism.begin_tick();
        for (i, on_ground) in ground.iter_mut().enumerate() {
            if self.status[i] != Status::Flying {
                continue;
            }
            let sp = setpoint_of(self, i);
            *on_ground = self.fly(i, &sp);
            if matches!(sp, Setpoint::Attitude { .. }) {
                let b1 = self.states[i].attitude * Vector3::x();
                if b1.x * b1.x + b1.y * b1.y > 1e-6 {
                    self.yaw_ref[i] = b1.y.atan2(b1.x);
                }
            }
        }
        self.tick += 1;
        self.push_history();
        self.detect_and_sense(&ground);
    }

    /// The cascade setpoint of velocity action `v` for drone `i` (non-finite → hover,
    /// norm clipped to v_max, heading along the horizontal velocity above 0.3 m/s).
    fn velocity_setpoint(&mut self, i: usize, mut v: Vector3<f64>) -> Setpoint {
        let v_max = self.scenario.config.v_max_m_s;
        if !v.iter().all(|x| x.is_finite()) {
            v = Vector3::zeros();
        }
        let speed = v.norm();
        if speed > v_max {
            v *= v_max / speed;
        }
        if v.x * v.x + v.y * v.y > 0.09 {
            self.yaw_ref[i] = v.y.atan2(v.x);
        }
        Setpoint::Velocity {
            velocity_enu: v,
            yaw: YawCommand::Angle(self.yaw_ref[i]),
        }
    }

    /// Runs drone `i`'s controller and dynamics through one control tick's physics
    /// sub-steps; returns whether it touched the ground.
    fn fly(&mut self, i: usize, sp: &Setpoint) -> bool {
        let sc = Arc::clone(&self.scenario);
        let af = &sc.airframe;
        let dt = sc.physics_dt_s();
        let sub = sc.substeps();
        let s = &mut self.states[i];
        let c = &mut self.controllers[i];
        let before = s.position_enu;
        let mut ground = false;
        if self.realism.affects_physics() {
            // Wind, a perturbed plant, and a controller flying on the velocity estimate
            // (see crate::realism); the controller keeps the nominal airframe.
            let r = &mut self.realism;
            let err = r.velocity_error(i);
            for k in 0..sub {
                let cmd = match err {
                    Some(e) => {
                        let mut est = *s;
                        est.velocity_enu += e;
                        c.update(af, &est, sp, dt)
                    }
                    None => c.update(af, s, sp, dt),
                };
                let wind = r.wind_next(i, k).unwrap_or_else(Vector3::zeros);
                let plant = r.plant(i).unwrap_or(af);
                let out = dynamics::step_in_wind(plant, s, &cmd, dt, &wind);
                ground |= out.ground_contact;
            }
        } else {
            for _ in 0..sub {
                let cmd = c.update(af, s, sp, dt);
                let out = dynamics::step(af, s, &cmd, dt);
                ground |= out.ground_contact;
            }
        }
        self.stats.agents[i].path_length_m += (s.position_enu - before).norm();
        self.positions[i] = s.position_enu;
        ground
    }

    fn detect_and_sense(&mut self, ground: &[bool]) {
        let sc = Arc::clone(&self.scenario);
        let cfg = &sc.config;
        let n = self.states.len();
        let r_body = sc.airframe.collision_radius_m();
        let d_sep = cfg.reward.d_min_separation_m;
        let d_com = cfg.sensing.d_com_m;
        let status = &self.status;
        self.grid.rebuild(d_com / 2.0, &self.positions, |i| {
            status[i] == Status::Flying
        });

        // Collisions, separation, arrivals on true positions.
        let mut collided = vec![false; n];
        let mut arrived = vec![false; n];
        let mut kinds: Vec<Option<EventKind>> = vec![None; n];
        let mut velocities = Vec::with_capacity(n);
        for i in 0..n {
            if self.status[i] != Status::Flying {
                continue;
            }
            let p = self.positions[i];
            self.stats.agent_steps += 1;
            velocities.push(self.states[i].velocity_enu);
            // nearest flying neighbour (within d_com)
            // Nearest flying neighbour within d_com: half the range first (the usual
            // case in a flock), the full range only if that finds nothing.
            let (mut nn, mut nn_id) = nearest(&self.grid, &self.positions, i, &p, d_com / 2.0);
            if nn > d_com / 2.0 {
                (nn, nn_id) = nearest(&self.grid, &self.positions, i, &p, d_com);
            }
            if nn <= d_com {
                self.stats.nn_sum_m += nn;
                self.stats.nn_count += 1;
                self.stats.min_separation_m = self.stats.min_separation_m.min(nn);
            }
            let rec = &mut self.stats.agents[i];
            if nn < d_sep {
                self.stats.los_agent_steps += 1;
                rec.lost_separation = true;
                if !rec.in_los {
                    rec.in_los = true;
                    self.events.push(Event {
                        tick: self.tick,
                        agent: i,
                        kind: EventKind::LossOfSeparation(nn_id),
                        position_enu: [p.x, p.y, p.z],
                    });
                }
            } else {
                rec.in_los = false;
            }
            if nn < 2.0 * r_body {
                kinds[i] = Some(EventKind::CollisionDrone(nn_id));
                collided[i] = true;
            }
            // obstacles
            self.obstacle_grid.candidates(
                Vector2::new(p.x, p.y),
                cfg.sensing.d_scan_m.max(cfg.reward.d_min_obstacle_m),
                &mut self.scratch,
            );
            let mut d_obs = f64::INFINITY;
            for &k in &self.scratch {
                d_obs =
                    d_obs.min(self.world.obstacles[k as usize].distance(Vector2::new(p.x, p.y)));
            }
            if d_obs.is_finite() {
                self.stats.min_obstacle_clearance_m =
                    self.stats.min_obstacle_clearance_m.min(d_obs - r_body);
            }
            self.prev_nearest_obstacle[i] = self.nearest_obstacle[i];
            self.nearest_obstacle[i] = d_obs;
            if kinds[i].is_none() {
                if d_obs < r_body {
                    kinds[i] = Some(EventKind::CollisionObstacle);
                } else if ground[i] || p.z < r_body {
                    kinds[i] = Some(EventKind::CollisionGround);
                } else if p.z > self.world.ceiling_m - r_body {
                    kinds[i] = Some(EventKind::CollisionCeiling);
                }
                collided[i] = kinds[i].is_some();
            }
            // corridor
            if self.world.corridor.enabled {
                let inside = self.world.corridor.contains(&p);
                if inside {
                    self.stats.inside_corridor_steps += 1;
                    if rec.outside_corridor {
                        rec.outside_corridor = false;
                        self.events.push(Event {
                            tick: self.tick,
                            agent: i,
                            kind: EventKind::CorridorReentry,
                            position_enu: [p.x, p.y, p.z],
                        });
                    }
                } else if !rec.outside_corridor {
                    rec.outside_corridor = true;
                    rec.corridor_exits += 1;
                    self.events.push(Event {
                        tick: self.tick,
                        agent: i,
                        kind: EventKind::CorridorExit,
                        position_enu: [p.x, p.y, p.z],
                    });
                }
            } else {
                self.stats.inside_corridor_steps += 1;
            }
            let gd = (self.world.goal - p).norm();
            if !collided[i] && gd <= self.world.goal_radius_m {
                arrived[i] = true;
            }
        }
        if let Some(op) = EpisodeStats::order_parameter(velocities.iter()) {
            self.stats.order_sum += op;
            self.stats.order_count += 1;
        }
        // The partner of a drone–drone collision collides too (symmetric by distance,
        // but make it explicit).
        for i in 0..n {
            if let Some(EventKind::CollisionDrone(j)) = kinds[i] {
                if !collided[j] && self.status[j] == Status::Flying {
                    collided[j] = true;
                    arrived[j] = false;
                    kinds[j] = Some(EventKind::CollisionDrone(i));
                }
            }
        }
        for i in 0..n {
            let p = self.positions[i];
            let pos = [p.x, p.y, p.z];
            if let Some(k) = kinds[i] {
                self.status[i] = Status::Crashed(self.tick);
                self.stats.agents[i].collision = Some(k);
                self.stats.collision_events += 1;
                self.events.push(Event {
                    tick: self.tick,
                    agent: i,
                    kind: k,
                    position_enu: pos,
                });
            } else if arrived[i] {
                self.status[i] = Status::Arrived(self.tick);
                let rec = &mut self.stats.agents[i];
                rec.arrived_tick = Some(self.tick);
                rec.arrival_enu = pos;
                self.events.push(Event {
                    tick: self.tick,
                    agent: i,
                    kind: EventKind::Arrival,
                    position_enu: pos,
                });
            }
        }
        if self.tick >= sc.max_ticks() {
            for i in 0..n {
                if self.status[i] == Status::Flying {
                    let p = self.positions[i];
                    self.events.push(Event {
                        tick: self.tick,
                        agent: i,
                        kind: EventKind::Timeout,
                        position_enu: [p.x, p.y, p.z],
                    });
                }
            }
        }
        self.sense(&collided, &arrived);
    }

    /// Builds observations (and rewards) for the current tick. `collided` and
    /// `arrived` flag what happened during the step that led here.
    fn sense(&mut self, collided: &[bool], arrived: &[bool]) {
        let sc = Arc::clone(&self.scenario);
        let cfg = &sc.config;
        let se = &cfg.sensing;
        let n = self.states.len();
        let delayed = self.comm.delay_ticks > 0;
        if delayed {
            let snap = &self.history[0];
            self.delayed_positions.clear();
            self.delayed_positions.extend(snap.iter().map(|x| x.0));
            let status = &self.status;
            self.delayed_grid
                .rebuild(se.d_com_m / 2.0, &self.delayed_positions, |i| {
                    status[i] == Status::Flying
                });
        } else if self.tick == 0 || collided.iter().chain(arrived).any(|&x| x) {
            // Drones left the world this tick (or this is the first tick): the grid
            // built for detection is stale.
            let status = &self.status;
            self.grid.rebuild(se.d_com_m / 2.0, &self.positions, |i| {
                status[i] == Status::Flying
            });
        }
        let fov = se.theta_scan_deg.to_radians();
        let dt = sc.control_dt_s();
        for i in 0..n {
            let flying = self.status[i] == Status::Flying;
            let st = self.states[i];
            let p = st.position_enu;
            let o = &mut self.obs[i];
            o.reset_from_state(i, flying, &st, &self.world.corridor, &self.world.goal);
            let (lat, ver, gd) = (
                o.corridor_lateral_m,
                o.corridor_vertical_m,
                o.goal_distance_m,
            );
            if !flying && !collided[i] && !arrived[i] {
                self.rewards[i] = RewardTerms::default();
                continue;
            }
            if flying {
                // Neighbours through the communication model.
                let (grid, pos) = if delayed {
                    (&self.delayed_grid, &self.delayed_positions)
                } else {
                    (&self.grid, &self.positions)
                };
                let (history, states) = (&self.history, &self.states);
                let known = crate::neighbours::GridStates {
                    grid,
                    positions: pos,
                    velocity: |j: usize| {
                        if delayed {
                            history[0][j].1
                        } else {
                            states[j].velocity_enu
                        }
                    },
                };
                crate::neighbours::nearest_heard(
                    i,
                    &p,
                    &st.velocity_enu,
                    &self.comm,
                    self.tick,
                    &known,
                    &mut self.candidates,
                    &mut o.neighbours,
                );
                // Rays (horizontal, around the heading) against obstacles.
                let p2 = Vector2::new(p.x, p.y);
                self.obstacle_grid
                    .candidates(p2, se.d_scan_m, &mut self.scratch);
                for k in 0..se.rays {
                    let a = ray_angle(o.yaw_rad, fov, se.rays, k);
                    let dir = Vector2::new(a.cos(), a.sin());
                    let mut best = se.d_scan_m;
                    for &c in &self.scratch {
                        if let Some(t) = self.world.obstacles[c as usize].ray_hit(p2, dir, best) {
                            best = best.min(t);
                        }
                    }
                    o.rays_m.push(best);
                }
            }
            let prev = self.goal_distance[i];
            // What the progress term measures: the observed (straight) distance, or
            // along the corridor's bends (`Corridor::progress_distance`).
            let gd = if self.world.corridor.enabled && self.world.corridor.segments.len() > 1 {
                self.world.corridor.progress_distance(&p, &self.world.goal)
            } else {
                gd
            };
            self.goal_distance[i] = gd;
            if self.tick == 0 {
                self.rewards[i] = RewardTerms::default();
                continue;
            }
            let terms = reward::compute(
                &cfg.reward,
                &cfg.corridor,
                &RewardInputs {
                    prev_goal_distance_m: prev,
                    goal_distance_m: gd,
                    arrived: arrived[i],
                    collided: collided[i],
                    obstacle_distance_m: self.nearest_obstacle[i],
                    prev_obstacle_distance_m: self.prev_nearest_obstacle[i],
                    neighbours: &o.neighbours,
                    velocity_enu: st.velocity_enu,
                    corridor_lateral_m: lat,
                    corridor_vertical_m: ver,
                    dt_s: dt,
                    v_max_m_s: cfg.v_max_m_s,
                },
            );
            self.stats.return_sum += terms.total;
            self.rewards[i] = terms;
        }
        // What the drones observe is noisy; the reward above and every event stay on truth.
        self.realism.observe(
            self.tick,
            &mut self.obs,
            &self.states,
            &self.world.corridor,
            &self.world.goal,
            se.d_scan_m,
        );
    }
}

/// Nearest point to `p` among the grid's points within `r` (excluding `i`), as
/// (distance, id); (∞, usize::MAX) if none. Ties go to the lower id.
fn nearest(
    grid: &PointGrid,
    positions: &[Vector3<f64>],
    i: usize,
    p: &Vector3<f64>,
    r: f64,
) -> (f64, usize) {
    let mut best = r * r;
    let mut id = usize::MAX;
    grid.for_each_candidate(p, r, |j| {
        if j != i {
            let d = (positions[j] - p).norm_squared();
            if d < best || (d == best && j < id) {
                best = d;
                id = j;
            }
        }
    });
    if id == usize::MAX {
        (f64::INFINITY, id)
    } else {
        (best.sqrt(), id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controllers;

    fn scenario() -> Scenario {
        Scenario::load(std::path::Path::new("../configs/scenarios/open-5.toml"))
            .expect("open-5.toml")
    }

    #[test]
    fn step_commands_with_velocities_is_step() {
        let s = scenario();
        let (mut a, mut b) = (Env::new(&s, 3), Env::new(&s, 3));
        let mut c = controllers::by_name("reynolds", &s).expect("reynolds");
        let mut actions = vec![Action::default(); s.config.agents];
        for _ in 0..200 {
            c.act(a.observations(), &mut actions);
            let cmds: Vec<DroneCommand> = actions
                .iter()
                .map(|x| DroneCommand::Velocity(x.velocity_enu))
                .collect();
            a.step(&actions);
            b.step_commands(&cmds);
        }
        for (x, y) in a.states().iter().zip(b.states()) {
            assert_eq!(x.position_enu, y.position_enu);
            assert_eq!(x.velocity_enu, y.velocity_enu);
        }
        assert_eq!(a.metrics(), b.metrics());
    }

    #[test]
    fn land_takes_a_drone_out_without_a_collision() {
        let s = scenario();
        let mut env = Env::new(&s, 1);
        let actions = vec![Action::default(); s.config.agents];
        env.step(&actions);
        assert!(env.land(2));
        assert!(!env.land(2), "already out");
        assert!(!env.land(99), "out of range");
        assert_eq!(env.status()[2], Status::Landed(1));
        for _ in 0..10 {
            env.step(&actions);
        }
        assert_eq!(env.flying(), s.config.agents - 1);
        let m = env.metrics();
        assert_eq!(m.collision_rate, 0.0);
        assert!(env.events().iter().all(|e| e.agent != 2));
    }

    #[test]
    fn zero_thrust_attitude_falls_to_the_ground() {
        let s = scenario();
        let mut env = Env::new(&s, 1);
        let n = s.config.agents;
        let mut cmds = vec![DroneCommand::Velocity(Vector3::zeros()); n];
        cmds[0] = DroneCommand::Attitude {
            attitude_enu_flu: UnitQuaternion::identity(),
            thrust_normalised: 0.0,
        };
        let z0 = env.states()[0].position_enu.z;
        for _ in 0..20 {
            env.step_commands(&cmds);
        }
        // Free fall (less drag and rotor spin-down) for 0.4 s: below z0 − ½ g t² / 2.
        let z = env.states()[0].position_enu.z;
        assert!(z < z0 - 0.4, "{z0} -> {z}");
        for _ in 0..200 {
            env.step_commands(&cmds);
        }
        assert!(matches!(env.status()[0], Status::Crashed(_)));
        assert!(env
            .events()
            .iter()
            .any(|e| e.agent == 0 && e.kind == EventKind::CollisionGround));
        assert_eq!(env.status()[1], Status::Flying);
    }
}
