//! The top view of an episode as an RGB image (`render()`): obstacles, the corridor,
//! the goal and every drone, north up, the whole scene fitted into the picture.

use flock::env::{Env, Status};
use flock::world::World;
use nalgebra::Vector2;

const BACKGROUND: [u8; 3] = [250, 250, 250];
const CORRIDOR: [u8; 3] = [222, 235, 247];
const OBSTACLE: [u8; 3] = [110, 110, 110];
const GOAL: [u8; 3] = [120, 200, 120];
const FLYING: [u8; 3] = [31, 119, 180];
const ARRIVED: [u8; 3] = [44, 160, 44];
const CRASHED: [u8; 3] = [214, 39, 40];
const LANDED: [u8; 3] = [148, 103, 189];

/// World ↔ picture mapping: x east to the right, y north up, one scale.
struct View {
    min: Vector2<f64>,
    m_per_px: f64,
    width: usize,
    height: usize,
}

impl View {
    fn fit(world: &World, positions: &[Vector2<f64>], width: usize, height: usize) -> Self {
        let mut lo = Vector2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        let mut grow = |p: Vector2<f64>, r: f64| {
            lo = lo.inf(&(p - Vector2::new(r, r)));
            hi = hi.sup(&(p + Vector2::new(r, r)));
        };
        for s in &world.corridor.segments {
            grow(s.a.xy(), world.corridor.half_width_m);
            grow(s.b.xy(), world.corridor.half_width_m);
        }
        grow(world.goal.xy(), world.goal_radius_m);
        for p in positions.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
            grow(*p, 1.0);
        }
        let margin = 0.03 * (hi - lo).max();
        lo -= Vector2::new(margin, margin);
        hi += Vector2::new(margin, margin);
        let span = hi - lo;
        let m_per_px = (span.x / width as f64)
            .max(span.y / height as f64)
            .max(1e-6);
        // Centre the scene.
        let used = Vector2::new(width as f64, height as f64) * m_per_px;
        let min = lo - (used - span) * 0.5;
        Self {
            min,
            m_per_px,
            width,
            height,
        }
    }

    /// The world point at the centre of pixel (col, row).
    fn world(&self, col: usize, row: usize) -> Vector2<f64> {
        Vector2::new(
            self.min.x + (col as f64 + 0.5) * self.m_per_px,
            self.min.y + ((self.height - 1 - row) as f64 + 0.5) * self.m_per_px,
        )
    }

    /// Pixel ranges covering the world box [lo, hi].
    fn cover(&self, lo: Vector2<f64>, hi: Vector2<f64>) -> (usize, usize, usize, usize) {
        let col = |x: f64| ((x - self.min.x) / self.m_per_px).floor();
        let row = |y: f64| self.height as f64 - 1.0 - ((y - self.min.y) / self.m_per_px).floor();
        let clamp = |v: f64, n: usize| v.clamp(0.0, n as f64 - 1.0) as usize;
        (
            clamp(col(lo.x), self.width),
            clamp(col(hi.x), self.width),
            clamp(row(hi.y), self.height),
            clamp(row(lo.y), self.height),
        )
    }
}

fn paint(
    img: &mut [u8],
    view: &View,
    lo: Vector2<f64>,
    hi: Vector2<f64>,
    colour: [u8; 3],
    inside: impl Fn(Vector2<f64>) -> bool,
) {
    let (c0, c1, r0, r1) = view.cover(lo, hi);
    for row in r0..=r1 {
        for col in c0..=c1 {
            if inside(view.world(col, row)) {
                let k = 3 * (row * view.width + col);
                img[k..k + 3].copy_from_slice(&colour);
            }
        }
    }
}

/// The top view of `env` now, `width` × `height` pixels, rows top to bottom, RGB.
pub fn top_view(env: &Env, width: usize, height: usize) -> Vec<u8> {
    let world = env.world();
    let positions: Vec<Vector2<f64>> = env.states().iter().map(|s| s.position_enu.xy()).collect();
    let view = View::fit(world, &positions, width, height);
    let mut img = BACKGROUND.repeat(width * height);
    let all = (view.world(0, height - 1), view.world(width - 1, 0));
    if world.corridor.enabled {
        let c = &world.corridor;
        let z = c.start.z;
        paint(&mut img, &view, all.0, all.1, CORRIDOR, |p| {
            let fix = c.locate(&nalgebra::Vector3::new(p.x, p.y, z));
            fix.lateral_m.abs() <= c.half_width_m && (0.0..=c.length_m).contains(&fix.along_m)
        });
    }
    let g = world.goal.xy();
    let r = world.goal_radius_m;
    paint(
        &mut img,
        &view,
        g - Vector2::new(r, r),
        g + Vector2::new(r, r),
        GOAL,
        |p| (p - g).norm() <= r,
    );
    for o in &world.obstacles {
        let (lo, hi) = o.aabb();
        paint(&mut img, &view, lo, hi, OBSTACLE, |p| o.distance(p) <= 0.0);
    }
    // Drones: discs of at least 2.5 px (or their collision radius, if larger).
    let radius = (env.scenario().airframe.config.collision_radius_m).max(2.5 * view.m_per_px);
    for (p, s) in positions.iter().zip(env.status()) {
        if !p.iter().all(|v| v.is_finite()) {
            continue;
        }
        let colour = match s {
            Status::Flying => FLYING,
            Status::Arrived(_) => ARRIVED,
            Status::Crashed(_) => CRASHED,
            Status::Landed(_) => LANDED,
        };
        let d = Vector2::new(radius, radius);
        paint(&mut img, &view, p - d, p + d, colour, |q| {
            (q - p).norm() <= radius
        });
    }
    img
}
