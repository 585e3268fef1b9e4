//! Uniform spatial grids on the horizontal plane.
//!
//! [`PointGrid`] buckets drone positions (rebuilt every control tick by a counting
//! sort, no allocation after warm-up) and answers "every point within r of p" by
//! visiting only the cells the disc touches, so a neighbour query costs what the
//! neighbourhood holds, not N. [`ObstacleGrid`] lists, per cell, the obstacles whose
//! bounding box overlaps it.

use nalgebra::{Vector2, Vector3};

use crate::world::Obstacle;

/// A grid of points in the horizontal plane.
#[derive(Debug, Clone, Default)]
pub struct PointGrid {
    cell: f64,
    inv_cell: f64,
    origin: Vector2<f64>,
    nx: usize,
    ny: usize,
    /// Start index into `items` for each cell (len nx*ny + 1).
    starts: Vec<u32>,
    /// Point indices sorted by cell.
    items: Vec<u32>,
    cell_of: Vec<u32>,
    fill: Vec<u32>,
}

/// Cap on the number of cells per axis; far-flung points share border cells.
const MAX_CELLS_PER_AXIS: usize = 4096;

impl PointGrid {
    /// Rebuilds the grid over `points`; only indices with `include[i]` are stored.
    pub fn rebuild(
        &mut self,
        cell_m: f64,
        points: &[Vector3<f64>],
        include: impl Fn(usize) -> bool,
    ) {
        self.cell = cell_m;
        self.inv_cell = 1.0 / cell_m;
        let mut lo = Vector2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vector2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (i, p) in points.iter().enumerate() {
            if include(i) {
                lo.x = lo.x.min(p.x);
                lo.y = lo.y.min(p.y);
                hi.x = hi.x.max(p.x);
                hi.y = hi.y.max(p.y);
            }
        }
        if lo.x > hi.x {
            lo = Vector2::zeros();
            hi = Vector2::zeros();
        }
        self.origin = lo;
        self.nx = (((hi.x - lo.x) * self.inv_cell) as usize + 1).min(MAX_CELLS_PER_AXIS);
        self.ny = (((hi.y - lo.y) * self.inv_cell) as usize + 1).min(MAX_CELLS_PER_AXIS);
        let ncell = self.nx * self.ny;
        self.starts.clear();
        self.starts.resize(ncell + 1, 0);
        self.cell_of.clear();
        self.cell_of.resize(points.len(), u32::MAX);
        for (i, p) in points.iter().enumerate() {
            if include(i) {
                let c = self.cell_index(p.x, p.y);
                self.cell_of[i] = c as u32;
                self.starts[c + 1] += 1;
            }
        }
        for c in 0..ncell {
            self.starts[c + 1] += self.starts[c];
        }
        let total = self.starts[ncell] as usize;
        self.items.clear();
        self.items.resize(total, 0);
        self.fill.clear();
        self.fill.extend_from_slice(&self.starts[..ncell]);
        for (i, &c) in self.cell_of.iter().enumerate() {
            if c != u32::MAX {
                let slot = &mut self.fill[c as usize];
                self.items[*slot as usize] = i as u32;
                *slot += 1;
            }
        }
    }

    #[inline]
    fn axis_cell(&self, v: f64, o: f64, n: usize) -> usize {
        let c = ((v - o) * self.inv_cell).floor();
        if c <= 0.0 {
            0
        } else {
            (c as usize).min(n - 1)
        }
    }

    #[inline]
    fn cell_index(&self, x: f64, y: f64) -> usize {
        self.axis_cell(y, self.origin.y, self.ny) * self.nx
            + self.axis_cell(x, self.origin.x, self.nx)
    }

    /// Calls `f(j)` for every stored point whose cell the square of half-side `r`
    /// around `p` touches (a superset of the points within `r`; callers test the
    /// distance). Visits cells in a fixed order, so results are deterministic.
    #[inline]
    pub fn for_each_candidate(&self, p: &Vector3<f64>, r: f64, mut f: impl FnMut(usize)) {
        if self.items.is_empty() {
            return;
        }
        let x0 = self.axis_cell(p.x - r, self.origin.x, self.nx);
        let x1 = self.axis_cell(p.x + r, self.origin.x, self.nx);
        let y0 = self.axis_cell(p.y - r, self.origin.y, self.ny);
        let y1 = self.axis_cell(p.y + r, self.origin.y, self.ny);
        for cy in y0..=y1 {
            let row = cy * self.nx;
            let a = self.starts[row + x0] as usize;
            let b = self.starts[row + x1 + 1] as usize;
            for &j in &self.items[a..b] {
                f(j as usize);
            }
        }
    }

    /// Indices of stored points with 3-D distance ≤ `r` from `p`, in ascending order.
    pub fn within(&self, points: &[Vector3<f64>], p: &Vector3<f64>, r: f64) -> Vec<usize> {
        let mut out = Vec::new();
        self.for_each_candidate(p, r, |j| {
            if (points[j] - p).norm_squared() <= r * r {
                out.push(j);
            }
        });
        out.sort_unstable();
        out
    }
}

/// A static grid of obstacles.
#[derive(Debug, Clone, Default)]
pub struct ObstacleGrid {
    cell: f64,
    origin: Vector2<f64>,
    nx: usize,
    ny: usize,
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl ObstacleGrid {
    /// Builds the grid with square cells of `cell_m`.
    pub fn new(obstacles: &[Obstacle], cell_m: f64) -> Self {
        let mut lo = Vector2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vector2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for o in obstacles {
            let (a, b) = o.aabb();
            lo = lo.inf(&a);
            hi = hi.sup(&b);
        }
        if obstacles.is_empty() {
            return Self {
                cell: cell_m,
                ..Self::default()
            };
        }
        let nx = (((hi.x - lo.x) / cell_m) as usize + 1).min(MAX_CELLS_PER_AXIS);
        let ny = (((hi.y - lo.y) / cell_m) as usize + 1).min(MAX_CELLS_PER_AXIS);
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        let g = Self {
            cell: cell_m,
            origin: lo,
            nx,
            ny,
            starts: Vec::new(),
            items: Vec::new(),
        };
        for (k, o) in obstacles.iter().enumerate() {
            let (a, b) = o.aabb();
            let (x0, x1, y0, y1) = g.range(a, b);
            for cy in y0..=y1 {
                for cx in x0..=x1 {
                    lists[cy * nx + cx].push(k as u32);
                }
            }
        }
        let mut starts = Vec::with_capacity(nx * ny + 1);
        let mut items = Vec::new();
        starts.push(0);
        for l in &lists {
            items.extend_from_slice(l);
            starts.push(items.len() as u32);
        }
        Self { starts, items, ..g }
    }

    fn range(&self, a: Vector2<f64>, b: Vector2<f64>) -> (usize, usize, usize, usize) {
        let cl = |v: f64, o: f64, n: usize| -> usize {
            let c = ((v - o) / self.cell).floor();
            if c <= 0.0 {
                0
            } else {
                (c as usize).min(n - 1)
            }
        };
        (
            cl(a.x, self.origin.x, self.nx),
            cl(b.x, self.origin.x, self.nx),
            cl(a.y, self.origin.y, self.ny),
            cl(b.y, self.origin.y, self.ny),
        )
    }

    /// Appends to `out` (deduplicated, ascending) the obstacles whose bounding box
    /// may lie within `r` of `p`.
    pub fn candidates(&self, p: Vector2<f64>, r: f64, out: &mut Vec<u32>) {
        out.clear();
        if self.items.is_empty() {
            return;
        }
        let lo = p - Vector2::new(r, r);
        let hi = p + Vector2::new(r, r);
        // Outside the grid's extent entirely: nothing.
        let ext_hi = self.origin + Vector2::new(self.nx as f64, self.ny as f64) * self.cell;
        if hi.x < self.origin.x || hi.y < self.origin.y || lo.x > ext_hi.x || lo.y > ext_hi.y {
            return;
        }
        let (x0, x1, y0, y1) = self.range(lo, hi);
        for cy in y0..=y1 {
            let row = cy * self.nx;
            let a = self.starts[row + x0] as usize;
            let b = self.starts[row + x1 + 1] as usize;
            out.extend_from_slice(&self.items[a..b]);
        }
        out.sort_unstable();
        out.dedup();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn point_grid_equals_brute_force(
            pts in proptest::collection::vec((-50.0f64..50.0, -50.0f64..50.0, 0.0f64..10.0), 1..200),
            q in (-60.0f64..60.0, -60.0f64..60.0, 0.0f64..10.0),
            r in 0.1f64..30.0,
            cell in 0.5f64..20.0,
        ) {
            let points: Vec<Vector3<f64>> = pts.iter().map(|&(x, y, z)| Vector3::new(x, y, z)).collect();
            let mut g = PointGrid::default();
            g.rebuild(cell, &points, |i| i % 7 != 3);
            let p = Vector3::new(q.0, q.1, q.2);
            let got = g.within(&points, &p, r);
            let want: Vec<usize> = (0..points.len())
                .filter(|&i| i % 7 != 3 && (points[i] - p).norm_squared() <= r * r)
                .collect();
            prop_assert_eq!(got, want);
        }

        #[test]
        fn obstacle_grid_never_misses_a_close_obstacle(
            obs in proptest::collection::vec((-40.0f64..40.0, -40.0f64..40.0, 0.2f64..3.0, any::<bool>()), 1..60),
            q in (-50.0f64..50.0, -50.0f64..50.0),
            r in 0.1f64..15.0,
            cell in 0.5f64..10.0,
        ) {
            let obstacles: Vec<Obstacle> = obs.iter().map(|&(x, y, s, is_box)| if is_box {
                Obstacle::Box { center: Vector2::new(x, y), half: Vector2::new(s, s * 0.5) }
            } else {
                Obstacle::Cylinder { center: Vector2::new(x, y), radius: s }
            }).collect();
            let g = ObstacleGrid::new(&obstacles, cell);
            let p = Vector2::new(q.0, q.1);
            let mut cand = Vec::new();
            g.candidates(p, r, &mut cand);
            for (k, o) in obstacles.iter().enumerate() {
                if o.distance(p) <= r {
                    prop_assert!(cand.contains(&(k as u32)), "obstacle {} at distance {} missed", k, o.distance(p));
                }
            }
        }
    }
}
