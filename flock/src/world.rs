//! The static world of one episode: obstacles, the virtual corridor, the goal
//! region, ground and ceiling, and the drones' start positions.
//!
//! Obstacles are vertical prisms from the ground to the ceiling (cylinders and
//! axis-aligned boxes), so every obstacle query is two-dimensional. Generation is
//! seeded and deterministic: [`World::generate`] with the same scenario and seed
//! gives the same world.
//!
//! Generated obstacles lie inside the corridor and keep a free gap of at least
//! `min_gap_m` to each other. Inflated by less than half the gap they stay
//! pairwise disjoint convex sets, so a barrier from one lateral wall to the other
//! would have to be a single obstacle as wide as the corridor (obstacles are far
//! smaller): a drone narrower than the gap always has a way through
//! ([`World::free_path_exists`] checks it independently on a grid).

use nalgebra::{Vector2, Vector3};

use crate::rng::Rng;
use crate::scenario::{FixedObstacle, Scenario};

/// One obstacle (full height).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Obstacle {
    /// Vertical cylinder.
    Cylinder {
        /// Centre (x, y).
        center: Vector2<f64>,
        /// Radius (m).
        radius: f64,
    },
    /// Axis-aligned box.
    Box {
        /// Centre (x, y).
        center: Vector2<f64>,
        /// Half extents along x and y (m).
        half: Vector2<f64>,
    },
}

impl Obstacle {
    /// Signed horizontal distance from `p` to the obstacle's surface (negative inside).
    #[inline]
    pub fn distance(&self, p: Vector2<f64>) -> f64 {
        match *self {
            Obstacle::Cylinder { center, radius } => (p - center).norm() - radius,
            Obstacle::Box { center, half } => {
                let d = (p - center).abs() - half;
                let outside = Vector2::new(d.x.max(0.0), d.y.max(0.0)).norm();
                outside + d.x.max(d.y).min(0.0)
            }
        }
    }

    /// Axis-aligned bounding box (min, max).
    pub fn aabb(&self) -> (Vector2<f64>, Vector2<f64>) {
        match *self {
            Obstacle::Cylinder { center, radius } => {
                let r = Vector2::new(radius, radius);
                (center - r, center + r)
            }
            Obstacle::Box { center, half } => (center - half, center + half),
        }
    }

    /// Floor area (m²).
    pub fn area(&self) -> f64 {
        match *self {
            Obstacle::Cylinder { radius, .. } => std::f64::consts::PI * radius * radius,
            Obstacle::Box { half, .. } => 4.0 * half.x * half.y,
        }
    }

    /// Distance along the unit direction `dir` from `origin` to the surface, if it is
    /// hit within `max_range` (origin outside the obstacle).
    #[inline]
    pub fn ray_hit(&self, origin: Vector2<f64>, dir: Vector2<f64>, max_range: f64) -> Option<f64> {
        match *self {
            Obstacle::Cylinder { center, radius } => {
                let oc = origin - center;
                let b = oc.dot(&dir);
                let c = oc.norm_squared() - radius * radius;
                if c <= 0.0 {
                    return Some(0.0);
                }
                if b > 0.0 {
                    return None;
                }
                let disc = b * b - c;
                if disc < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                (t <= max_range).then_some(t.max(0.0))
            }
            Obstacle::Box { center, half } => {
                // Slab method.
                let lo = center - half - origin;
                let hi = center + half - origin;
                let mut t0 = f64::NEG_INFINITY;
                let mut t1 = f64::INFINITY;
                for k in 0..2 {
                    if dir[k].abs() < 1e-12 {
                        if lo[k] > 0.0 || hi[k] < 0.0 {
                            return None;
                        }
                    } else {
                        let inv = 1.0 / dir[k];
                        let (a, b) = if inv >= 0.0 {
                            (lo[k] * inv, hi[k] * inv)
                        } else {
                            (hi[k] * inv, lo[k] * inv)
                        };
                        t0 = t0.max(a);
                        t1 = t1.min(b);
                    }
                }
                if t1 < t0.max(0.0) {
                    return None;
                }
                let t = t0.max(0.0);
                (t <= max_range).then_some(t)
            }
        }
    }
}

/// The virtual corridor: a straight tube from `start` to `end` (horizontal axis at
/// the altitude of the start centre and goal, linearly interpolated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corridor {
    /// Whether the corridor applies.
    pub enabled: bool,
    /// Axis start (the start centre).
    pub start: Vector3<f64>,
    /// Axis end (the goal).
    pub end: Vector3<f64>,
    /// Horizontal unit vector along the axis.
    pub axis_xy: Vector2<f64>,
    /// Horizontal length of the axis (m).
    pub length_m: f64,
    /// Lateral half-width (m).
    pub half_width_m: f64,
    /// Vertical half-height (m).
    pub half_height_m: f64,
}

impl Corridor {
    /// The corridor of a scenario: from the start centre to the goal (the drones
    /// know it from the mission, without the world's obstacles).
    pub fn of(scenario: &Scenario) -> Corridor {
        let c = &scenario.config;
        let start = Vector3::from(c.start.center_enu_m);
        let end = Vector3::from(c.goal.position_enu_m);
        let d = Vector2::new(end.x - start.x, end.y - start.y);
        let length_m = d.norm();
        Corridor {
            enabled: c.corridor.enabled,
            start,
            end,
            axis_xy: d / length_m,
            length_m,
            half_width_m: c.corridor.half_width_m,
            half_height_m: c.corridor.half_height_m,
        }
    }

    /// Position along the axis (m, 0 at start), lateral offset (m, positive to the
    /// left of the axis) and vertical offset (m, positive above the axis).
    #[inline]
    pub fn offsets(&self, p: &Vector3<f64>) -> (f64, f64, f64) {
        let d = Vector2::new(p.x - self.start.x, p.y - self.start.y);
        let along = d.dot(&self.axis_xy);
        let lateral = self.axis_xy.x * d.y - self.axis_xy.y * d.x;
        let s = (along / self.length_m).clamp(0.0, 1.0);
        let z_axis = self.start.z + s * (self.end.z - self.start.z);
        (along, lateral, p.z - z_axis)
    }

    /// Unit vector pointing to the left of the axis (ENU, horizontal).
    pub fn left_xy(&self) -> Vector2<f64> {
        Vector2::new(-self.axis_xy.y, self.axis_xy.x)
    }

    /// Whether `p` is inside the tube's cross-section (along-axis position not checked,
    /// so the start and goal areas count as inside).
    #[inline]
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        let (_, lat, ver) = self.offsets(p);
        lat.abs() <= self.half_width_m && ver.abs() <= self.half_height_m
    }
}

/// The static world of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Obstacles, fixed ones first.
    pub obstacles: Vec<Obstacle>,
    /// The corridor.
    pub corridor: Corridor,
    /// Goal centre.
    pub goal: Vector3<f64>,
    /// Arrival radius (d_max^g).
    pub goal_radius_m: f64,
    /// Ceiling height (m).
    pub ceiling_m: f64,
    /// Start positions of the drones (index = drone id).
    pub starts: Vec<Vector3<f64>>,
    /// Covered share of the corridor floor between the clear zones (0 when nothing is generated).
    pub density: f64,
}

impl World {
    /// Generates the world for `scenario` from `seed`.
    pub fn generate(scenario: &Scenario, seed: u64) -> World {
        let c = &scenario.config;
        let corridor = Corridor::of(scenario);
        let (start, goal, length) = (corridor.start, corridor.end, corridor.length_m);
        let mut rng = Rng::new(seed);
        let starts = start_positions(scenario, &corridor, &mut rng);
        let mut obstacles: Vec<Obstacle> = c
            .obstacles
            .fixed
            .iter()
            .map(|o| match *o {
                FixedObstacle::Cylinder { center_m, radius_m } => Obstacle::Cylinder {
                    center: Vector2::from(center_m),
                    radius: radius_m,
                },
                FixedObstacle::Box {
                    center_m,
                    half_extents_m,
                } => Obstacle::Box {
                    center: Vector2::from(center_m),
                    half: Vector2::from(half_extents_m),
                },
            })
            .collect();
        let mut density = 0.0;
        if let Some(g) = &c.obstacles.generate {
            let along0 = g.clear_zone_m;
            let along1 = length - g.clear_zone_m;
            let width = 2.0 * corridor.half_width_m;
            let area = (along1 - along0).max(0.0) * width;
            let target = g.density * area;
            let mut covered = 0.0;
            let left = corridor.left_xy();
            let max_tries = 200_000;
            let mut tries = 0;
            while covered < target && tries < max_tries {
                tries += 1;
                let is_box = rng.uniform() < g.box_fraction;
                let along = rng.range(along0, along1);
                let lat = rng.range(-corridor.half_width_m, corridor.half_width_m);
                let center = Vector2::new(start.x, start.y) + corridor.axis_xy * along + left * lat;
                let mut o = if is_box {
                    Obstacle::Box {
                        center,
                        half: Vector2::new(
                            rng.range(g.box_half_extent_m[0], g.box_half_extent_m[1]),
                            rng.range(g.box_half_extent_m[0], g.box_half_extent_m[1]),
                        ),
                    }
                } else {
                    Obstacle::Cylinder {
                        center,
                        radius: rng.range(g.cylinder_radius_m[0], g.cylinder_radius_m[1]),
                    }
                };
                // Shrink a candidate that does not fit (down to the smallest size
                // allowed) before giving up on its position: this packs the field
                // far closer to the target density than plain rejection.
                let mut placed = false;
                loop {
                    if fits(&o, &obstacles, &corridor, g.min_gap_m, along0, along1) {
                        placed = true;
                        break;
                    }
                    match &mut o {
                        Obstacle::Cylinder { radius, .. } => {
                            *radius *= 0.85;
                            if *radius < g.cylinder_radius_m[0] {
                                break;
                            }
                        }
                        Obstacle::Box { half, .. } => {
                            *half *= 0.85;
                            if half.x.min(half.y) < g.box_half_extent_m[0] {
                                break;
                            }
                        }
                    }
                }
                if !placed {
                    continue;
                }
                covered += o.area();
                obstacles.push(o);
            }
            density = if area > 0.0 { covered / area } else { 0.0 };
        }
        World {
            obstacles,
            corridor,
            goal,
            goal_radius_m: c.goal.radius_m,
            ceiling_m: c.ceiling_m,
            starts,
            density,
        }
    }

    /// Checks on a grid of `cell_m` that a disc of radius `clearance_m` can move from
    /// the start centre to the goal inside the corridor without touching an obstacle
    /// (breadth-first search over free cells; independent of how obstacles were placed).
    pub fn free_path_exists(&self, clearance_m: f64, cell_m: f64) -> bool {
        let c = &self.corridor;
        let n_along = (c.length_m / cell_m).ceil() as usize + 1;
        let n_lat = (2.0 * c.half_width_m / cell_m).floor() as usize + 1;
        let left = c.left_xy();
        let origin = Vector2::new(c.start.x, c.start.y);
        let point = |i: usize, j: usize| {
            let along = (i as f64 * cell_m).min(c.length_m);
            let lat = -c.half_width_m + j as f64 * cell_m;
            origin + c.axis_xy * along + left * lat.min(c.half_width_m)
        };
        let free: Vec<bool> = (0..n_along * n_lat)
            .map(|k| {
                let p = point(k / n_lat, k % n_lat);
                self.obstacles.iter().all(|o| o.distance(p) > clearance_m)
            })
            .collect();
        let mut seen = vec![false; free.len()];
        let mut queue = std::collections::VecDeque::new();
        for j in 0..n_lat {
            if free[j] {
                seen[j] = true;
                queue.push_back(j);
            }
        }
        while let Some(k) = queue.pop_front() {
            let (i, j) = (k / n_lat, k % n_lat);
            if i + 1 == n_along {
                return true;
            }
            let mut push = |ii: usize, jj: usize| {
                let kk = ii * n_lat + jj;
                if free[kk] && !seen[kk] {
                    seen[kk] = true;
                    queue.push_back(kk);
                }
            };
            push(i + 1, j);
            if i > 0 {
                push(i - 1, j);
            }
            if j + 1 < n_lat {
                push(i, j + 1);
            }
            if j > 0 {
                push(i, j - 1);
            }
        }
        false
    }
}

fn fits(
    o: &Obstacle,
    others: &[Obstacle],
    corridor: &Corridor,
    gap: f64,
    along0: f64,
    along1: f64,
) -> bool {
    // Inside the corridor and the obstacle zone: test the corners of the bounding box.
    let (lo, hi) = o.aabb();
    let corners = [
        Vector3::new(lo.x, lo.y, corridor.start.z),
        Vector3::new(lo.x, hi.y, corridor.start.z),
        Vector3::new(hi.x, lo.y, corridor.start.z),
        Vector3::new(hi.x, hi.y, corridor.start.z),
    ];
    for p in &corners {
        let (along, lat, _) = corridor.offsets(p);
        if lat.abs() > corridor.half_width_m || along < along0 || along > along1 {
            return false;
        }
    }
    others.iter().all(|q| separation(o, q) >= gap)
}

/// Lower bound of the surface-to-surface distance of two obstacles, exact for
/// cylinder pairs and conservative (bounding boxes) otherwise.
fn separation(a: &Obstacle, b: &Obstacle) -> f64 {
    match (*a, *b) {
        (
            Obstacle::Cylinder {
                center: c1,
                radius: r1,
            },
            Obstacle::Cylinder {
                center: c2,
                radius: r2,
            },
        ) => (c1 - c2).norm() - r1 - r2,
        (Obstacle::Cylinder { center, radius }, other @ Obstacle::Box { .. })
        | (other @ Obstacle::Box { .. }, Obstacle::Cylinder { center, radius }) => {
            other.distance(center) - radius
        }
        _ => {
            let (alo, ahi) = a.aabb();
            let (blo, bhi) = b.aabb();
            let dx = (blo.x - ahi.x).max(alo.x - bhi.x).max(0.0);
            let dy = (blo.y - ahi.y).max(alo.y - bhi.y).max(0.0);
            if dx == 0.0 && dy == 0.0 {
                -1.0
            } else {
                (dx * dx + dy * dy).sqrt()
            }
        }
    }
}

/// Jittered lattice around the start centre, growing sideways (across the corridor)
/// and backwards (away from the goal) with the swarm size; as many layers as the
/// start height allows. Ids are assigned in a seeded random order.
fn start_positions(scenario: &Scenario, corridor: &Corridor, rng: &mut Rng) -> Vec<Vector3<f64>> {
    let c = &scenario.config;
    let n = c.agents;
    let s = c.start.spacing_m;
    let layers = ((c.start.height_m / s).floor() as usize + 1).min(n).max(1);
    let per_layer = n.div_ceil(layers);
    // Twice as wide as deep (across x along the corridor).
    let cols = ((per_layer as f64 * 2.0).sqrt().ceil() as usize).max(1);
    let rows = per_layer.div_ceil(cols);
    let jitter = ((s - c.start.min_spacing_m) / 2.0).max(0.0) * 0.999 / 3f64.sqrt();
    let left = corridor.left_xy();
    let center = Vector3::from(c.start.center_enu_m);
    let mut out = Vec::with_capacity(n);
    'outer: for l in 0..layers {
        for r in 0..rows {
            for k in 0..cols {
                if out.len() == n {
                    break 'outer;
                }
                let lat = (k as f64 - (cols - 1) as f64 / 2.0) * s;
                let back = (r as f64 - (rows - 1) as f64 / 2.0) * s;
                let up = (l as f64 - (layers - 1) as f64 / 2.0) * s;
                let xy = left * lat - corridor.axis_xy * back;
                let mut p = center + Vector3::new(xy.x, xy.y, up);
                p += Vector3::new(
                    rng.range(-jitter, jitter),
                    rng.range(-jitter, jitter),
                    rng.range(-jitter, jitter),
                );
                out.push(p);
            }
        }
    }
    // Seeded shuffle (Fisher–Yates) so ids are not tied to lattice order.
    for i in (1..out.len()).rev() {
        let j = rng.below(i + 1);
        out.swap(i, j);
    }
    out
}
