//! Spatial cells: the horizontal grid that state batches travel in (DESIGN.md §7).
//!
//! The plane is cut into squares of side `side_m` metres; cell `(cx, cy)` covers
//! `[cx·side, (cx+1)·side) × [cy·side, (cy+1)·side)` in ENU x (east) and y (north). The
//! sim-server publishes one batch per occupied cell; an agent subscribes to the cells its
//! communication disc touches, [`cells_within`] (3 × 3 or fewer when `side_m ≥ d_com`).
//!
//! `side_m` must be positive and finite. Coordinates whose cell index does not fit an `i32`
//! saturate to `i32::MIN`/`i32::MAX`; NaN maps to cell 0.
//!
//! ```
//! use wire::cells::{cell_of, cells_within};
//! assert_eq!(cell_of(-0.5, 25.0, 10.0), (-1, 2));
//! // A disc of radius 10 m in a 10 m grid touches at most 3 × 3 cells.
//! let cells = cells_within(5.0, 5.0, 10.0, 10.0);
//! assert!(cells.len() <= 9 && cells.contains(&(0, 0)));
//! ```

/// Index of `v / side_m`, floored and saturated to `i32`.
fn index(v: f64, side_m: f64) -> i32 {
    // `as` saturates out-of-range values and maps NaN to 0.
    (v / side_m).floor() as i32
}

/// The cell containing the point `(x, y)`: `(floor(x / side_m), floor(y / side_m))`.
pub fn cell_of(x: f64, y: f64, side_m: f64) -> (i32, i32) {
    (index(x, side_m), index(y, side_m))
}

/// Distance from `v` to the interval `[lo, hi]` (0 inside).
fn gap(v: f64, lo: f64, hi: f64) -> f64 {
    (lo - v).max(v - hi).max(0.0)
}

/// Every cell that the closed disc of radius `radius_m` around `(x, y)` touches, sorted by
/// `(cx, cy)`.
///
/// A cell is kept when its closest point lies within `radius_m` of the centre, up to a relative
/// slack of 1e-9 that absorbs rounding, so a point within the radius always falls in a returned
/// cell (a cell that the disc only grazes may be included). The centre's own cell is always
/// included; a negative or NaN radius counts as 0; a non-finite centre gives its (saturated)
/// cell alone.
pub fn cells_within(x: f64, y: f64, radius_m: f64, side_m: f64) -> Vec<(i32, i32)> {
    let center = cell_of(x, y, side_m);
    let r = radius_m.max(0.0);
    if !(x.is_finite() && y.is_finite() && r.is_finite()) {
        return vec![center];
    }
    let slack = 1e-9 * (r + side_m + x.abs() + y.abs());
    let reach = r + slack;
    // One extra cell on each side guards against rounding in `x ± r`; the distance test below
    // decides.
    let lo_x = i64::from(index(x - reach, side_m)) - 1;
    let hi_x = i64::from(index(x + reach, side_m)) + 1;
    let lo_y = i64::from(index(y - reach, side_m)) - 1;
    let hi_y = i64::from(index(y + reach, side_m)) + 1;
    let mut out = Vec::new();
    for cx in lo_x.max(i64::from(i32::MIN))..=hi_x.min(i64::from(i32::MAX)) {
        let x0 = cx as f64 * side_m;
        let dx = gap(x, x0, x0 + side_m);
        if dx > reach {
            continue;
        }
        for cy in lo_y.max(i64::from(i32::MIN))..=hi_y.min(i64::from(i32::MAX)) {
            let y0 = cy as f64 * side_m;
            let dy = gap(y, y0, y0 + side_m);
            let cell = (cx as i32, cy as i32);
            if dx.hypot(dy) <= reach || cell == center {
                out.push(cell);
            }
        }
    }
    if !out.contains(&center) {
        // Only reachable when rounding puts the centre's cell outside the scanned range.
        out.push(center);
        out.sort_unstable();
    }
    out
}

/// The `(2·half + 1)²` cells of the square block around `center`, sorted by `(cx, cy)`.
///
/// A negative `half` counts as 0; cells beyond the `i32` range are left out.
pub fn block(center: (i32, i32), half: i32) -> Vec<(i32, i32)> {
    let h = i64::from(half.max(0));
    let range = |c: i32| {
        let c = i64::from(c);
        (c - h).max(i64::from(i32::MIN))..=(c + h).min(i64::from(i32::MAX))
    };
    let mut out = Vec::new();
    for cx in range(center.0) {
        for cy in range(center.1) {
            out.push((cx as i32, cy as i32));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn cell_of_floors_and_saturates() {
        assert_eq!(cell_of(0.0, 0.0, 10.0), (0, 0));
        assert_eq!(cell_of(9.999, 10.0, 10.0), (0, 1));
        assert_eq!(cell_of(-0.001, -10.0, 10.0), (-1, -1));
        assert_eq!(cell_of(-10.001, 35.0, 10.0), (-2, 3));
        assert_eq!(cell_of(1e300, -1e300, 1.0), (i32::MAX, i32::MIN));
        assert_eq!(
            cell_of(f64::INFINITY, f64::NEG_INFINITY, 1.0),
            (i32::MAX, i32::MIN)
        );
        assert_eq!(cell_of(f64::NAN, 5.0, 1.0), (0, 5));
    }

    #[test]
    fn block_sizes_and_order() {
        assert_eq!(block((0, 0), 0), vec![(0, 0)]);
        let b = block((2, -3), 1);
        assert_eq!(b.len(), 9);
        assert_eq!(b[0], (1, -4));
        assert_eq!(b[8], (3, -2));
        assert!(b.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(block((0, 0), 2).len(), 25);
        assert_eq!(block((5, 5), -1), vec![(5, 5)]);
        assert_eq!(block((i32::MAX, 0), 1).len(), 6);
    }

    #[test]
    fn disc_is_exact_not_square() {
        // Centre of cell (0,0) in a 10 m grid, radius 6 m: the four side neighbours are touched
        // (5 m away) but not the corners (√50 ≈ 7.07 m away).
        let c = cells_within(5.0, 5.0, 6.0, 10.0);
        assert_eq!(c, vec![(-1, 0), (0, -1), (0, 0), (0, 1), (1, 0)]);
        // Radius 7.5 m reaches the corners too.
        assert_eq!(cells_within(5.0, 5.0, 7.5, 10.0), block((0, 0), 1));
        // Radius 0: the own cell only.
        assert_eq!(cells_within(5.0, 5.0, 0.0, 10.0), vec![(0, 0)]);
        assert_eq!(cells_within(5.0, 5.0, -1.0, 10.0), vec![(0, 0)]);
        assert_eq!(cells_within(5.0, 5.0, f64::NAN, 10.0), vec![(0, 0)]);
        assert_eq!(cells_within(f64::NAN, 5.0, 3.0, 10.0), vec![(0, 0)]);
        // side ≥ d_com: never more than 3 × 3.
        assert!(cells_within(0.1, 9.9, 10.0, 10.0).len() <= 9);
    }

    proptest! {
        #[test]
        fn point_in_disc_lies_in_a_returned_cell(
            x in -1e4f64..1e4,
            y in -1e4f64..1e4,
            side in 0.5f64..100.0,
            radius_frac in 0.0f64..3.0,
            rho_frac in 0.0f64..=1.0,
            theta in 0.0f64..std::f64::consts::TAU,
        ) {
            let radius = radius_frac * side;
            let rho = rho_frac * radius;
            let (px, py) = (x + rho * theta.cos(), y + rho * theta.sin());
            let cells = cells_within(x, y, radius, side);
            prop_assert!(cells.contains(&cell_of(px, py, side)));
            prop_assert!(cells.contains(&cell_of(x, y, side)));
            prop_assert!(cells.windows(2).all(|w| w[0] < w[1]));
            // Never more than the bounding square of the disc.
            let n = (2.0 * radius / side + 1e-6).ceil() as usize + 1;
            prop_assert!(cells.len() <= n * n, "{} > {}", cells.len(), n * n);
        }

        #[test]
        fn points_on_cell_borders(
            cx in -1000i32..1000, cy in -1000i32..1000,
            side in 0.5f64..100.0, radius_frac in 0.0f64..2.0,
        ) {
            // Centre exactly on a grid corner; the points at distance `radius` along the axes.
            let (x, y) = (f64::from(cx) * side, f64::from(cy) * side);
            let radius = radius_frac * side;
            let cells = cells_within(x, y, radius, side);
            for (px, py) in [(x + radius, y), (x - radius, y), (x, y + radius), (x, y - radius)] {
                prop_assert!(cells.contains(&cell_of(px, py, side)));
            }
        }
    }
}
