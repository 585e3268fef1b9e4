//! NED/FRD (MAVLink, PX4) ↔ ENU/FLU (Starling).
//!
//! World: NED `(north, east, down)` ↔ ENU `(east, north, up)`: swap the first two
//! components and negate the third. Body: FRD `(forward, right, down)` ↔ FLU
//! `(forward, left, up)`: negate the second and third. Both maps are their own
//! inverse. Attitudes: PX4's quaternion rotates body FRD vectors into world NED
//! (`v_ned = q_ned · v_frd`); Starling's rotates body FLU into world ENU, so
//! `q_enu = q_A ⊗ q_ned ⊗ q_B` with `A` = NED→ENU (π about (1, 1, 0)/√2) and
//! `B` = FLU→FRD (π about x). Yaw: `ψ_enu = π/2 − ψ_ned` (0 = facing east,
//! counter-clockwise positive, versus 0 = north, clockwise positive); yaw rates
//! about up are minus yaw rates about down.

use std::f64::consts::{FRAC_1_SQRT_2, FRAC_PI_2, PI};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// A world vector, NED → ENU (also ENU → NED: the map is an involution).
pub fn ned_to_enu(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// A world vector, ENU → NED.
pub fn enu_to_ned(v: Vector3<f64>) -> Vector3<f64> {
    ned_to_enu(v)
}

/// A body vector, FRD → FLU (also FLU → FRD).
pub fn frd_to_flu(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// A body vector, FLU → FRD.
pub fn flu_to_frd(v: Vector3<f64>) -> Vector3<f64> {
    frd_to_flu(v)
}

fn q_ned_to_enu() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2, 0.0))
}

fn q_flu_to_frd() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// Attitude: (body FRD → world NED) to (body FLU → world ENU).
pub fn attitude_ned_frd_to_enu_flu(q_ned: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let q = q_ned_to_enu() * q_ned * q_flu_to_frd();
    // Keep w ≥ 0 so that equal attitudes compare equal component-wise.
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

/// Attitude: (body FLU → world ENU) to (body FRD → world NED).
pub fn attitude_enu_flu_to_ned_frd(q_enu: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    // A and B are half-turns, so each is its own inverse.
    let q = q_ned_to_enu() * q_enu * q_flu_to_frd();
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

/// MAVLink quaternion array `[w, x, y, z]` (ATTITUDE_QUATERNION.q1..q4, ODOMETRY.q,
/// SET_ATTITUDE_TARGET.q) to a unit quaternion; `None` if non-finite or too far from
/// unit norm (more than 1e-3).
pub fn quaternion_from_wxyz(q: [f32; 4]) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
        return None;
    }
    Some(UnitQuaternion::new_normalize(q))
}

/// A unit quaternion as MAVLink's `[w, x, y, z]` `f32` array.
pub fn quaternion_to_wxyz(q: &UnitQuaternion<f64>) -> [f32; 4] {
    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
}

/// Wrap an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let mut a = (a + PI).rem_euclid(2.0 * PI) - PI;
    if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Yaw, NED convention (0 = north, clockwise) → ENU (0 = east, counter-clockwise).
pub fn yaw_ned_to_enu(yaw_ned: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - yaw_ned)
}

/// Yaw, ENU convention → NED (the same formula: the map is an involution).
pub fn yaw_enu_to_ned(yaw_enu: f64) -> f64 {
    yaw_ned_to_enu(yaw_enu)
}

/// Yaw rate about world down (NED) → about world up (ENU), and back.
pub fn yaw_rate_ned_to_enu(rate: f64) -> f64 {
    -rate
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vector3<f64>, b: Vector3<f64>) {
        assert!((a - b).norm() < 1e-12, "{a:?} != {b:?}");
    }

    #[test]
    fn world_vectors() {
        // 1 m north, 2 m east, 3 m down = 2 m east, 1 m north, 3 m below.
        close(
            ned_to_enu(Vector3::new(1.0, 2.0, 3.0)),
            Vector3::new(2.0, 1.0, -3.0),
        );
        close(
            enu_to_ned(Vector3::new(2.0, 1.0, -3.0)),
            Vector3::new(1.0, 2.0, 3.0),
        );
    }

    #[test]
    fn body_vectors() {
        // Forward 1, right 2, down 3 = forward 1, left -2, up -3.
        close(
            frd_to_flu(Vector3::new(1.0, 2.0, 3.0)),
            Vector3::new(1.0, -2.0, -3.0),
        );
        close(
            flu_to_frd(frd_to_flu(Vector3::new(0.3, -0.2, 0.9))),
            Vector3::new(0.3, -0.2, 0.9),
        );
    }

    #[test]
    fn level_facing_north() {
        // PX4 identity attitude: level, nose north. In ENU that is yaw +90°.
        let q = attitude_ned_frd_to_enu_flu(&UnitQuaternion::identity());
        let expect = UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2);
        assert!(q.angle_to(&expect) < 1e-12, "{q:?}");
        // The nose (body x) points north = ENU +y.
        close(q * Vector3::x(), Vector3::y());
        // Body up (FLU z) is world up.
        close(q * Vector3::z(), Vector3::z());
    }

    #[test]
    fn attitude_maps_vectors_consistently() {
        // For a generic attitude: v_enu = q_enu · v_flu must equal
        // ned_to_enu(q_ned · flu_to_frd(v_flu)).
        let q_ned = UnitQuaternion::from_euler_angles(0.3, -0.4, 2.1);
        let q_enu = attitude_ned_frd_to_enu_flu(&q_ned);
        for v in [Vector3::x(), Vector3::y(), Vector3::new(0.2, -1.3, 0.7)] {
            close(q_enu * v, ned_to_enu(q_ned * flu_to_frd(v)));
        }
        let back = attitude_enu_flu_to_ned_frd(&q_enu);
        assert!(back.angle_to(&q_ned) < 1e-12);
    }

    #[test]
    fn roll_right_is_roll_left_negated() {
        // PX4 roll +0.2 rad (right wing down) = FLU roll -0.2 about the forward axis...
        // expressed in ENU with the nose north: rotation about world north (+y ENU).
        let q_ned = UnitQuaternion::from_euler_angles(0.2, 0.0, 0.0);
        let q_enu = attitude_ned_frd_to_enu_flu(&q_ned);
        // Body left (FLU +y) tips up: its world-up component is sin(0.2).
        let left = q_enu * Vector3::y();
        assert!((left.z - 0.2f64.sin()).abs() < 1e-12, "{left:?}");
    }

    #[test]
    fn yaw_conventions() {
        assert!((yaw_ned_to_enu(0.0) - FRAC_PI_2).abs() < 1e-12); // north
        assert!((yaw_ned_to_enu(FRAC_PI_2) - 0.0).abs() < 1e-12); // east
        assert!((yaw_ned_to_enu(PI) + FRAC_PI_2).abs() < 1e-12); // south
        assert!((yaw_ned_to_enu(-FRAC_PI_2) - PI).abs() < 1e-12); // west → π (not -π)
        for y in [-3.0, -1.0, 0.0, 0.5, 3.1] {
            assert!((yaw_enu_to_ned(yaw_ned_to_enu(y)) - y).abs() < 1e-12);
        }
        assert_eq!(yaw_rate_ned_to_enu(0.5), -0.5);
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
    }

    #[test]
    fn quaternion_arrays() {
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let back = quaternion_from_wxyz(quaternion_to_wxyz(&q)).expect("unit");
        assert!(back.angle_to(&q) < 1e-6);
        assert!(quaternion_from_wxyz([f32::NAN, 0.0, 0.0, 0.0]).is_none());
        assert!(quaternion_from_wxyz([0.5, 0.0, 0.0, 0.0]).is_none());
    }
}
