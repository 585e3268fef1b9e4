//! The corridor guard: a safety filter between any controller and its drone that
//! keeps the drone inside the virtual corridor (`[corridor] guard_margin_m`).
//!
//! With margin m, gain k, half-width W and the drone's lateral offset s from the
//! nearest segment (positive to its left; l the unit vector along which s grows), the
//! setpoint's lateral component v·l is limited to
//!
//! ```text
//!     −k·(W − m + s)  ≤  v·l  ≤  k·(W − m − s)
//! ```
//!
//! so the drone slows to a stop at m inside either wall, and from beyond it is sent
//! back at k times its overshoot; the vertical component likewise with the
//! half-height H and the vertical offset. The other components are untouched, and a
//! setpoint already inside the bounds passes unchanged. The guard works from what
//! the drone observes of itself (its own offsets, with the state-estimate noise of
//! `[realism]`), so a real drone runs exactly the same filter. The norm is clipped to
//! v_max afterwards, as for every setpoint.
//!
//! On a corridor with bends, s is the signed distance to the nearest segment (see
//! [`crate::world::Corridor::locate`]): where the drone projects inside its segment l
//! is the segment's left; around the outside of a bend, where the corridor is a disc
//! about the vertex, l points from the vertex to the drone, so the bound holds the
//! drone inside the round join and leaves the motion along it (round the bend) free.
//! The bound is on the gradient of the distance to the axis, which is continuous
//! except where two segments are equally near (on the bisector inside a bend, where
//! both bounds hold the drone inside the overlap of their tubes).

use nalgebra::Vector3;

use crate::obs::Observation;
use crate::scenario::Scenario;

/// The corridor guard of a scenario (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorridorGuard {
    /// Lateral half-width W (m).
    pub half_width_m: f64,
    /// Vertical half-height H (m).
    pub half_height_m: f64,
    /// Margin m (m).
    pub margin_m: f64,
    /// Gain k (1/s).
    pub gain_per_s: f64,
    /// The corner detour's speed (m/s; `None`: no detour; see
    /// [`crate::controllers::SafetyFilter`]).
    pub detour_speed_m_s: Option<f64>,
}

impl CorridorGuard {
    /// The scenario's guard: `None` unless the corridor is enabled and
    /// `corridor.guard_margin_m` is set.
    pub fn of(s: &Scenario) -> Option<Self> {
        let c = &s.config.corridor;
        match (c.enabled, c.guard_margin_m) {
            (true, Some(margin_m)) => Some(Self {
                half_width_m: c.half_width_m,
                half_height_m: c.half_height_m,
                margin_m,
                gain_per_s: c.guard_gain_per_s,
                detour_speed_m_s: c.detour_speed_m_s,
            }),
            _ => None,
        }
    }

    /// The guarded velocity setpoint of a drone that observes `o` and is commanded `v`.
    pub fn apply(&self, o: &Observation, v: Vector3<f64>) -> Vector3<f64> {
        if !v.iter().all(|x| x.is_finite()) {
            return v; // the environment turns it into a hover
        }
        let k = self.gain_per_s;
        let bound = |vel: f64, offset: f64, half: f64| {
            let room = half - self.margin_m;
            vel.clamp(-k * (room + offset), k * (room - offset))
        };
        let mut out = v;
        if let Some(l) = lateral_gradient(o) {
            let vl = v.dot(&l);
            out += l * (bound(vl, o.corridor_lateral_m, self.half_width_m) - vl);
        }
        out.z = bound(v.z, o.corridor_vertical_m, self.half_height_m);
        out
    }
}

/// The unit vector along which the drone's lateral offset grows (ENU):
/// [`Observation::corridor_left_xy`], else the left of its segment direction; `None`
/// when the observation carries neither.
pub(crate) fn lateral_gradient(o: &Observation) -> Option<Vector3<f64>> {
    let [lx, ly] = o.corridor_left_xy;
    let [ax, ay] = o.corridor_axis_xy;
    if lx != 0.0 || ly != 0.0 {
        Some(Vector3::new(lx, ly, 0.0))
    } else if ax != 0.0 || ay != 0.0 {
        Some(Vector3::new(-ay, ax, 0.0))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard() -> CorridorGuard {
        CorridorGuard {
            half_width_m: 8.0,
            half_height_m: 3.0,
            margin_m: 1.0,
            gain_per_s: 1.0,
            detour_speed_m_s: None,
        }
    }

    fn at(lateral: f64, vertical: f64, axis: [f64; 2]) -> Observation {
        Observation {
            active: true,
            corridor_lateral_m: lateral,
            corridor_vertical_m: vertical,
            corridor_axis_xy: axis,
            ..Observation::default()
        }
    }

    fn close(a: Vector3<f64>, b: Vector3<f64>) {
        assert!((a - b).norm() < 1e-12, "{a:?} vs {b:?}");
    }

    #[test]
    fn inside_the_margin_a_setpoint_passes_unchanged() {
        // Axis east (l = north). At 2 m left of the axis, 5 m of room to the margin:
        // up to 5 m/s outward and 9 m/s inward pass; vertically 1 m up: 1 and 3 m/s.
        let g = guard();
        for v in [Vector3::new(3.0, 2.0, 0.5), Vector3::new(-1.0, -3.0, -2.5)] {
            close(g.apply(&at(2.0, 1.0, [1.0, 0.0]), v), v);
        }
    }

    #[test]
    fn outward_speed_is_limited_to_gain_times_room_left() {
        let g = guard();
        // 6.5 m left (0.5 m to the margin at 7 m): north 3 → 0.5, east untouched;
        // 2.5 m up (margin at 2 m, 0.5 m beyond it): up 1 → −0.5 (sent back down).
        close(
            g.apply(&at(6.5, 2.5, [1.0, 0.0]), Vector3::new(2.0, 3.0, 1.0)),
            Vector3::new(2.0, 0.5, -0.5),
        );
        // Right side, axis north (l = west, so +x is to the right): lateral −7.5 m,
        // 0.5 m beyond the margin: any eastward speed becomes 0.5 m/s westward.
        close(
            g.apply(&at(-7.5, 0.0, [0.0, 1.0]), Vector3::new(3.0, 1.0, 0.0)),
            Vector3::new(-0.5, 1.0, 0.0),
        );
    }

    #[test]
    fn a_diagonal_axis_limits_only_the_normal_component() {
        // Axis north-east: l = (−1, 1)/√2. At 7 m left (at the margin) a setpoint of
        // (0, 2) has normal component √2 → 0; its along-axis part (1, 1) stays.
        let r = std::f64::consts::FRAC_1_SQRT_2;
        close(
            guard().apply(&at(7.0, 0.0, [r, r]), Vector3::new(0.0, 2.0, 0.0)),
            Vector3::new(1.0, 1.0, 0.0),
        );
    }

    #[test]
    fn around_the_outside_of_a_bend_the_bound_is_radial() {
        // East, then north at the vertex; the drone 7.5 m from the vertex to the
        // south-east (past segment 0's end), right of it: lateral −7.5, and the offset
        // grows away from the vertex, l = −(1, −1)/√2. 0.5 m beyond the margin.
        let r = std::f64::consts::FRAC_1_SQRT_2;
        let mut o = at(-7.5, 0.0, [1.0, 0.0]);
        o.corridor_left_xy = [-r, r];
        // Radially outward at 2 m/s (v·l = −2): sent back at 0.5 m/s.
        close(
            guard().apply(&o, Vector3::new(2.0 * r, -2.0 * r, 0.0)),
            Vector3::new(-0.5 * r, 0.5 * r, 0.0),
        );
        // Round the bend (tangential, v·l = 0, below the 0.5 inward required): pushed
        // in by 0.5 m/s, the tangential 3 m/s kept.
        close(
            guard().apply(&o, Vector3::new(3.0 * r, 3.0 * r, 0.0)),
            Vector3::new(3.0 * r - 0.5 * r, 3.0 * r + 0.5 * r, 0.0),
        );
        // Segment 0's normal alone would have let this out: (2, 0) has no northward
        // part, but v·l = −√2 (outward from the vertex); it leaves at 0.5 inward.
        let v = guard().apply(&o, Vector3::new(2.0, 0.0, 0.0));
        let l = Vector3::new(-r, r, 0.0);
        assert!((v.dot(&l) - 0.5).abs() < 1e-12, "{v:?}");
    }

    #[test]
    fn non_finite_setpoints_are_left_to_the_environment() {
        let v = guard().apply(&at(7.5, 0.0, [1.0, 0.0]), Vector3::new(f64::NAN, 0.0, 0.0));
        assert!(v.x.is_nan());
    }
}
