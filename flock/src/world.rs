//! The static world of one episode: obstacles, the virtual corridor, the goal
//! region, ground and ceiling, and the drones' start positions.
//!
//! Obstacles are vertical prisms from the ground to the ceiling (cylinders and
//! axis-aligned boxes), so every obstacle query is two-dimensional. Generation is
//! seeded and deterministic: [`World::generate`] with the same scenario and seed
//! gives the same world.
//!
//! The corridor ([`Corridor`]) is a polyline tube: start centre → waypoints → goal,
//! every measure taken against the nearest segment.
//!
//! Generated obstacles lie inside the corridor — and, with `outside_band_m`, in a band
//! of that width outside both walls, from a seed stream of their own at the same
//! target density — between the clear zones, and keep a free gap of at least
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

/// One straight piece of the corridor axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Start vertex (ENU, m).
    pub a: Vector3<f64>,
    /// End vertex (ENU, m).
    pub b: Vector3<f64>,
    /// Horizontal unit direction from `a` to `b`.
    pub dir_xy: Vector2<f64>,
    /// Horizontal length (m).
    pub length_m: f64,
    /// Along-track distance of `a` from the corridor's start (m).
    pub along0_m: f64,
}

impl Segment {
    /// Unit vector to the left of the segment (ENU, horizontal).
    pub fn left_xy(&self) -> Vector2<f64> {
        Vector2::new(-self.dir_xy.y, self.dir_xy.x)
    }
}

/// Where a point is relative to the corridor: see [`Corridor::locate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorridorFix {
    /// Index of the nearest segment.
    pub segment: usize,
    /// Along-track distance from the start along the polyline (m; negative before
    /// the start, beyond `length_m` after the goal).
    pub along_m: f64,
    /// Lateral offset (m, positive to the left of the nearest segment); its magnitude
    /// is the horizontal distance to the axis.
    pub lateral_m: f64,
    /// Vertical offset (m, positive above the nearest segment's interpolated altitude).
    pub vertical_m: f64,
    /// Horizontal unit direction of the nearest segment.
    pub dir_xy: Vector2<f64>,
    /// Horizontal unit direction of the segment after it (its own on the last).
    pub next_dir_xy: Vector2<f64>,
    /// Horizontal unit vector along which the lateral offset grows, i.e. the gradient
    /// of `lateral_m` (times its sign, of the distance to the axis): the segment's
    /// left where the point projects inside it; past an interior end, the direction
    /// from the vertex to the point, signed like `lateral_m` (the segment's left at
    /// the vertex itself). On a straight corridor it is always the segment's left.
    pub left_xy: Vector2<f64>,
    /// Along-track distance from the point's projection on the nearest segment's line
    /// to that segment's end, the next bend (m; negative past it around the outside
    /// of the bend; infinite on the last segment).
    pub to_bend_m: f64,
}

/// The virtual corridor: a tube with a rectangular cross-section around a polyline
/// axis, start centre → waypoints → goal (one straight segment without waypoints),
/// the axis' altitude interpolated linearly along each segment.
///
/// Every measure is taken against the segment horizontally nearest to the point. The
/// first segment extends backwards past the start and the last forwards past the goal
/// without end (so the start and goal areas count as inside, as for a straight
/// corridor); interior segments end at their vertices. The horizontal footprint is
/// therefore the union of the segments' tubes: on the inside of a bend the two
/// rectangles overlap, on the outside they are joined by a disc of radius half-width
/// around the vertex (a round join: |lateral| is the distance to the vertex there).
#[derive(Debug, Clone, PartialEq)]
pub struct Corridor {
    /// Whether the corridor applies.
    pub enabled: bool,
    /// Axis start (the start centre).
    pub start: Vector3<f64>,
    /// Axis end (the goal).
    pub end: Vector3<f64>,
    /// Horizontal unit vector along the first segment (the start lattice and the
    /// drones' initial heading follow it).
    pub axis_xy: Vector2<f64>,
    /// Horizontal length of the whole axis along the polyline (m).
    pub length_m: f64,
    /// Lateral half-width (m).
    pub half_width_m: f64,
    /// Vertical half-height (m).
    pub half_height_m: f64,
    /// The axis' segments in order (at least one).
    pub segments: Vec<Segment>,
}

impl Corridor {
    /// The corridor of a scenario: from the start centre through
    /// `corridor.waypoints_enu_m` to the goal (the drones know it from the mission,
    /// without the world's obstacles).
    pub fn of(scenario: &Scenario) -> Corridor {
        let c = &scenario.config;
        let start = Vector3::from(c.start.center_enu_m);
        let end = Vector3::from(c.goal.position_enu_m);
        let mut vertices = vec![start];
        vertices.extend(c.corridor.waypoints_enu_m.iter().map(|w| Vector3::from(*w)));
        vertices.push(end);
        let mut segments = Vec::with_capacity(vertices.len() - 1);
        let mut along0_m = 0.0;
        for v in vertices.windows(2) {
            let d = Vector2::new(v[1].x - v[0].x, v[1].y - v[0].y);
            let length_m = d.norm();
            segments.push(Segment {
                a: v[0],
                b: v[1],
                dir_xy: d / length_m,
                length_m,
                along0_m,
            });
            along0_m += length_m;
        }
        Corridor {
            enabled: c.corridor.enabled,
            start,
            end,
            axis_xy: segments[0].dir_xy,
            length_m: along0_m,
            half_width_m: c.corridor.half_width_m,
            half_height_m: c.corridor.half_height_m,
            segments,
        }
    }

    /// Where `p` is: the nearest segment (smallest horizontal distance to it, the
    /// first and last segments extended without end; on a tie a segment `p` projects
    /// onto inside its extent wins, then the lower index) and the offsets against it.
    /// Where `p` projects inside the segment, the lateral offset is its signed
    /// perpendicular distance; past an interior end it is the distance to that
    /// vertex, signed by the side of the segment's line.
    pub fn locate(&self, p: &Vector3<f64>) -> CorridorFix {
        let last = self.segments.len() - 1;
        // (distance², clamped, index, t clamped, cross, t)
        let mut best: Option<(f64, bool, usize, f64, f64, f64)> = None;
        for (k, s) in self.segments.iter().enumerate() {
            let d = Vector2::new(p.x - s.a.x, p.y - s.a.y);
            let t = d.dot(&s.dir_xy);
            let cross = s.dir_xy.x * d.y - s.dir_xy.y * d.x;
            let (tc, clamped) = if k > 0 && t < 0.0 {
                (0.0, true)
            } else if k < last && t > s.length_m {
                (s.length_m, true)
            } else {
                (t, false)
            };
            let d2 = if clamped {
                (d - s.dir_xy * tc).norm_squared()
            } else {
                cross * cross
            };
            let better = match best {
                None => true,
                Some((b2, bc, ..)) => d2 < b2 || (d2 == b2 && bc && !clamped),
            };
            if better {
                best = Some((d2, clamped, k, tc, cross, t));
            }
        }
        let (d2, clamped, k, t, cross, t_line) = best.unwrap_or((0.0, false, 0, 0.0, 0.0, 0.0));
        let s = &self.segments[k];
        let (lateral_m, left_xy) = if clamped {
            let dist = d2.sqrt();
            let sign = if cross < 0.0 { -1.0 } else { 1.0 };
            let d = Vector2::new(p.x - s.a.x, p.y - s.a.y) - s.dir_xy * t;
            let left = if dist > 1e-9 {
                d * (sign / dist)
            } else {
                s.left_xy()
            };
            (sign * dist, left)
        } else {
            (cross, s.left_xy())
        };
        let f = (t / s.length_m).clamp(0.0, 1.0);
        let z_axis = s.a.z + f * (s.b.z - s.a.z);
        CorridorFix {
            segment: k,
            along_m: s.along0_m + t,
            lateral_m,
            vertical_m: p.z - z_axis,
            dir_xy: s.dir_xy,
            next_dir_xy: self.segments[(k + 1).min(last)].dir_xy,
            left_xy,
            to_bend_m: if k < last {
                s.length_m - t_line
            } else {
                f64::INFINITY
            },
        }
    }

    /// Position along the axis (m, 0 at start), lateral offset (m, positive to the
    /// left of the axis) and vertical offset (m, positive above the axis), against
    /// the nearest segment ([`Corridor::locate`]).
    #[inline]
    pub fn offsets(&self, p: &Vector3<f64>) -> (f64, f64, f64) {
        let f = self.locate(p);
        (f.along_m, f.lateral_m, f.vertical_m)
    }

    /// The distance to the goal that the reward's progress term measures from `p`:
    /// straight to `goal` on a straight (or disabled) corridor; along the polyline on
    /// one with bends, √(r² + lateral² + vertical²) with r the axis length left past
    /// `p`'s nearest point ([`Corridor::locate`]), so that a drone is rewarded for
    /// flying the corridor round its bends, not for cutting towards the goal across
    /// them (which the guard forbids and the outside band punishes). Where the nearest
    /// segment changes inside a bend the along-track position jumps by up to a
    /// half-width; the progress term's clamp bounds what that pays.
    pub fn progress_distance(&self, p: &Vector3<f64>, goal: &Vector3<f64>) -> f64 {
        if !self.enabled || self.segments.len() < 2 {
            return (goal - p).norm();
        }
        let f = self.locate(p);
        let r = self.length_m - f.along_m;
        (r * r + f.lateral_m * f.lateral_m + f.vertical_m * f.vertical_m).sqrt()
    }

    /// Unit vector pointing to the left of the first segment (ENU, horizontal).
    pub fn left_xy(&self) -> Vector2<f64> {
        Vector2::new(-self.axis_xy.y, self.axis_xy.x)
    }

    /// The horizontal point at along-track distance `along_m` (clamped to the axis)
    /// and lateral offset `lateral_m` from the segment that holds `along_m` (the
    /// earlier one at a vertex).
    pub fn point_at(&self, along_m: f64, lateral_m: f64) -> Vector2<f64> {
        let k = self
            .segments
            .iter()
            .position(|s| along_m <= s.along0_m + s.length_m)
            .unwrap_or(self.segments.len() - 1);
        let s = &self.segments[k];
        Vector2::new(s.a.x, s.a.y) + s.dir_xy * (along_m - s.along0_m) + s.left_xy() * lateral_m
    }

    /// Whether `p` is inside the tube's cross-section of its nearest segment (the
    /// ends extend without limit, so the start and goal areas count as inside).
    #[inline]
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        let (_, lat, ver) = self.offsets(p);
        lat.abs() <= self.half_width_m && ver.abs() <= self.half_height_m
    }
}

/// Seed label (under the world seed) of the outside band's obstacle field.
const BAND_STREAM: u64 = 0x4241_4E44; // "BAND"

/// The static world of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Obstacles: fixed ones first, then the generated ones inside the corridor, then
    /// those of the outside band.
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
    /// Covered share of the corridor floor between the clear zones, by the obstacles
    /// generated inside it (0 when nothing is generated). The floor's area is taken as
    /// along-track length × width, which is exact for a straight corridor.
    pub density: f64,
    /// Covered share of the outside band's floor (both sides, between the clear zones)
    /// by the obstacles generated in it, with the area taken as 2 × band width ×
    /// along-track length (exact for a straight corridor); 0 without a band.
    pub band_density: f64,
    /// Number of obstacles generated in the outside band (they are the last ones of
    /// `obstacles`).
    pub band_obstacles: usize,
}

/// Ranges of a generated obstacle field's sizes and kinds.
fn candidate(
    g: &crate::scenario::GenerateConfig,
    center: Vector2<f64>,
    is_box: bool,
    rng: &mut Rng,
) -> Obstacle {
    if is_box {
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
    }
}

/// Shrinks `o` (by 0.85 a step, down to the smallest size allowed) until `fits`
/// accepts it; whether it was accepted. This packs a field far closer to the target
/// density than plain rejection.
fn shrink_to_fit(
    o: &mut Obstacle,
    g: &crate::scenario::GenerateConfig,
    mut fits: impl FnMut(&Obstacle) -> bool,
) -> bool {
    loop {
        if fits(o) {
            return true;
        }
        match o {
            Obstacle::Cylinder { radius, .. } => {
                *radius *= 0.85;
                if *radius < g.cylinder_radius_m[0] {
                    return false;
                }
            }
            Obstacle::Box { half, .. } => {
                *half *= 0.85;
                if half.x.min(half.y) < g.box_half_extent_m[0] {
                    return false;
                }
            }
        }
    }
}

impl World {
    /// Generates the world for `scenario` from `seed`.
    pub fn generate(scenario: &Scenario, seed: u64) -> World {
        let c = &scenario.config;
        let corridor = Corridor::of(scenario);
        let (goal, length) = (corridor.end, corridor.length_m);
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
        let mut band_density = 0.0;
        let mut band_obstacles = 0;
        if let Some(g) = &c.obstacles.generate {
            let along0 = g.clear_zone_m;
            let along1 = length - g.clear_zone_m;
            let width = 2.0 * corridor.half_width_m;
            let area = (along1 - along0).max(0.0) * width;
            let target = g.density * area;
            let mut covered = 0.0;
            let max_tries = 200_000;
            let mut tries = 0;
            while covered < target && tries < max_tries {
                tries += 1;
                let is_box = rng.uniform() < g.box_fraction;
                let along = rng.range(along0, along1);
                let lat = rng.range(-corridor.half_width_m, corridor.half_width_m);
                let center = corridor.point_at(along, lat);
                let mut o = candidate(g, center, is_box, &mut rng);
                if !shrink_to_fit(&mut o, g, |o| {
                    fits(o, &obstacles, &corridor, g.min_gap_m, along0, along1)
                }) {
                    continue;
                }
                covered += o.area();
                obstacles.push(o);
            }
            density = if area > 0.0 { covered / area } else { 0.0 };
            if g.outside_band_m > 0.0 {
                let before = obstacles.len();
                let band_area = (along1 - along0).max(0.0) * 2.0 * g.outside_band_m;
                let mut band_rng = Rng::new(crate::rng::derive_seed(seed, &[BAND_STREAM]));
                let covered = generate_band(
                    g,
                    &corridor,
                    (along0, along1),
                    g.density * band_area,
                    &mut obstacles,
                    &mut band_rng,
                );
                band_obstacles = obstacles.len() - before;
                band_density = if band_area > 0.0 {
                    covered / band_area
                } else {
                    0.0
                };
            }
        }
        World {
            obstacles,
            corridor,
            goal,
            goal_radius_m: c.goal.radius_m,
            ceiling_m: c.ceiling_m,
            starts,
            density,
            band_density,
            band_obstacles,
        }
    }

    /// Checks on a grid of `cell_m` that a disc of radius `clearance_m` can move from
    /// the start of the corridor to its end inside it without touching an obstacle
    /// (breadth-first search over the free cells of a horizontal world grid — a cell is
    /// free when its centre is inside the corridor's footprint between along-track 0
    /// and the goal and farther than `clearance_m` from every obstacle; sources are the
    /// free cells within one cell of the start, targets those within one cell of the
    /// end; independent of how obstacles were placed and of the corridor's shape).
    pub fn free_path_exists(&self, clearance_m: f64, cell_m: f64) -> bool {
        let c = &self.corridor;
        let pad = c.half_width_m + cell_m;
        let mut lo = Vector2::repeat(f64::INFINITY);
        let mut hi = Vector2::repeat(f64::NEG_INFINITY);
        for s in &c.segments {
            for v in [s.a, s.b] {
                lo = lo.inf(&v.xy());
                hi = hi.sup(&v.xy());
            }
        }
        lo -= Vector2::repeat(pad);
        hi += Vector2::repeat(pad);
        let nx = ((hi.x - lo.x) / cell_m).ceil() as usize + 1;
        let ny = ((hi.y - lo.y) / cell_m).ceil() as usize + 1;
        // 0 = blocked or outside, 1 = free, 2 = free source, 3 = free target.
        let class: Vec<u8> = (0..nx * ny)
            .map(|k| {
                let p = lo + Vector2::new((k % nx) as f64, (k / nx) as f64) * cell_m;
                let f = c.locate(&Vector3::new(p.x, p.y, c.start.z));
                let inside = f.lateral_m.abs() <= c.half_width_m
                    && f.along_m >= 0.0
                    && f.along_m <= c.length_m;
                if !inside || !self.obstacles.iter().all(|o| o.distance(p) > clearance_m) {
                    0
                } else if f.along_m >= c.length_m - cell_m {
                    3
                } else if f.along_m <= cell_m {
                    2
                } else {
                    1
                }
            })
            .collect();
        let mut seen: Vec<bool> = class.iter().map(|&x| x == 2).collect();
        let mut queue: std::collections::VecDeque<usize> =
            (0..class.len()).filter(|&k| seen[k]).collect();
        while let Some(k) = queue.pop_front() {
            if class[k] == 3 {
                return true;
            }
            let (i, j) = (k % nx, k / nx);
            let mut push = |kk: usize| {
                if class[kk] != 0 && !seen[kk] {
                    seen[kk] = true;
                    queue.push_back(kk);
                }
            };
            if i + 1 < nx {
                push(k + 1);
            }
            if i > 0 {
                push(k - 1);
            }
            if j + 1 < ny {
                push(k + nx);
            }
            if j > 0 {
                push(k - nx);
            }
        }
        false
    }
}

/// Generates the outside band's obstacles into `obstacles` until they cover
/// `target` m² (or the tries run out); returns the area covered. Centres are drawn
/// uniformly over the band (rejection from its bounding box), sizes as inside; an
/// obstacle is kept when it lies wholly in the band — its bounding circle farther
/// than the half-width from the axis and within half-width + band of it, its bounding
/// box's corners between the clear zones — and keeps `min_gap_m` to every obstacle.
fn generate_band(
    g: &crate::scenario::GenerateConfig,
    corridor: &Corridor,
    (along0, along1): (f64, f64),
    target: f64,
    obstacles: &mut Vec<Obstacle>,
    rng: &mut Rng,
) -> f64 {
    let (w, band) = (corridor.half_width_m, g.outside_band_m);
    let mut lo = Vector2::repeat(f64::INFINITY);
    let mut hi = Vector2::repeat(f64::NEG_INFINITY);
    for s in &corridor.segments {
        for v in [s.a, s.b] {
            lo = lo.inf(&v.xy());
            hi = hi.sup(&v.xy());
        }
    }
    lo -= Vector2::repeat(w + band);
    hi += Vector2::repeat(w + band);
    let z = corridor.start.z;
    let in_band = |o: &Obstacle| {
        let (center, r) = match *o {
            Obstacle::Cylinder { center, radius } => (center, radius),
            Obstacle::Box { center, half } => (center, half.norm()),
        };
        let d = corridor
            .locate(&Vector3::new(center.x, center.y, z))
            .lateral_m
            .abs();
        if d - r <= w || d + r > w + band {
            return false;
        }
        let (blo, bhi) = o.aabb();
        [
            (blo.x, blo.y),
            (blo.x, bhi.y),
            (bhi.x, blo.y),
            (bhi.x, bhi.y),
        ]
        .iter()
        .all(|&(x, y)| {
            let a = corridor.locate(&Vector3::new(x, y, z)).along_m;
            a >= along0 && a <= along1
        })
    };
    let mut covered = 0.0;
    let (max_tries, max_draws) = (200_000, 4_000_000);
    let (mut tries, mut draws) = (0, 0);
    while covered < target && tries < max_tries && draws < max_draws {
        draws += 1;
        let center = Vector2::new(rng.range(lo.x, hi.x), rng.range(lo.y, hi.y));
        let f = corridor.locate(&Vector3::new(center.x, center.y, z));
        let d = f.lateral_m.abs();
        if d <= w || d > w + band || f.along_m < along0 || f.along_m > along1 {
            continue;
        }
        tries += 1;
        let is_box = rng.uniform() < g.box_fraction;
        let mut o = candidate(g, center, is_box, rng);
        if !shrink_to_fit(&mut o, g, |o| {
            in_band(o) && obstacles.iter().all(|q| separation(o, q) >= g.min_gap_m)
        }) {
            continue;
        }
        covered += o.area();
        obstacles.push(o);
    }
    covered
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
