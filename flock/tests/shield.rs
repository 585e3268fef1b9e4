//! The shield (`[shield]`) in the model: drones flown straight at an obstacle wall
//! and head-on at each other collide without it and stop short with it; its keys are
//! validated, name themselves in errors, and travel in the mission text.

use std::path::{Path, PathBuf};

use flock::controllers::{Action, Controller, Guarded, SafetyFilter, ShieldMemory};
use flock::env::Env;
use flock::obs::Observation;
use flock::scenario::Scenario;
use nalgebra::Vector3;

fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios")
}

/// `extra` overlaid on open-5 (5 drones, goal 80 m east, 3 m/s).
fn open5(extra: &str) -> Result<Scenario, flock::ConfigError> {
    let text = format!("base = \"open-5.toml\"\n{extra}");
    Scenario::parse(&text, &scenarios_dir().join("test-overlay.toml"))
}

/// Flies straight at the goal at full speed, whatever is in the way.
struct Straight(f64);

impl Controller for Straight {
    fn name(&self) -> &str {
        "straight"
    }
    fn act(&mut self, obs: &[Observation], actions: &mut [Action]) {
        for (o, a) in obs.iter().zip(actions.iter_mut()) {
            a.velocity_enu = o.goal_direction_enu * self.0;
        }
    }
}

/// A row of boxes across the whole corridor 20 m ahead (x 20–22 m, y ±12 m).
const WALL: &str =
    "[[obstacles.fixed]]\nkind = \"box\"\ncenter_m = [21.0, 0.0]\nhalf_extents_m = [1.0, 12.0]\n";

/// Flies `s` for `seconds` with `Straight` behind the scenario's safety filter; returns
/// the number of collisions and the largest x any drone reached.
fn fly(s: &Scenario, seconds: f64) -> (usize, f64) {
    let mut env = Env::new(s, 11);
    let mut c = Guarded::wrap(Box::new(Straight(s.config.v_max_m_s)), s);
    let mut a = vec![Action::default(); s.config.agents];
    let ticks = (seconds * f64::from(s.config.control_hz)) as usize;
    let mut max_x = f64::MIN;
    for _ in 0..ticks {
        if env.done() {
            break;
        }
        c.act(env.observations(), &mut a);
        env.step(&a);
        for st in env.states() {
            max_x = max_x.max(st.position_enu.x);
        }
    }
    let m = env.metrics();
    let collided = (m.collision_rate * s.config.agents as f64).round() as usize;
    (collided, max_x)
}

#[test]
fn the_shield_stops_drones_short_of_a_wall_they_fly_straight_at() {
    // Without the shield every drone hits the wall.
    let plain = open5(WALL).expect("wall");
    let (hit, _) = fly(&plain, 20.0);
    assert_eq!(hit, 5, "without a shield every drone hits the wall");
    // With it (margin 0.5 m beyond the 0.3 m radius, gain 1/s) none does, and none
    // gets closer to the face (x = 20) than the collision radius: the drones stop
    // about 0.8 m short of it (a first-order approach of the setpoint bound). The
    // corridor guard keeps them from sliding round the wall's ends (a corner that
    // points between two rays is seen late: the shield is as fine as the scan), and
    // the neighbour bound keeps them from piling up where wall and guard meet.
    let shielded = open5(&format!(
        "{WALL}[corridor]\nguard_margin_m = 1.0\n[shield]\nobstacle_margin_m = 0.5\nneighbour_margin_m = 0.3\ngain_per_s = 1.0\n"
    ))
    .expect("s");
    let (hit, max_x) = fly(&shielded, 30.0);
    assert_eq!(hit, 0, "no drone hits the wall behind the shield");
    assert!(max_x < 20.0 - 0.3, "closest approach x = {max_x}");
    assert!(max_x > 20.0 - 2.0, "stopped too early: x = {max_x}");
}

#[test]
fn the_shield_keeps_neighbours_apart() {
    // Goal behind the start, on the lattice's axis: drones flying straight at it
    // converge on one point; without a neighbour bound they collide, with one none do.
    let converge = "[goal]\nposition_enu_m = [40.0, 0.0, 6.0]\nradius_m = 0.5\n";
    let (hit, _) = fly(&open5(converge).expect("converge"), 30.0);
    assert!(
        hit >= 2,
        "converging drones collide without a shield ({hit})"
    );
    let (hit, _) = fly(
        &open5(&format!("{converge}[shield]\nneighbour_margin_m = 0.3\n")).expect("s"),
        30.0,
    );
    assert_eq!(hit, 0, "no collision with the neighbour bound");
}

#[test]
fn shield_keys_are_checked_and_travel_in_the_mission_text() {
    let err = |extra: &str| open5(extra).expect_err("must fail").to_string();
    let e = err("[shield]\nobstacle_margin = 0.5\n");
    assert!(e.contains("obstacle_margin"), "{e}");
    let e = err("[shield]\nobstacle_margin_m = -0.5\n");
    assert!(e.contains("shield.obstacle_margin_m"), "{e}");
    let e = err("[shield]\nneighbour_margin_m = 0.3\ngain_per_s = 0.0\n");
    assert!(e.contains("shield.gain_per_s"), "{e}");
    let e = err("[shield]\nobstacle_margin_m = 0.3\nresponse_time_s = -0.1\n");
    assert!(e.contains("shield.response_time_s"), "{e}");
    let e = err("[shield]\nobstacle_margin_m = 0.3\nmemory_s = 11.0\n");
    assert!(e.contains("shield.memory_s"), "{e}");
    let e = err("[shield]\nobstacle_margin_m = 0.3\ndrift_time_constant_s = -0.5\n");
    assert!(e.contains("shield.drift_time_constant_s"), "{e}");
    // Mission text: the agents rebuild the same filter from it.
    let s = open5(
        "[shield]\nobstacle_margin_m = 0.4\nneighbour_margin_m = 0.2\nresponse_time_s = 0.5\nmemory_s = 10.0\ndrift_time_constant_s = 0.5\n",
    )
    .expect("ok");
    let (text, af) = s.to_toml();
    let back = Scenario::parse_with_airframe(&text, &af, Path::new("<mission>")).expect("parses");
    assert_eq!(back.config.shield, s.config.shield);
    let (t, _) = open5("").expect("plain").to_toml();
    assert!(!t.contains("shield"), "{t}");
}

#[test]
fn the_detour_key_is_checked_and_travels_in_the_mission_text() {
    let err = |extra: &str| open5(extra).expect_err("must fail").to_string();
    let shield = "[shield]\nobstacle_margin_m = 0.3\n";
    let e = err(&format!(
        "[corridor]\nguard_margin_m = 1.0\ndetour_speed_m_s = 0.0\n{shield}"
    ));
    assert!(e.contains("corridor.detour_speed_m_s"), "{e}");
    // At most v_max (3 m/s in open-5).
    let e = err(&format!(
        "[corridor]\nguard_margin_m = 1.0\ndetour_speed_m_s = 3.5\n{shield}"
    ));
    assert!(e.contains("corridor.detour_speed_m_s"), "{e}");
    // Without the guard or the shield's scan it could never act: refused.
    for extra in [
        format!("[corridor]\ndetour_speed_m_s = 1.0\n{shield}"),
        "[corridor]\nguard_margin_m = 1.0\ndetour_speed_m_s = 1.0\n".to_string(),
        "[corridor]\nguard_margin_m = 1.0\ndetour_speed_m_s = 1.0\n[shield]\nneighbour_margin_m = 0.3\n"
            .to_string(),
    ] {
        let e = err(&extra);
        assert!(
            e.contains("corridor.detour_speed_m_s") && e.contains("guard_margin_m"),
            "{e}"
        );
    }
    let s = open5(&format!(
        "[corridor]\nguard_margin_m = 1.0\ndetour_speed_m_s = 1.0\n{shield}"
    ))
    .expect("ok");
    let (text, af) = s.to_toml();
    let back = Scenario::parse_with_airframe(&text, &af, Path::new("<mission>")).expect("parses");
    assert_eq!(back.config.corridor.detour_speed_m_s, Some(1.0));
    assert_eq!(back.config.corridor, s.config.corridor);
}

/// corridor-true-5 (obstacles inside and outside the corridor, guard, shield and detour)
/// with `extra` overlaid.
fn corridor_true_5(extra: &str) -> Scenario {
    let text = format!("base = \"corridor-true-5.toml\"\n{extra}");
    Scenario::parse(&text, &scenarios_dir().join("test-overlay.toml")).expect("scenario")
}

#[test]
fn the_corner_detour_frees_drones_pinned_where_an_obstacle_meets_the_guards_bound() {
    // Episode 63 of evaluation seed 7001 on corridor-true-5, as `trainer eval` flies
    // it: an obstacle of radius ~1.4 m at y = −5.1 m leaves 0.5 m to the guard's bound
    // (y = −7 m). Vásárhelyi steers drones 0 and 2 round its outside, the guard holds
    // them at the bound in front of it, and they wait there until the timeout. With the
    // detour they back away from the wall, pass inside, and every drone arrives.
    let run = |s: &Scenario| {
        let mut c = flock::controllers::by_name("vasarhelyi", s).expect("vasarhelyi");
        flock::episode::run(s, c.as_mut(), 63, flock::rng::episode_seed(7001, 63), None)
    };
    // corridor-true-5 ships with the detour: without it first.
    let mut without = corridor_true_5("");
    assert_eq!(without.config.corridor.detour_speed_m_s, Some(1.0));
    without.config.corridor.detour_speed_m_s = None;
    let pinned = run(&without);
    let stuck: Vec<usize> = pinned
        .events
        .iter()
        .filter(|e| e.kind == flock::metrics::EventKind::Timeout)
        .map(|e| {
            assert!(
                (e.position_enu[1] + 7.0).abs() < 0.05,
                "drone {} timed out off the bound: {:?}",
                e.agent,
                e.position_enu
            );
            e.agent
        })
        .collect();
    assert_eq!(stuck, [0, 2], "the drones pinned at the bound");
    let freed = run(&corridor_true_5(""));
    assert_eq!(freed.metrics.success_rate, 1.0, "{:?}", freed.events);
    assert_eq!(freed.metrics.collision_rate, 0.0);
    assert_eq!(freed.metrics.corridor_conformance, 1.0);
}

/// One sih-quadx drone hovering 4.6 m south of a long wall (face at y = 3.5 m) in a
/// steady 4 m/s wind blowing north, its scan all round (360°, 36 rays: the nose of a
/// drone commanded south turns from the wall), behind the shield (margin 0.3 m, gain
/// 2/s, lag 0.3 s) with `drift` as its drift time constant, commanded to hover (a zero
/// setpoint) for 40 s. Returns the closest and the final distance from the drone's
/// centre to the face, and the final filtered setpoint and drift estimate (north).
fn blown_at_a_wall(drift: f64) -> (f64, f64, f64, f64) {
    let s = open5(&format!(
        "agents = 1\n[sensing]\ntheta_scan_deg = 360.0\nrays = 36\n\
         [[obstacles.fixed]]\nkind = \"box\"\ncenter_m = [0.0, 4.5]\nhalf_extents_m = [30.0, 1.0]\n\
         [realism.wind]\nsteady_speed_m_s = 4.0\nsteady_toward_deg = 90.0\n\
         [shield]\nobstacle_margin_m = 0.3\ngain_per_s = 2.0\nresponse_time_s = 0.3\ndrift_time_constant_s = {drift}\n"
    ))
    .expect("scenario");
    let mut env = Env::new(&s, 3);
    let f = SafetyFilter::of(&s).expect("a filter");
    let mut mem = ShieldMemory::default();
    let mut a = vec![Action::default(); 1];
    let mut closest = f64::MAX;
    for _ in 0..(40 * s.config.control_hz) {
        assert!(!env.done(), "the drone collided");
        a[0].velocity_enu = f.apply_remembering(&env.observations()[0], &mut mem, Vector3::zeros());
        env.step(&a);
        closest = closest.min(3.5 - env.states()[0].position_enu.y);
    }
    let last = 3.5 - env.states()[0].position_enu.y;
    (closest, last, a[0].velocity_enu.y, mem.drift().y)
}

#[test]
fn a_drone_blown_at_a_wall_holds_the_margin_with_the_drift_estimate() {
    // The shield holds a drone where γ·(room) − d̂ equals what it must command to stand
    // still. The velocity loop leaves a steady error against the wind (its integrator
    // is capped), so that setpoint u points away from the wall. Without the estimate
    // (d̂ = 0) the drone stands inside the margin by −u/γ; with it d̂ → −u, room → 0 and
    // it stands at the margin, r + m = 0.6 m from the face.
    let (closest, last, u, d) = blown_at_a_wall(0.0);
    assert_eq!(d, 0.0);
    assert!(u < -0.3, "it must push back against the wind: {u} m/s");
    assert!(
        (last - (0.6 + u / 2.0)).abs() < 0.02,
        "without: {last} m, u {u}"
    );
    assert!(closest < 0.4, "without: as close as {closest} m");
    let (closest, last, u, d) = blown_at_a_wall(0.5);
    assert!(
        (d + u).abs() < 0.01,
        "the estimate {d} is the push back {u}"
    );
    assert!((last - 0.6).abs() < 0.02, "with: {last} m");
    assert!(closest > 0.5, "with: as close as {closest} m");
}
