//! The observation of one drone: what it knows locally (POMDP), in a structured
//! form for rule-based controllers and as a fixed-size flat vector for learned
//! policies.
//!
//! # Flat layout, version [`OBS_LAYOUT_VERSION`]
//! Egocentric: every vector is expressed in the drone's heading frame H — forward
//! f = (cos ψ, sin ψ, 0), left l = (−sin ψ, cos ψ, 0), up z — so a policy sees the
//! same numbers for the same local situation whichever way the corridor points, and
//! ray k always looks the same way relative to its inputs (the model's nose follows
//! its velocity, so "forward" is where it flies). A learned policy's action is in
//! H too ([`heading_to_world`]). With K = `sensing.max_neighbours` and R =
//! `sensing.rays`, the vector has `12 + 8·K + R + 4` entries (see [`ObsLayout`]),
//! scaled to roughly [−1, 1]:
//!
//! | slice | entries | content |
//! |---|---|---|
//! | self | 12 | velocity in H / v_max (3), roll, pitch (rad, 2), corridor offset from the nearest segment in H: lateral offset vector (f, l) / half-width (2), vertical offset / half-height (1), nearest segment's direction in H (f, l) (2), next segment's direction in H (f, l) (2; the nearest segment's own on the last segment) |
//! | neighbours | 8 per slot, K slots, nearest first | relative position in H / d_com (3), relative velocity in H / (2 v_max) (3), distance / d_com (1), mask (1 = present) |
//! | rays | R | hit distance / d_scan (1 = nothing within range), ray k at heading − θ/2 + (k + ½)·θ/R |
//! | goal | 4 | unit direction to the goal in H (3), min(distance, clip) / clip (1) |
//!
//! Version 4 (opt-in: `trainer train --obs-layout 4`) has a self slice of 13: the
//! lateral offset vector points along the direction the offset grows in (radial from
//! the vertex around the outside of a bend, [`Observation::corridor_left_xy`], rather
//! than the segment's normal), and after the next segment's direction comes the
//! distance to the bend, clamp(distance to the nearest segment's end / (4 ·
//! half-width), −1, 1) (1 on the last segment), so a policy can time a turn.
//!
//! Version 5 (opt-in: `trainer train --obs-layout 5`) is version 4 with the route's
//! direction in the goal slice instead of the straight line to the goal: before the
//! last segment of a corridor with bends, the direction a follower of the corridor
//! takes ([`Observation::route_direction_enu`]: the nearest segment's, turning towards
//! the next one's within one half-width of the bend, as the baselines' guidance does);
//! on the last segment, and on a straight corridor, the goal's direction as before.
//! The distance entry is still the straight-line distance to the goal. A policy then
//! sees the same kind of input on any polyline, however its bends place the goal.
//!
//! Empty neighbour slots are all zeros. The layout version is recorded in every
//! checkpoint; a change of any slice bumps it. Version 1 was world-frame ENU, 9 +
//! 7·K + R + 4 entries. Version 2 is version 3 without the next segment's direction
//! (a self slice of 10 entries, `10 + 8·K + R + 4` in all); it is still written for
//! checkpoints trained with it ([`ObsLayout::with_version`]), so the policies shipped
//! with version 2 fly exactly as before (on a straight corridor the nearest segment
//! is the whole axis).

use nalgebra::Vector3;

/// Version of the flat observation layout a fresh training run writes by default.
pub const OBS_LAYOUT_VERSION: u32 = 3;

/// Every layout version [`ObsLayout::write`] can produce (checkpoints trained with one
/// of them load).
pub const SUPPORTED_LAYOUT_VERSIONS: [u32; 4] = [2, 3, 4, 5];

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
    /// Horizontal unit vector along the nearest corridor segment, towards the goal
    /// (ENU x, y); zeros when unknown.
    pub corridor_axis_xy: [f64; 2],
    /// Horizontal unit vector along the segment after the nearest one (the nearest
    /// one's own on the last segment; ENU x, y); zeros when unknown.
    pub corridor_next_axis_xy: [f64; 2],
    /// Horizontal unit vector along which `corridor_lateral_m` grows (the nearest
    /// segment's left, or from the vertex towards the drone around the outside of a
    /// bend: [`crate::world::CorridorFix::left_xy`]; ENU x, y); zeros when unknown.
    pub corridor_left_xy: [f64; 2],
    /// Along-track distance to the end of the nearest segment, the next bend (m;
    /// negative past it, infinite on the last segment: [`crate::world::CorridorFix::to_bend_m`]).
    pub corridor_to_bend_m: f64,
    /// Corridor segments after the nearest one (0 on the last segment, and always on
    /// a straight corridor).
    pub corridor_segments_left: usize,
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
    /// Layout version written (one of [`SUPPORTED_LAYOUT_VERSIONS`]).
    pub version: u32,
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
    /// Self-state entries of the current layout.
    pub const SELF: usize = 12;
    /// Self-state entries of layout version 2.
    pub const SELF_V2: usize = 10;
    /// Self-state entries of layout versions 4 and 5.
    pub const SELF_V4: usize = 13;
    /// Layout version 4's scale of the distance to the bend, in half-widths.
    pub const BEND_CLIP_HALF_WIDTHS: f64 = 4.0;
    /// Entries per neighbour slot.
    pub const NEIGHBOUR: usize = 8;
    /// Goal entries.
    pub const GOAL: usize = 4;

    /// Builds the layout of a scenario (version [`OBS_LAYOUT_VERSION`]).
    pub fn of(s: &crate::scenario::Scenario) -> Self {
        let c = &s.config;
        Self {
            version: OBS_LAYOUT_VERSION,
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

    /// The same layout written as version `version`; `None` if it is not one of
    /// [`SUPPORTED_LAYOUT_VERSIONS`].
    pub fn with_version(self, version: u32) -> Option<Self> {
        SUPPORTED_LAYOUT_VERSIONS
            .contains(&version)
            .then_some(Self { version, ..self })
    }

    /// Self-state entries of this layout's version.
    pub fn self_len(&self) -> usize {
        match self.version {
            2 => Self::SELF_V2,
            4 | 5 => Self::SELF_V4,
            _ => Self::SELF,
        }
    }

    /// Total length of the flat vector.
    pub fn len(&self) -> usize {
        self.self_len() + Self::NEIGHBOUR * self.max_neighbours + self.rays + Self::GOAL
    }

    /// Never empty (the self and goal slices always exist).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes `o` into `out` (length [`ObsLayout::len`]).
    pub fn write(&self, o: &Observation, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.len());
        let (c, sn) = (o.yaw_rad.cos(), o.yaw_rad.sin());
        // World (x, y) → heading frame (forward, left).
        let h = |x: f64, y: f64| (c * x + sn * y, -sn * x + c * y);
        let mut k = 0;
        let mut put = |v: f64| {
            out[k] = v as f32;
            k += 1;
        };
        let iv = 1.0 / self.v_max_m_s;
        let v = o.velocity_enu;
        let (vf, vl) = h(v.x, v.y);
        put(vf * iv);
        put(vl * iv);
        put(v.z * iv);
        put(o.roll_pitch_rad[0]);
        put(o.roll_pitch_rad[1]);
        let [ax, ay] = o.corridor_axis_xy;
        // The lateral offset as a vector: `lateral` metres along the axis' left normal
        // (versions 4 and 5: along the direction the offset grows in, where it is known).
        let lat = o.corridor_lateral_m / self.half_width_m;
        let [gx, gy] = match o.corridor_left_xy {
            g if self.version >= 4 && (g[0] != 0.0 || g[1] != 0.0) => g,
            _ => [-ay, ax],
        };
        let (lf, ll) = h(gx * lat, gy * lat);
        put(lf);
        put(ll);
        put(o.corridor_vertical_m / self.half_height_m);
        let (af, al) = h(ax, ay);
        put(af);
        put(al);
        if self.version != 2 {
            let [nx, ny] = o.corridor_next_axis_xy;
            let (nf, nl) = h(nx, ny);
            put(nf);
            put(nl);
        }
        if self.version >= 4 {
            let clip = Self::BEND_CLIP_HALF_WIDTHS * self.half_width_m;
            put(if o.corridor_segments_left == 0 {
                1.0
            } else {
                (o.corridor_to_bend_m / clip).clamp(-1.0, 1.0)
            });
        }
        for slot in 0..self.max_neighbours {
            if let Some(n) = o.neighbours.get(slot) {
                let p = n.rel_position_enu;
                let (pf, pl) = h(p.x, p.y);
                put(pf / self.d_com_m);
                put(pl / self.d_com_m);
                put(p.z / self.d_com_m);
                let w = n.rel_velocity_enu;
                let (wf, wl) = h(w.x, w.y);
                put(wf * iv * 0.5);
                put(wl * iv * 0.5);
                put(w.z * iv * 0.5);
                put(n.distance_m / self.d_com_m);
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
        let g = if self.version == 5 {
            o.route_direction_enu(self.half_width_m)
        } else {
            o.goal_direction_enu
        };
        let (gf, gl) = h(g.x, g.y);
        put(gf);
        put(gl);
        put(g.z);
        put(o.goal_distance_m.min(self.goal_clip_m) / self.goal_clip_m);
    }
}

/// A vector given in the heading frame of yaw `yaw_rad` (forward, left, up), in
/// world ENU: the inverse of the rotation [`ObsLayout::write`] applies.
#[inline]
pub fn heading_to_world(yaw_rad: f64, v: &Vector3<f64>) -> Vector3<f64> {
    let (c, s) = (yaw_rad.cos(), yaw_rad.sin());
    Vector3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

/// World-frame angle (rad) of ray `k` of `rays` over a field of view `fov_rad`
/// centred on `yaw_rad`.
#[inline]
pub fn ray_angle(yaw_rad: f64, fov_rad: f64, rays: usize, k: usize) -> f64 {
    yaw_rad - fov_rad / 2.0 + (k as f64 + 0.5) * fov_rad / rays as f64
}

impl Observation {
    /// Where the corridor leads from here, horizontally (ENU; a blend of two unit
    /// vectors, not normalised): before the last segment of a corridor with bends, the
    /// nearest segment's direction, turning linearly towards the next segment's within
    /// one half-width `half_width_m` of the bend (the next direction alone at the bend
    /// and past it), so a follower takes the bend round instead of overshooting to the
    /// outer wall. `None` on the last segment and on a straight corridor, where the
    /// route leads to the goal.
    pub fn route_axis_xy(&self, half_width_m: f64) -> Option<Vector3<f64>> {
        if self.corridor_segments_left == 0 {
            return None;
        }
        let [ax, ay] = self.corridor_axis_xy;
        let [nx, ny] = self.corridor_next_axis_xy;
        let s = (1.0 - self.corridor_to_bend_m / half_width_m).clamp(0.0, 1.0);
        Some(Vector3::new(ax, ay, 0.0) * (1.0 - s) + Vector3::new(nx, ny, 0.0) * s)
    }

    /// Unit direction of the route ([`Observation::route_axis_xy`] normalised); the goal
    /// direction where the route leads to the goal (or the blend vanishes, which a
    /// bend of at most 90° never gives).
    pub fn route_direction_enu(&self, half_width_m: f64) -> Vector3<f64> {
        if let Some(d) = self.route_axis_xy(half_width_m) {
            let n = d.norm();
            if n > 1e-9 {
                return d / n;
            }
        }
        self.goal_direction_enu
    }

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
        let f = corridor.locate(&p);
        self.corridor_lateral_m = f.lateral_m;
        self.corridor_vertical_m = f.vertical_m;
        self.corridor_axis_xy = [f.dir_xy.x, f.dir_xy.y];
        self.corridor_next_axis_xy = [f.next_dir_xy.x, f.next_dir_xy.y];
        self.corridor_left_xy = [f.left_xy.x, f.left_xy.y];
        self.corridor_to_bend_m = f.to_bend_m;
        self.corridor_segments_left = corridor.segments.len() - 1 - f.segment;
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
    /// Loss probability (the episode's draw of `sensing.packet_loss`).
    pub packet_loss: f64,
    /// Age of received messages in control ticks (the episode's draw of
    /// `sensing.delay_ticks`).
    pub delay_ticks: usize,
    loss_seed: u64,
}

impl CommModel {
    /// The model of a scenario's sensing config for one episode (packet loss and delay
    /// drawn from the episode seed where they are ranges).
    pub fn new(sensing: &crate::scenario::SensingConfig, episode_seed: u64) -> Self {
        Self {
            d_com_m: sensing.d_com_m,
            max_neighbours: sensing.max_neighbours,
            packet_loss: sensing
                .packet_loss
                .draw(episode_seed, "sensing.packet_loss"),
            delay_ticks: sensing
                .delay_ticks
                .draw(episode_seed, "sensing.delay_ticks"),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A version-2 layout (the hand-written vectors below were written for it).
    fn layout() -> ObsLayout {
        ObsLayout {
            version: 2,
            max_neighbours: 2,
            rays: 3,
            v_max_m_s: 2.0,
            d_com_m: 8.0,
            d_scan_m: 6.0,
            half_width_m: 4.0,
            half_height_m: 2.0,
            goal_clip_m: 20.0,
        }
    }

    /// Rotates the horizontal part of `v` by `a` about z.
    fn rot(a: f64, v: Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            a.cos() * v.x - a.sin() * v.y,
            a.sin() * v.x + a.cos() * v.y,
            v.z,
        )
    }

    fn obs(a: f64) -> Observation {
        let nb = |id, p: Vector3<f64>, v: Vector3<f64>| NeighbourObs {
            id,
            rel_position_enu: rot(a, p),
            rel_velocity_enu: rot(a, v),
            distance_m: p.norm(),
        };
        let axis = rot(a, Vector3::new(0.6, 0.8, 0.0));
        let next = rot(a, Vector3::new(-0.8, 0.6, 0.0));
        Observation {
            id: 0,
            active: true,
            velocity_enu: rot(a, Vector3::new(1.0, 0.5, -0.2)),
            roll_pitch_rad: [0.05, -0.1],
            yaw_rad: 0.3 + a,
            corridor_lateral_m: 2.0,
            corridor_vertical_m: -1.0,
            corridor_axis_xy: [axis.x, axis.y],
            corridor_next_axis_xy: [next.x, next.y],
            corridor_left_xy: [-axis.y, axis.x],
            corridor_to_bend_m: 12.0,
            corridor_segments_left: 1,
            neighbours: vec![nb(
                1,
                Vector3::new(2.0, 0.0, 0.0),
                Vector3::new(0.0, 1.0, 0.0),
            )],
            rays_m: vec![6.0, 3.0, 1.5],
            goal_direction_enu: rot(a, Vector3::new(0.0, 1.0, 0.0)),
            goal_distance_m: 10.0,
        }
    }

    #[test]
    fn flat_vector_is_egocentric_with_hand_computed_entries() {
        // Yaw 90° (nose north): world north is "forward", world east is "right" (−left).
        let mut o = obs(0.0);
        o.yaw_rad = std::f64::consts::FRAC_PI_2;
        o.corridor_axis_xy = [1.0, 0.0]; // corridor along +x (east)
        let l = layout();
        assert_eq!(l.len(), 10 + 8 * 2 + 3 + 4);
        let mut v = vec![0.0f32; l.len()];
        l.write(&o, &mut v);
        let want: Vec<f32> = vec![
            // velocity (1, 0.5, −0.2) → forward 0.5, left −1, up −0.2; / v_max 2
            0.25, -0.5, -0.1, 0.05, -0.1,
            // lateral 2 m left of an east axis = +y (north) = forward; / half-width 4
            0.5, 0.0, -0.5, // axis east = right: forward 0, left −1
            0.0, -1.0,
            // neighbour 2 m east = right, moving north = forward; distance 2 / 8
            0.0, -0.25, 0.0, 0.25, 0.0, 0.0, 0.25, 1.0, // empty slot
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, // rays / 6
            1.0, 0.5, 0.25, // goal north = forward; 10 / 20
            1.0, 0.0, 0.0, 0.5,
        ];
        for (k, (a, b)) in v.iter().zip(&want).enumerate() {
            assert!((a - b).abs() < 1e-6, "entry {k}: {a} vs {b}\n{v:?}");
        }
    }

    /// Version 3: the version-2 vector with the next segment's direction in H after
    /// the nearest segment's (self slice of 12).
    #[test]
    fn v3_adds_the_next_segment_direction_after_the_axis() {
        // Yaw 90° (nose north); corridor along +x (east), the next segment turns left
        // to +y (north): north is "forward" (1, 0). Everything else as in the v2 test.
        let mut o = obs(0.0);
        o.yaw_rad = std::f64::consts::FRAC_PI_2;
        o.corridor_axis_xy = [1.0, 0.0];
        o.corridor_next_axis_xy = [0.0, 1.0];
        let l = layout().with_version(3).expect("v3");
        assert_eq!(l.len(), 12 + 8 * 2 + 3 + 4);
        assert_eq!(l.self_len(), ObsLayout::SELF);
        let mut v = vec![0.0f32; l.len()];
        l.write(&o, &mut v);
        let want: Vec<f32> = vec![
            0.25, -0.5, -0.1, 0.05, -0.1, // velocity, roll, pitch
            0.5, 0.0, -0.5, // lateral offset vector, vertical offset
            0.0, -1.0, // nearest segment: east = right
            1.0, 0.0, // next segment: north = forward
            0.0, -0.25, 0.0, 0.25, 0.0, 0.0, 0.25, 1.0, // neighbour
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, // empty slot
            1.0, 0.5, 0.25, // rays
            1.0, 0.0, 0.0, 0.5, // goal
        ];
        assert_eq!(v.len(), want.len());
        for (k, (a, b)) in v.iter().zip(&want).enumerate() {
            assert!((a - b).abs() < 1e-6, "entry {k}: {a} vs {b}\n{v:?}");
        }
        // Next segment to the right (south) of a nose-east drone: (0, −1).
        o.yaw_rad = 0.0;
        o.corridor_next_axis_xy = [0.0, -1.0];
        l.write(&o, &mut v);
        assert!(
            v[10].abs() < 1e-6 && (v[11] + 1.0).abs() < 1e-6,
            "{:?}",
            &v[..12]
        );
    }

    /// [`obs`] with the nose north (north forward, west left) on a corridor running east
    /// whose next segment runs north: a left turn ahead.
    fn at_a_left_turn() -> Observation {
        let mut o = obs(0.0);
        o.yaw_rad = std::f64::consts::FRAC_PI_2;
        o.corridor_axis_xy = [1.0, 0.0];
        o.corridor_next_axis_xy = [0.0, 1.0];
        o
    }

    /// Version 4: the offset vector along the direction the offset grows in, and the
    /// distance to the bend after the next segment's direction (self slice of 13).
    #[test]
    fn v4_offsets_along_the_gradient_and_adds_the_distance_to_the_bend() {
        // Yaw 90° (nose north: north forward, west left); corridor east, next north.
        // Around the outside of the bend the offset (2 m, / half-width 4 = 0.5) grows
        // along (0.6, 0.8): (0.3, 0.4) in the world → forward 0.4, left −0.3. The bend
        // is 8 m ahead: 8 / (4 · 4) = 0.5.
        let mut o = at_a_left_turn();
        o.corridor_left_xy = [0.6, 0.8];
        o.corridor_to_bend_m = 8.0;
        let l = layout().with_version(4).expect("v4");
        assert_eq!(l.self_len(), ObsLayout::SELF_V4);
        assert_eq!(l.len(), 13 + 8 * 2 + 3 + 4);
        let mut v = vec![0.0f32; l.len()];
        l.write(&o, &mut v);
        let want: [f32; 13] = [
            0.25, -0.5, -0.1, 0.05, -0.1, // velocity, roll, pitch
            0.4, -0.3, -0.5, // offset vector, vertical offset
            0.0, -1.0, // nearest segment: east = right
            1.0, 0.0, // next segment: north = forward
            0.5, // the bend
        ];
        for (k, (a, b)) in v.iter().zip(&want).enumerate() {
            assert!((a - b).abs() < 1e-6, "entry {k}: {a} vs {b}\n{v:?}");
        }
        // The rest is version 3's, one entry on.
        let l3 = layout().with_version(3).expect("v3");
        let mut v3 = vec![0.0f32; l3.len()];
        l3.write(&o, &mut v3);
        assert_eq!(v[13..], v3[12..]);
        // Past the bend (outside it) the distance is negative; on the last segment 1;
        // far away clipped to 1.
        for (to_bend, left, want) in [(-2.0, 1, -0.125), (3.0, 0, 1.0), (100.0, 2, 1.0)] {
            o.corridor_to_bend_m = to_bend;
            o.corridor_segments_left = left;
            l.write(&o, &mut v);
            assert!(
                (v[12] - want).abs() < 1e-6,
                "{to_bend} m, {left} left: {}",
                v[12]
            );
        }
    }

    /// Version 5: version 4 with the route's direction in the goal slice.
    #[test]
    fn v5_points_the_goal_slice_along_the_route() {
        // Yaw 90° (nose north: north forward, west left); corridor east, next north;
        // half-width 4 m. The goal is up and to the east: (0.6, 0, 0.8).
        let mut o = at_a_left_turn();
        o.corridor_left_xy = [0.0, 1.0];
        o.goal_direction_enu = Vector3::new(0.6, 0.0, 0.8);
        let l5 = layout().with_version(5).expect("v5");
        let l4 = layout().with_version(4).expect("v4");
        let (mut v5, mut v4) = (vec![0.0f32; l5.len()], vec![0.0f32; l4.len()]);
        let g = l5.len() - 4;
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for (to_bend, left, want) in [
            (8.0, 1, [0.0, -1.0, 0.0]), // two half-widths before the bend: east
            (4.0, 1, [0.0, -1.0, 0.0]), // one half-width before it: still east
            (2.0, 1, [h, -h, 0.0]),     // half-way into the turn: north-east
            (0.0, 1, [1.0, 0.0, 0.0]),  // at the bend: north
            (-3.0, 2, [1.0, 0.0, 0.0]), // past it: north
            (5.0, 0, [0.0, -0.6, 0.8]), // last segment: the goal's direction
        ] {
            o.corridor_to_bend_m = to_bend;
            o.corridor_segments_left = left;
            l5.write(&o, &mut v5);
            l4.write(&o, &mut v4);
            for (k, w) in want.iter().enumerate() {
                assert!(
                    (v5[g + k] - w).abs() < 1e-6,
                    "{to_bend} m, {left} left, entry {k}: {:?}",
                    &v5[g..]
                );
            }
            // Everything else, the goal distance included, is version 4's.
            assert_eq!(v5[..g], v4[..g]);
            assert_eq!(v5[g + 3], v4[g + 3]);
        }
        // A straight corridor's route leads to the goal: version 5 is version 4.
        o.corridor_segments_left = 0;
        o.corridor_to_bend_m = f64::INFINITY;
        l5.write(&o, &mut v5);
        l4.write(&o, &mut v4);
        assert_eq!(v5, v4);
    }

    #[test]
    fn only_supported_versions_are_written() {
        assert_eq!(layout().with_version(1), None);
        assert_eq!(layout().with_version(6), None);
        assert_eq!(
            layout().with_version(5).map(|l| l.len()),
            Some(13 + 16 + 3 + 4)
        );
        assert_eq!(
            layout().with_version(4).map(|l| l.len()),
            Some(13 + 16 + 3 + 4)
        );
        assert_eq!(
            layout().with_version(2).map(|l| l.len()),
            Some(10 + 16 + 3 + 4)
        );
    }

    #[test]
    fn flat_vector_is_invariant_to_rotating_the_whole_situation() {
        for version in [3, 4, 5] {
            let l = layout().with_version(version).expect("version");
            let mut v0 = vec![0.0f32; l.len()];
            l.write(&obs(0.0), &mut v0);
            for a in [0.7, 2.0, -2.9] {
                let mut v = vec![0.0f32; l.len()];
                l.write(&obs(a), &mut v);
                for (x, y) in v.iter().zip(&v0) {
                    assert!(
                        (x - y).abs() < 1e-5,
                        "v{version}, rotation {a}: {v:?} vs {v0:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn heading_to_world_inverts_the_observation_rotation() {
        // Yaw 90°: forward = north (+y), left = west (−x).
        let w = heading_to_world(std::f64::consts::FRAC_PI_2, &Vector3::new(1.0, 2.0, 0.5));
        assert!((w - Vector3::new(-2.0, 1.0, 0.5)).norm() < 1e-12, "{w}");
        // The goal direction goes through write() and back to the world unchanged.
        let o = obs(0.4);
        let l = layout();
        let mut v = vec![0.0f32; l.len()];
        l.write(&o, &mut v);
        let g = l.len() - 4;
        let h = Vector3::new(f64::from(v[g]), f64::from(v[g + 1]), f64::from(v[g + 2]));
        let back = heading_to_world(o.yaw_rad, &h);
        assert!((back - o.goal_direction_enu).norm() < 1e-6, "{back}");
    }
}
