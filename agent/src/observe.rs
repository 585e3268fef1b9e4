//! The agent's observation: from the states and the scan it heard to the
//! [`Observation`] the in-process environment builds for the same drone. The model
//! builds it ([`HeardObserver`]: self, corridor and goal through
//! [`Observation::reset_from_state`], the neighbours through
//! [`flock::neighbours::nearest_heard`] — range, seeded packet loss, K nearest — and
//! the delay line of a delayed communication model), so a lockstep run decides on
//! exactly the observations of `trainer eval`.
//!
//! What is the agent's own: the wire messages turned into model states
//! ([`state_of`], [`known_of`]), which states count this tick ([`lockstep_states`]: the
//! batches of the clock's tick; [`fresh_states`]: real time, the newest state of each
//! drone unless stale) and which scan counts (the caller's; missing or of another
//! tick: every ray at d_scan, "nothing seen").

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use flock::dynamics::QuadState;
pub use flock::neighbours::HeardObserver;
use flock::neighbours::KnownState;
use flock::obs::Observation;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use wire::{DroneStateMsg, StateBatchMsg};

/// A drone's rigid-body state from its wire message (rotor speeds unknown: zero).
pub fn state_of(s: &DroneStateMsg) -> QuadState {
    let [w, i, j, k] = s.attitude_wxyz;
    QuadState {
        position_enu: Vector3::from(s.position_enu_m),
        velocity_enu: Vector3::from(s.velocity_enu_m_s),
        attitude: UnitQuaternion::new_unchecked(Quaternion::new(w, i, j, k)),
        angular_velocity_flu: Vector3::from(s.angular_velocity_flu_rad_s),
        rotor_speed_rad_s: [0.0; 4],
    }
}

/// The states of exactly tick `tick` of episode `episode`, from the latest batch per
/// cell (lockstep).
pub fn lockstep_states(
    batches: &BTreeMap<(i32, i32), StateBatchMsg>,
    episode: u32,
    tick: u64,
) -> Vec<&DroneStateMsg> {
    batches
        .values()
        .filter(|b| b.episode == episode && b.tick == tick)
        .flat_map(|b| b.states.iter())
        .collect()
}

/// The latest state heard of one drone (real time), with its batch's episode and tick
/// and when it arrived.
#[derive(Debug, Clone)]
pub struct Latest {
    /// The state.
    pub state: DroneStateMsg,
    /// Its batch's episode.
    pub episode: u32,
    /// Its batch's tick.
    pub tick: u64,
    /// When it arrived.
    pub at: Instant,
}

/// Records batch `b`, arrived at `now`, in `latest` (one entry per drone): a state
/// replaces the one held unless that one is of the same episode, of a later tick and
/// not yet stale (older than `stale`).
pub fn record_latest(
    latest: &mut BTreeMap<u32, Latest>,
    b: &StateBatchMsg,
    now: Instant,
    stale: Duration,
) {
    record_states(latest, b.episode, b.tick, &b.states, now, stale);
}

/// [`record_latest`] for states of `episode` and `tick` heard in any message (a
/// batch, a view).
pub fn record_states(
    latest: &mut BTreeMap<u32, Latest>,
    episode: u32,
    tick: u64,
    states: &[DroneStateMsg],
    now: Instant,
    stale: Duration,
) {
    for st in states {
        let keep = latest
            .get(&st.id)
            .is_some_and(|old| old.episode == episode && old.tick > tick && now - old.at <= stale);
        if !keep {
            latest.insert(
                st.id,
                Latest {
                    state: st.clone(),
                    episode,
                    tick,
                    at: now,
                },
            );
        }
    }
}

/// Real time: the newest state of each drone of episode `episode` that arrived no
/// more than `stale` before `now` (a neighbour heard no more is forgotten).
pub fn fresh_states(
    latest: &BTreeMap<u32, Latest>,
    episode: u32,
    now: Instant,
    stale: Duration,
) -> Vec<&DroneStateMsg> {
    latest
        .values()
        .filter(|l| l.episode == episode && now.saturating_duration_since(l.at) <= stale)
        .map(|l| &l.state)
        .collect()
}

/// What drone `me` knows of the states heard this tick, for
/// [`HeardObserver::observe`]: each drone's position, velocity and flying status.
pub fn known_of(current: &[&DroneStateMsg]) -> Vec<KnownState> {
    current
        .iter()
        .map(|s| KnownState {
            id: s.id as usize,
            position_enu: Vector3::from(s.position_enu_m),
            velocity_enu: Vector3::from(s.velocity_enu_m_s),
            flying: s.flying,
        })
        .collect()
}

/// The observation of the drone whose own state is `own` at `tick`, from the states
/// heard this tick and its scan (see [`HeardObserver::observe`]).
pub fn observe(
    observer: &mut HeardObserver,
    tick: u64,
    own: &DroneStateMsg,
    current: &[&DroneStateMsg],
    scan: Option<&[f64]>,
) -> Observation {
    observer.observe(tick, &state_of(own), &known_of(current), scan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flock::controllers::{self, Action};
    use flock::env::{Env, Status};
    use flock::scenario::Scenario;
    use std::path::Path;

    fn scenario(name: &str) -> Scenario {
        Scenario::load(&Path::new("../configs/scenarios").join(name)).expect(name)
    }

    /// What the sim-server publishes of drone `i` (sim-server/src/sim.rs).
    fn msg_of(i: usize, s: &QuadState, status: Status) -> DroneStateMsg {
        let p = s.position_enu;
        let q = s.attitude.quaternion();
        DroneStateMsg {
            id: i as u32,
            flying: status == Status::Flying,
            position_enu_m: [p.x, p.y, p.z],
            velocity_enu_m_s: [s.velocity_enu.x, s.velocity_enu.y, s.velocity_enu.z],
            attitude_wxyz: [q.w, q.i, q.j, q.k],
            angular_velocity_flu_rad_s: [
                s.angular_velocity_flu.x,
                s.angular_velocity_flu.y,
                s.angular_velocity_flu.z,
            ],
            stamp_s: 0.0,
        }
    }

    /// Flies `s` with Reynolds for `ticks` ticks; at every tick each flying drone's
    /// observer, fed the published states and scans, must give the environment's
    /// observation exactly. Returns how many neighbour observations were compared.
    fn assert_matches_env(s: &Scenario, seed: u64, ticks: usize) -> usize {
        let mut env = Env::new(s, seed);
        let n = s.config.agents;
        let mut observers: Vec<HeardObserver> =
            (0..n).map(|i| HeardObserver::new(i, s, seed)).collect();
        let mut ctl = controllers::by_name("reynolds", s).expect("reynolds");
        let mut actions = vec![Action::default(); n];
        let mut compared = 0;
        for _ in 0..ticks {
            let msgs: Vec<DroneStateMsg> = env
                .states()
                .iter()
                .zip(env.status())
                .enumerate()
                .map(|(i, (st, status))| msg_of(i, st, *status))
                .collect();
            // Each drone hears every state (the cell subscriptions cover d_com), in
            // another order than the environment's.
            let current: Vec<&DroneStateMsg> = msgs.iter().rev().collect();
            for (i, want) in env.observations().iter().enumerate() {
                if !want.active {
                    continue;
                }
                let got = observe(
                    &mut observers[i],
                    env.tick(),
                    &msgs[i],
                    &current,
                    Some(&want.rays_m),
                );
                assert_eq!(&got, want, "drone {i} at tick {}", env.tick());
                compared += got.neighbours.len();
            }
            ctl.act(env.observations(), &mut actions);
            env.step(&actions);
        }
        compared
    }

    #[test]
    fn observation_equals_the_environments() {
        let s = scenario("obstacles-5.toml");
        assert!(assert_matches_env(&s, 7, 150) > 0);
    }

    #[test]
    fn observation_equals_the_environments_with_loss_and_delay() {
        // Packet loss (the shared hash) and a 3-tick delay (the agent's own delay line
        // against the environment's history), 12 drones so that K = max_neighbours
        // binds.
        let s = scenario("obstacles-20.toml");
        let mut c = s.config.clone();
        c.sensing.packet_loss = flock::realism::Param::Fixed(0.25);
        c.sensing.delay_ticks = flock::realism::IntParam::Fixed(3);
        let s = Scenario::from_config(c, &s.source)
            .expect("lossy")
            .with_agents(12)
            .expect("12");
        let compared = assert_matches_env(&s, 3, 120);
        assert!(compared > 12 * 100, "{compared} neighbour observations");
    }

    fn at(id: u32, x: f64, flying: bool) -> DroneStateMsg {
        DroneStateMsg {
            id,
            flying,
            position_enu_m: [x, 0.0, 5.0],
            velocity_enu_m_s: [0.0; 3],
            attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
            angular_velocity_flu_rad_s: [0.0; 3],
            stamp_s: 0.0,
        }
    }

    fn lossless(delay: usize) -> Scenario {
        let s = scenario("open-5.toml");
        let mut c = s.config.clone();
        c.sensing.packet_loss = flock::realism::Param::Fixed(0.0);
        c.sensing.delay_ticks = flock::realism::IntParam::Fixed(delay);
        Scenario::from_config(c, &s.source).expect("scenario")
    }

    #[test]
    fn missing_scan_reads_as_nothing_seen_and_a_scan_is_copied() {
        let s = lossless(0);
        let se = &s.config.sensing;
        let mut obs = HeardObserver::new(0, &s, 1);
        let me = at(0, 0.0, true);
        let o = observe(&mut obs, 0, &me, &[&me], None);
        assert_eq!(o.rays_m, vec![se.d_scan_m; se.rays]);
        assert!(o.neighbours.is_empty());
        let rays: Vec<f64> = (0..se.rays).map(|k| k as f64 * 0.5).collect();
        let o = observe(&mut obs, 1, &me, &[&me], Some(&rays));
        assert_eq!(o.rays_m, rays);
        assert!(o.active && o.id == 0);
    }

    #[test]
    fn neighbours_not_flying_out_of_range_or_unheard_are_left_out() {
        let s = lossless(0);
        let d_com = s.config.sensing.d_com_m;
        let mut obs = HeardObserver::new(0, &s, 1);
        let me = at(0, 0.0, true);
        let (near, landed, far) = (
            at(1, 2.0, true),
            at(2, 1.0, false),
            at(3, d_com + 0.5, true),
        );
        let o = observe(&mut obs, 0, &me, &[&far, &landed, &near, &me], None);
        let ids: Vec<usize> = o.neighbours.iter().map(|n| n.id).collect();
        assert_eq!(ids, vec![1]);
        assert_eq!(
            o.neighbours[0].rel_position_enu,
            Vector3::new(2.0, 0.0, 0.0)
        );
        assert_eq!(o.neighbours[0].distance_m, 2.0);
    }

    #[test]
    fn a_neighbour_holding_inside_the_goal_sphere_has_arrived() {
        // open-5: goal (80, 0, 6), radius 4. We are at x = 74 (z 5); a vehicle holding
        // at x = 77 (distance √(9 + 1) ≈ 3.16 m from the goal: inside) still reports
        // itself flying, as a real arrived vehicle's bridge does, and is not seen; one
        // at x = 75.5 (4.61 m: outside) is.
        for delay in [0, 2] {
            let s = lossless(delay);
            let mut obs = HeardObserver::new(0, &s, 1);
            let (me, held, coming) = (at(0, 74.0, true), at(1, 77.0, true), at(2, 75.5, true));
            for tick in 0..3 {
                let o = observe(&mut obs, tick, &me, &[&me, &held, &coming], None);
                let ids: Vec<usize> = o.neighbours.iter().map(|n| n.id).collect();
                assert_eq!(ids, vec![2], "delay {delay}, tick {tick}");
            }
        }
    }

    #[test]
    fn in_real_time_a_neighbour_holding_just_outside_the_goal_has_arrived() {
        // Goal (80, 0, 6), radius 4; a vehicle holding at x = 75.9 (4.22 m from the
        // goal) is a neighbour in lockstep, and with a 1 m hold tolerance it has arrived;
        // one passing at 1 m/s beside it (4.34 m) has not.
        let s = lossless(0);
        let me = at(0, 74.0, true);
        let held = at(1, 75.9, true);
        let mut passing = at(2, 75.9, true);
        passing.position_enu_m[1] = 1.0;
        passing.velocity_enu_m_s = [1.0, 0.0, 0.0];
        let ids = |obs: &mut HeardObserver| {
            let o = observe(obs, 0, &me, &[&me, &held, &passing], None);
            let mut v: Vec<usize> = o.neighbours.iter().map(|n| n.id).collect();
            v.sort_unstable();
            v
        };
        assert_eq!(ids(&mut HeardObserver::new(0, &s, 1)), vec![1, 2]);
        let mut tolerant = HeardObserver::new(0, &s, 1).with_hold_tolerance(1.0);
        assert_eq!(ids(&mut tolerant), vec![2]);
    }

    #[test]
    fn delayed_neighbours_are_as_old_as_the_delay_and_must_fly_now() {
        // Delay 2: at the k-th decision the neighbours are where they were at the
        // (k − 2)-th (the first ones: the oldest heard); drone 2 still appears in the
        // old snapshot after it stopped flying, and drone 3 after it went unheard:
        // neither counts.
        let s = lossless(2);
        let mut obs = HeardObserver::new(0, &s, 1);
        let me = at(0, 0.0, true);
        let seen = |o: &Observation| -> Vec<(usize, f64)> {
            o.neighbours
                .iter()
                .map(|n| (n.id, n.rel_position_enu.x))
                .collect()
        };
        let (a0, b0, c0) = (at(1, 1.0, true), at(2, 2.0, true), at(3, 3.0, true));
        let o = observe(&mut obs, 10, &me, &[&me, &a0, &b0, &c0], None);
        assert_eq!(seen(&o), vec![(1, 1.0), (2, 2.0), (3, 3.0)]);
        let (a1, b1) = (at(1, 1.5, true), at(2, 2.5, false));
        let o = observe(&mut obs, 11, &me, &[&me, &a1, &b1], None);
        assert_eq!(seen(&o), vec![(1, 1.0)]);
        let a2 = at(1, 1.75, true);
        let o = observe(&mut obs, 12, &me, &[&me, &a2], None);
        assert_eq!(seen(&o), vec![(1, 1.0)]);
        let a3 = at(1, 1.875, true);
        let o = observe(&mut obs, 13, &me, &[&me, &a3], None);
        assert_eq!(seen(&o), vec![(1, 1.5)]);
    }

    fn batch(
        episode: u32,
        tick: u64,
        cell: (i32, i32),
        states: Vec<DroneStateMsg>,
    ) -> StateBatchMsg {
        StateBatchMsg {
            episode,
            tick,
            time_s: tick as f64 * 0.02,
            cell,
            states,
        }
    }

    #[test]
    fn lockstep_takes_exactly_the_clock_tick() {
        let mut batches = BTreeMap::new();
        batches.insert((0, 0), batch(1, 5, (0, 0), vec![at(0, 0.0, true)]));
        batches.insert((1, 0), batch(1, 4, (1, 0), vec![at(1, 9.0, true)]));
        batches.insert((2, 0), batch(0, 5, (2, 0), vec![at(2, 19.0, true)]));
        batches.insert(
            (3, 0),
            batch(1, 5, (3, 0), vec![at(3, 29.0, true), at(4, 30.0, true)]),
        );
        let ids: Vec<u32> = lockstep_states(&batches, 1, 5)
            .iter()
            .map(|s| s.id)
            .collect();
        assert_eq!(ids, vec![0, 3, 4]);
    }

    #[test]
    fn real_time_keeps_the_newest_fresh_state_of_each_drone() {
        // Instants built from one base (no clock read matters): base + offsets.
        let t0 = Instant::now();
        let ms = |k: u64| t0 + Duration::from_millis(k);
        let stale = Duration::from_millis(500);
        let mut latest = BTreeMap::new();
        record_latest(
            &mut latest,
            &batch(1, 10, (0, 0), vec![at(1, 1.0, true), at(2, 2.0, true)]),
            ms(0),
            stale,
        );
        // An older tick arriving later does not replace a fresh newer state …
        record_latest(
            &mut latest,
            &batch(1, 9, (0, 0), vec![at(1, 1.5, true)]),
            ms(100),
            stale,
        );
        assert_eq!(latest[&1].state.position_enu_m[0], 1.0);
        // … but does replace a stale one, and a new episode replaces anything.
        record_latest(
            &mut latest,
            &batch(1, 8, (0, 0), vec![at(1, 1.25, true)]),
            ms(600),
            stale,
        );
        assert_eq!(
            (latest[&1].tick, latest[&1].state.position_enu_m[0]),
            (8, 1.25)
        );
        record_latest(
            &mut latest,
            &batch(2, 0, (0, 0), vec![at(2, 7.0, true)]),
            ms(650),
            stale,
        );
        assert_eq!((latest[&2].episode, latest[&2].tick), (2, 0));
        // At 700 ms: drone 1 (arrived at 600) is fresh for episode 1; drone 2 is of
        // episode 2 now. At 1200 ms drone 1 is stale (600 ms old).
        let ids = |ep, now| -> Vec<u32> {
            fresh_states(&latest, ep, now, stale)
                .iter()
                .map(|s| s.id)
                .collect()
        };
        assert_eq!(ids(1, ms(700)), vec![1]);
        assert_eq!(ids(2, ms(700)), vec![2]);
        assert_eq!(ids(1, ms(1100)), vec![1]);
        assert_eq!(ids(1, ms(1101)), Vec::<u32>::new());
        assert_eq!(ids(2, ms(1200)), Vec::<u32>::new());
    }
}
