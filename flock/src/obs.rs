//! The observation of one drone: what it knows locally (POMDP), in a structured
//! form for rule-based controllers and as a fixed-size flat vector for learned
//! policies.
//!
//! # Flat layout, version [`OBS_LAYOUT_VERSION`]
//! With K = `sensing.max_neighbours` and R = `sensing.rays`, the vector has
//! `9 + 7·K + R + 4` entries (see [`ObsLayout`]), all world-frame (ENU) and scaled to
//! roughly [−1, 1]:
//!
//! | slice | entries | content |
//! |---|---|---|
//! | self | 9 | velocity / v_max (3), roll, pitch (rad, 2), cos yaw, sin yaw (2), corridor lateral offset / half-width, vertical offset / half-height (2) |
//! | neighbours | 7 per slot, K slots, nearest first | relative position / d_com (3), relative velocity / (2 v_max) (3), mask (1 = present) |
//! | rays | R | hit distance / d_scan (1 = nothing within range), ray k at heading − θ/2 + (k + ½)·θ/R |
//! | goal | 4 | unit direction to the goal (3), min(distance, clip) / clip (1) |
//!
//! Empty neighbour slots are all zeros. The layout version is recorded in every
//! checkpoint; a change of any slice bumps it.

use nalgebra::Vector3;

/// Version of the flat observation layout.
pub const OBS_LAYOUT_VERSION: u32 = 1;

/// One observed neighbour (as received, possibly delayed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeighbourObs {
    /// Neighbour id.
    pub id: usize,
    /// Its position minus ours (ENU, m).
    pub rel_position_enu: Vector3<f64>,
    /// Its velocity minus ours (ENU, m/s).
    pub rel_velocity_enu: Vector3<f64>,
    /// Distance (m).
    pub distance_m: f64,
}

/// Everything one drone observes at a control tick.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observation {
    /// Drone id.
    pub id: usize,
    /// Whether the drone is still flying (arrived and crashed drones are inactive).
    pub active: bool,
    /// Own velocity (ENU, m/s).
    pub velocity_enu: Vector3<f64>,
    /// Own roll and pitch (rad).
    pub roll_pitch_rad: [f64; 2],
    /// Own heading (yaw, rad, ENU: 0 = east, counter-clockwise).
    pub yaw_rad: f64,
    /// Lateral offset from the corridor axis (m, + = left of the axis).
    pub corridor_lateral_m: f64,
    /// Vertical offset from the corridor axis (m, + = above).
    pub corridor_vertical_m: f64,
    /// Neighbours heard this tick, nearest first, at most K.
    pub neighbours: Vec<NeighbourObs>,
    /// Range of each ray (m); `d_scan` when nothing is within range.
    pub rays_m: Vec<f64>,
    /// Unit vector towards the goal (ENU).
    pub goal_direction_enu: Vector3<f64>,
    /// Distance to the goal centre (m).
    pub goal_distance_m: f64,
}

/// Sizes and scales of the flat observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObsLayout {
    /// K neighbour slots.
    pub max_neighbours: usize,
    /// R rays.
    pub rays: usize,
    /// Scale of velocities (v_max).
    pub v_max_m_s: f64,
    /// Scale of relative positions (d_com).
    pub d_com_m: f64,
    /// Scale of ray ranges (d_scan).
    pub d_scan_m: f64,
    /// Corridor half-width.
    pub half_width_m: f64,
    /// Corridor half-height.
    pub half_height_m: f64,
    /// Goal distance clip.
    pub goal_clip_m: f64,
}

impl ObsLayout {
    /// Self-state entries.
    pub const SELF: usize = 9;
    /// Entries per neighbour slot.
    pub const NEIGHBOUR: usize = 7;
    /// Goal entries.
    pub const GOAL: usize = 4;

    /// Builds the layout of a scenario.
    pub fn of(s: &crate::scenario::Scenario) -> Self {
        let c = &s.config;
        Self {
            max_neighbours: c.sensing.max_neighbours,
            rays: c.sensing.rays,
            v_max_m_s: c.v_max_m_s,
            d_com_m: c.sensing.d_com_m,
            d_scan_m: c.sensing.d_scan_m,
            half_width_m: c.corridor.half_width_m,
            half_height_m: c.corridor.half_height_m,
            goal_clip_m: c.goal.distance_clip_m,
        }
    }

    /// Total length of the flat vector.
    pub fn len(&self) -> usize {
        Self::SELF + Self::NEIGHBOUR * self.max_neighbours + self.rays + Self::GOAL
    }

    /// Never empty (the self and goal slices always exist).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes `o` into `out` (length [`ObsLayout::len`]).
    pub fn write(&self, o: &Observation, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.len());
        let mut k = 0;
        let mut put = |v: f64| {
            out[k] = v as f32;
            k += 1;
        };
        let iv = 1.0 / self.v_max_m_s;
        for v in o.velocity_enu.iter() {
            put(v * iv);
        }
        put(o.roll_pitch_rad[0]);
        put(o.roll_pitch_rad[1]);
        put(o.yaw_rad.cos());
        put(o.yaw_rad.sin());
        put(o.corridor_lateral_m / self.half_width_m);
        put(o.corridor_vertical_m / self.half_height_m);
        for slot in 0..self.max_neighbours {
            if let Some(n) = o.neighbours.get(slot) {
                for v in n.rel_position_enu.iter() {
                    put(v / self.d_com_m);
                }
                for v in n.rel_velocity_enu.iter() {
                    put(v * iv * 0.5);
                }
                put(1.0);
            } else {
                for _ in 0..Self::NEIGHBOUR {
                    put(0.0);
                }
            }
        }
        for r in 0..self.rays {
            put(o.rays_m.get(r).map_or(1.0, |d| d / self.d_scan_m));
        }
        for v in o.goal_direction_enu.iter() {
            put(*v);
        }
        put(o.goal_distance_m.min(self.goal_clip_m) / self.goal_clip_m);
    }
}

/// World-frame angle (rad) of ray `k` of `rays` over a field of view `fov_rad`
/// centred on `yaw_rad`.
#[inline]
pub fn ray_angle(yaw_rad: f64, fov_rad: f64, rays: usize, k: usize) -> f64 {
    yaw_rad - fov_rad / 2.0 + (k as f64 + 0.5) * fov_rad / rays as f64
}

impl Observation {
    /// Sets the self, corridor and goal parts from drone `id`'s state and clears the
    /// neighbours and rays (filled by the caller: [`CommModel`] and the scan).
    pub fn reset_from_state(
        &mut self,
        id: usize,
        active: bool,
        state: &crate::dynamics::QuadState,
        corridor: &crate::world::Corridor,
        goal: &Vector3<f64>,
    ) {
        let p = state.position_enu;
        self.id = id;
        self.active = active;
        self.neighbours.clear();
        self.rays_m.clear();
        self.velocity_enu = state.velocity_enu;
        let (roll, pitch) = state.roll_pitch_rad();
        self.roll_pitch_rad = [roll, pitch];
        self.yaw_rad = state.yaw_rad();
        let (_, lat, ver) = corridor.offsets(&p);
        self.corridor_lateral_m = lat;
        self.corridor_vertical_m = ver;
        let to_goal = goal - p;
        let gd = to_goal.norm();
        self.goal_distance_m = gd;
        self.goal_direction_enu = if gd > 1e-9 {
            to_goal / gd
        } else {
            Vector3::zeros()
        };
    }
}

/// Seed label of the packet-loss stream.
const LOSS_STREAM: u64 = 2;

/// The communication model (thesis 3.2): a message from `sender` reaches
/// `receiver` if they are within d_com and it is not lost; the receiver keeps the K
/// nearest. Losses are a hash of (episode seed, tick, receiver, sender), so the
/// in-process environment and a distributed agent drop exactly the same messages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommModel {
    /// Communication range (m).
    pub d_com_m: f64,
    /// K.
    pub max_neighbours: usize,
    /// Loss probability.
    pub packet_loss: f64,
    loss_seed: u64,
}

impl CommModel {
    /// The model of a scenario's sensing config for one episode.
    pub fn new(sensing: &crate::scenario::SensingConfig, episode_seed: u64) -> Self {
        Self {
            d_com_m: sensing.d_com_m,
            max_neighbours: sensing.max_neighbours,
            packet_loss: sensing.packet_loss,
            loss_seed: crate::rng::derive_seed(episode_seed, &[LOSS_STREAM]),
        }
    }

    /// Whether `receiver` hears `sender` at `tick` (range not checked).
    #[inline]
    pub fn heard(&self, tick: u64, receiver: usize, sender: usize) -> bool {
        self.packet_loss <= 0.0
            || crate::rng::hash_uniform(self.loss_seed, tick, receiver as u64, sender as u64)
                >= self.packet_loss
    }

    /// Reduces `cands` — (squared distance, id) of heard senders within d_com, any
    /// order — to the K nearest, sorted by distance then id.
    pub fn keep_nearest(&self, cands: &mut Vec<(f64, usize)>) {
        let k = self.max_neighbours;
        let by = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if cands.len() > k && k > 0 {
            cands.select_nth_unstable_by(k - 1, by);
        }
        cands.truncate(k);
        cands.sort_unstable_by(by);
    }
}
