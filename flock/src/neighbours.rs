//! Neighbour selection (thesis 3.2): which drones one drone hears this tick, in the
//! observation's order. One function, [`nearest_heard`], used by the in-process
//! environment (`Env`, over its spatial grid) and by the distributed agent (over the
//! states it received, through [`HeardObserver`], which builds its whole observation),
//! so the two cannot drift apart.
//!
//! Drone `me` at `p` hears drone `j` if j is flying, j ≠ me, ‖p_j − p‖ ≤ d_com on the
//! positions `me` knows (delayed ones, where the communication is delayed) and the
//! packet is not lost ([`CommModel::heard`], a seeded hash of (tick, me, j)); it keeps
//! the K nearest, sorted by squared distance then id. Each becomes a [`NeighbourObs`]:
//! relative position p_j − p and relative velocity v_j − v (j's known state minus
//! `me`'s own current one), distance √d².
//!
//! ```
//! use flock::neighbours::{nearest_heard, KnownState, StateList};
//! use flock::obs::CommModel;
//! use flock::scenario::Scenario;
//! use nalgebra::Vector3;
//! let s = Scenario::load(std::path::Path::new("../configs/scenarios/open-5.toml")).unwrap();
//! let mut sensing = s.config.sensing.clone();
//! (sensing.d_com_m, sensing.max_neighbours) = (10.0, 1);
//! sensing.packet_loss = flock::realism::Param::Fixed(0.0);
//! let comm = CommModel::new(&sensing, 7);
//! let at = |id, x| KnownState { id, position_enu: Vector3::new(x, 0.0, 5.0), velocity_enu: Vector3::zeros(), flying: true };
//! let heard = [at(0, 0.0), at(1, 6.0), at(2, 3.0), at(3, 30.0)];
//! let (mut cands, mut out) = (Vec::new(), Vec::new());
//! let me = &heard[0];
//! nearest_heard(0, &me.position_enu, &me.velocity_enu, &comm, 0, &StateList(&heard), &mut cands, &mut out);
//! assert_eq!(out.len(), 1);
//! assert_eq!((out[0].id, out[0].distance_m), (2, 3.0)); // K = 1: the nearest
//! ```

use std::collections::VecDeque;

use nalgebra::Vector3;

use crate::dynamics::QuadState;
use crate::grid::PointGrid;
use crate::obs::{CommModel, NeighbourObs, Observation};
use crate::realism::{EstimateError, StateNoise};
use crate::scenario::Scenario;
use crate::world::Corridor;

/// What one drone knows of the others, for [`nearest_heard`].
pub trait KnownStates {
    /// Calls `f(j, p_j)` for every flying drone `j` that may lie within `radius_m` of
    /// `centre` (a superset is fine: distances are checked), with its known position.
    /// Any order; each drone at most once.
    fn for_each_near(
        &self,
        centre: &Vector3<f64>,
        radius_m: f64,
        f: impl FnMut(usize, &Vector3<f64>),
    );
    /// The known position and velocity of drone `j` (one that
    /// [`KnownStates::for_each_near`] yielded).
    fn state(&self, j: usize) -> (Vector3<f64>, Vector3<f64>);
}

/// The K nearest drones `me` hears at `tick` (see the module docs), into `out`
/// (cleared first), nearest first; `own_position` and `own_velocity` are `me`'s
/// current state, `cands` is scratch. Looks within d_com / 2 first and widens to
/// d_com only if that holds fewer than K: the K nearest within d_com / 2 are the K
/// nearest within d_com, so the result is the same, only cheaper in a dense swarm.
#[allow(clippy::too_many_arguments)]
pub fn nearest_heard(
    me: usize,
    own_position: &Vector3<f64>,
    own_velocity: &Vector3<f64>,
    comm: &CommModel,
    tick: u64,
    known: &impl KnownStates,
    cands: &mut Vec<(f64, usize)>,
    out: &mut Vec<NeighbourObs>,
) {
    let p = own_position;
    for r in [comm.d_com_m / 2.0, comm.d_com_m] {
        cands.clear();
        let r2 = r * r;
        known.for_each_near(p, r, |j, pj| {
            if j != me {
                let d2 = (pj - p).norm_squared();
                if d2 <= r2 && comm.heard(tick, me, j) {
                    cands.push((d2, j));
                }
            }
        });
        if cands.len() >= comm.max_neighbours {
            break;
        }
    }
    comm.keep_nearest(cands);
    out.clear();
    for &(d2, j) in cands.iter() {
        let (pj, vj) = known.state(j);
        out.push(NeighbourObs {
            id: j,
            rel_position_enu: pj - p,
            rel_velocity_enu: vj - own_velocity,
            distance_m: d2.sqrt(),
        });
    }
}

/// The environment's view: flying drones in a [`PointGrid`] over `positions`
/// (indexed by id), velocities from `velocity`.
pub struct GridStates<'a, V: Fn(usize) -> Vector3<f64>> {
    /// Grid over `positions` holding the flying drones only.
    pub grid: &'a PointGrid,
    /// Known position of every drone, by id.
    pub positions: &'a [Vector3<f64>],
    /// Known velocity of drone j.
    pub velocity: V,
}

impl<V: Fn(usize) -> Vector3<f64>> KnownStates for GridStates<'_, V> {
    #[inline]
    fn for_each_near(
        &self,
        centre: &Vector3<f64>,
        radius_m: f64,
        mut f: impl FnMut(usize, &Vector3<f64>),
    ) {
        let pos = self.positions;
        self.grid
            .for_each_candidate(centre, radius_m, |j| f(j, &pos[j]));
    }

    #[inline]
    fn state(&self, j: usize) -> (Vector3<f64>, Vector3<f64>) {
        (self.positions[j], (self.velocity)(j))
    }
}

/// One drone's state as another drone knows it (received over the network).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownState {
    /// Drone id.
    pub id: usize,
    /// Position (world ENU, m), as known (possibly delayed).
    pub position_enu: Vector3<f64>,
    /// Velocity (world ENU, m/s), as known (possibly delayed).
    pub velocity_enu: Vector3<f64>,
    /// Whether it is flying now (arrived, crashed and landed drones are not heard).
    pub flying: bool,
}

/// The agent's view: a plain list of received states (any order; ids unique).
#[derive(Debug, Clone, Copy)]
pub struct StateList<'a>(pub &'a [KnownState]);

impl KnownStates for StateList<'_> {
    fn for_each_near(
        &self,
        _centre: &Vector3<f64>,
        _radius_m: f64,
        mut f: impl FnMut(usize, &Vector3<f64>),
    ) {
        for s in self.0.iter().filter(|s| s.flying) {
            f(s.id, &s.position_enu);
        }
    }

    fn state(&self, j: usize) -> (Vector3<f64>, Vector3<f64>) {
        self.0
            .iter()
            .find(|s| s.id == j)
            .map_or_else(Default::default, |s| (s.position_enu, s.velocity_enu))
    }
}

/// Slower than this (m/s), a drone heard near the goal is holding there
/// ([`HeardObserver::with_hold_tolerance`]).
pub const HOLD_SPEED_M_S: f64 = 0.3;

/// One drone's observations over an episode from the states it receives (the
/// distributed agent's path; it keeps the delay line): the same
/// [`Observation::reset_from_state`] and [`nearest_heard`] as `Env`, so the
/// observation equals the environment's for the same states.
#[derive(Debug, Clone)]
pub struct HeardObserver {
    me: usize,
    comm: CommModel,
    corridor: Corridor,
    goal: Vector3<f64>,
    /// Goal radius d_max^g (m): a drone heard inside it has arrived.
    goal_radius_m: f64,
    /// Real vehicles: a drone heard holding (slower than [`HOLD_SPEED_M_S`]) within this
    /// much beyond the goal radius has arrived too (0: only inside the radius).
    hold_tolerance_m: f64,
    rays: usize,
    d_scan_m: f64,
    delay_ticks: usize,
    /// The heard states of the last `delay_ticks + 1` observations, oldest first.
    history: VecDeque<Vec<KnownState>>,
    known: Vec<KnownState>,
    cands: Vec<(f64, usize)>,
    /// The scenario's own-state and neighbour noise and this drone's estimate error
    /// (`[realism.noise]`): the same pure functions of seed, tick and ids the
    /// environment applies. Scan noise arrives in the scans.
    noise: Option<(StateNoise, EstimateError)>,
}

impl HeardObserver {
    /// The observer of drone `me` in the episode of `scenario` with seed `episode_seed`
    /// (the packet-loss stream derives from it, as in the environment).
    pub fn new(me: usize, scenario: &Scenario, episode_seed: u64) -> Self {
        let se = &scenario.config.sensing;
        let comm = CommModel::new(se, episode_seed);
        Self {
            me,
            delay_ticks: comm.delay_ticks,
            noise: StateNoise::new(
                &scenario.config.realism.noise,
                episode_seed,
                scenario.control_dt_s(),
            )
            .map(|n| {
                let e = n.estimate(me);
                (n, e)
            }),
            comm,
            corridor: Corridor::of(scenario),
            goal: Vector3::from(scenario.config.goal.position_enu_m),
            goal_radius_m: scenario.config.goal.radius_m,
            hold_tolerance_m: 0.0,
            rays: se.rays,
            d_scan_m: se.d_scan_m,
            history: VecDeque::new(),
            known: Vec::new(),
            cands: Vec::new(),
        }
    }

    /// For real vehicles (the agent's real-time mode): a drone heard slower than
    /// [`HOLD_SPEED_M_S`] within `m` beyond the goal radius counts as arrived as well.
    /// A real vehicle holds where it arrived, at the sphere's surface, within its
    /// autopilot's hold accuracy: ArduCopter's GUIDED hold drifted 0.05–0.3 m outward,
    /// and two such drones, seen as neighbours, kept a third from the goal until it
    /// timed out. Not for lockstep runs, where the model's arrived drones have left the
    /// world and parity with it is exact.
    pub fn with_hold_tolerance(mut self, m: f64) -> Self {
        self.hold_tolerance_m = m.max(0.0);
        self
    }

    /// The observation at `tick` of drone `me`, whose own state is `own`, from the
    /// states heard this tick (`current`, ids unique, `me` included or not) and its
    /// scan (`None`: missing or not of this tick, read as every ray at d_scan, nothing
    /// seen). With a delay of d ticks the neighbours' positions and velocities are
    /// those of d observations ago (fewer at the start), and a neighbour counts only
    /// if it is in `current` and flying now, as in the environment. A drone heard inside
    /// the goal sphere counts as arrived, not flying, whatever its flag: in the
    /// environment every drone inside it has arrived and left the world, while a real
    /// vehicle that arrived holds there in the air (its bridge reports it flying), and
    /// its neighbours must not see what the model never shows them.
    pub fn observe(
        &mut self,
        tick: u64,
        own: &QuadState,
        current: &[KnownState],
        scan: Option<&[f64]>,
    ) -> Observation {
        let d = self.delay_ticks;
        let (goal, r2) = (self.goal, self.goal_radius_m * self.goal_radius_m);
        let r_hold = self.goal_radius_m + self.hold_tolerance_m;
        let flying_now = |c: &KnownState| {
            let d2 = (c.position_enu - goal).norm_squared();
            let holding = d2 <= r_hold * r_hold && c.velocity_enu.norm() < HOLD_SPEED_M_S;
            c.flying && d2 > r2 && !holding
        };
        let known: &[KnownState] = if d == 0 {
            self.known.clear();
            self.known.extend(current.iter().map(|c| KnownState {
                flying: flying_now(c),
                ..*c
            }));
            &self.known
        } else {
            self.history.push_back(current.to_vec());
            while self.history.len() > d + 1 {
                self.history.pop_front();
            }
            self.known.clear();
            if let Some(snap) = self.history.front() {
                self.known.extend(snap.iter().map(|s| KnownState {
                    flying: current.iter().any(|c| c.id == s.id && flying_now(c)),
                    ..*s
                }));
            }
            &self.known
        };
        let mut o = Observation::default();
        o.reset_from_state(self.me, true, own, &self.corridor, &self.goal);
        nearest_heard(
            self.me,
            &own.position_enu,
            &own.velocity_enu,
            &self.comm,
            tick,
            &StateList(known),
            &mut self.cands,
            &mut o.neighbours,
        );
        match scan {
            Some(rays) => o.rays_m.extend_from_slice(rays),
            None => o.rays_m.resize(self.rays, self.d_scan_m),
        }
        if let Some((n, e)) = &mut self.noise {
            e.advance_to(n, tick);
            n.apply(&mut o, own, e, tick, &self.corridor, &self.goal);
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use proptest::prelude::*;

    fn comm(d_com_m: f64, k: usize, loss: f64, seed: u64) -> CommModel {
        let s = Scenario::load(std::path::Path::new("../configs/scenarios/open-5.toml"))
            .expect("open-5");
        let mut se = s.config.sensing.clone();
        se.d_com_m = d_com_m;
        se.max_neighbours = k;
        se.packet_loss = crate::realism::Param::Fixed(loss);
        CommModel::new(&se, seed)
    }

    fn known(id: usize, p: [f64; 3], v: [f64; 3], flying: bool) -> KnownState {
        KnownState {
            id,
            position_enu: Vector3::from(p),
            velocity_enu: Vector3::from(v),
            flying,
        }
    }

    #[test]
    fn hand_made_neighbourhood_gives_the_hand_computed_neighbours() {
        // Drone 0 at (0, 0, 5) flying at (1, 0, 0); d_com 10, K = 2, no loss.
        //   1: 6 m east, flying, v (1, 1, 0)   → heard, distance 6
        //   2: 3 m north, NOT flying           → not heard
        //   3: (0, 0, 9): 4 m above, v (0,0,1) → heard, distance 4
        //   4: 11 m west                       → beyond d_com
        //   5: (−6, 0, 5): 6 m, ties with 1    → the tie goes to the lower id (1), K = 2
        let c = comm(10.0, 2, 0.0, 1);
        let list = [
            known(5, [-6.0, 0.0, 5.0], [0.0; 3], true),
            known(4, [-11.0, 0.0, 5.0], [0.0; 3], true),
            known(3, [0.0, 0.0, 9.0], [0.0, 0.0, 1.0], true),
            known(2, [0.0, 3.0, 5.0], [0.0; 3], false),
            known(1, [6.0, 0.0, 5.0], [1.0, 1.0, 0.0], true),
            known(0, [0.0, 0.0, 5.0], [1.0, 0.0, 0.0], true),
        ];
        let (p, v) = (Vector3::new(0.0, 0.0, 5.0), Vector3::new(1.0, 0.0, 0.0));
        let (mut cands, mut out) = (
            Vec::new(),
            vec![NeighbourObs {
                id: 99,
                rel_position_enu: Vector3::zeros(),
                rel_velocity_enu: Vector3::zeros(),
                distance_m: 0.0,
            }],
        );
        nearest_heard(0, &p, &v, &c, 3, &StateList(&list), &mut cands, &mut out);
        let want = vec![
            NeighbourObs {
                id: 3,
                rel_position_enu: Vector3::new(0.0, 0.0, 4.0),
                rel_velocity_enu: Vector3::new(-1.0, 0.0, 1.0),
                distance_m: 4.0,
            },
            NeighbourObs {
                id: 1,
                rel_position_enu: Vector3::new(6.0, 0.0, 0.0),
                rel_velocity_enu: Vector3::new(0.0, 1.0, 0.0),
                distance_m: 6.0,
            },
        ];
        assert_eq!(out, want);
        // K = 3 takes drone 5 as well, after 1; nothing of 2 or 4.
        let c3 = comm(10.0, 3, 0.0, 1);
        nearest_heard(0, &p, &v, &c3, 3, &StateList(&list), &mut cands, &mut out);
        let ids: Vec<usize> = out.iter().map(|n| n.id).collect();
        assert_eq!(ids, vec![3, 1, 5]);
    }

    /// An independent implementation: every flying other drone, the range and the
    /// loss hash tested directly, sorted by (squared distance, id), the first K.
    fn brute_force(me: usize, list: &[KnownState], c: &CommModel, tick: u64) -> Vec<NeighbourObs> {
        let own = list.iter().find(|s| s.id == me).expect("me");
        let mut all: Vec<(f64, &KnownState)> = list
            .iter()
            .filter(|s| s.flying && s.id != me && c.heard(tick, me, s.id))
            .map(|s| ((s.position_enu - own.position_enu).norm_squared(), s))
            .filter(|(d2, _)| *d2 <= c.d_com_m * c.d_com_m)
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.id.cmp(&b.1.id)));
        all.iter()
            .take(c.max_neighbours)
            .map(|(d2, s)| NeighbourObs {
                id: s.id,
                rel_position_enu: s.position_enu - own.position_enu,
                rel_velocity_enu: s.velocity_enu - own.velocity_enu,
                distance_m: d2.sqrt(),
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Grid (the env's view), list (the agent's, in shuffled order) and brute
        /// force agree exactly, with packet loss and drones that are not flying.
        #[test]
        fn grid_list_and_brute_force_agree(
            pts in proptest::collection::vec(
                ((-30.0f64..30.0, -30.0f64..30.0, 0.0f64..10.0), (-3.0f64..3.0, -3.0f64..3.0), 0u8..10),
                2..60,
            ),
            k in 1usize..9,
            d_com in 2.0f64..15.0,
            loss in prop_oneof![Just(0.0), 0.0f64..0.6],
            tick in 0u64..1000,
            seed in 0u64..1000,
            rot in 0usize..60,
        ) {
            let c = comm(d_com, k, loss, seed);
            let list: Vec<KnownState> = pts
                .iter()
                .enumerate()
                .map(|(i, ((x, y, z), (vx, vy), f))| {
                    known(i, [*x, *y, *z], [*vx, *vy, 0.0], i == 0 || *f > 1)
                })
                .collect();
            let positions: Vec<Vector3<f64>> = list.iter().map(|s| s.position_enu).collect();
            let mut grid = PointGrid::default();
            grid.rebuild(d_com / 2.0, &positions, |i| list[i].flying);
            let g = GridStates { grid: &grid, positions: &positions, velocity: |j: usize| list[j].velocity_enu };
            let mut shuffled = list.clone();
            shuffled.rotate_left(rot % list.len());
            shuffled.reverse();
            let (mut cands, mut a, mut b) = (Vec::new(), Vec::new(), Vec::new());
            for me in [0, list.len() - 1] {
                let own = &list[me];
                nearest_heard(me, &own.position_enu, &own.velocity_enu, &c, tick, &g, &mut cands, &mut a);
                nearest_heard(me, &own.position_enu, &own.velocity_enu, &c, tick, &StateList(&shuffled), &mut cands, &mut b);
                let want = brute_force(me, &list, &c, tick);
                prop_assert_eq!(&a, &want);
                prop_assert_eq!(&b, &want);
            }
        }
    }
}
