//! The corridor as a constraint: polyline corridors with bends (offsets and
//! containment against the nearest segment, hand-computed), their validation, the
//! outside obstacle band (density, clearances, a free path), exit and re-entry
//! events, and the observation's local corridor (layout versions 2 and 3).

use std::path::{Path, PathBuf};

use flock::controllers::{self, Action};
use flock::dynamics::QuadState;
use flock::env::Env;
use flock::metrics::EventKind;
use flock::obs::ObsLayout;
use flock::scenario::Scenario;
use flock::world::{Obstacle, World};
use nalgebra::{Vector2, Vector3};

fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios")
}

fn load(name: &str) -> Scenario {
    Scenario::load(&scenarios_dir().join(format!("{name}.toml"))).expect("scenario")
}

/// `extra` overlaid on `base` (a file in configs/scenarios).
fn overlay(base: &str, extra: &str) -> Result<Scenario, flock::ConfigError> {
    let text = format!("base = \"{base}.toml\"\n{extra}");
    Scenario::parse(&text, &scenarios_dir().join("test-overlay.toml"))
}

/// Start (0, 0, 6) → (40, 0, 6) → goal (40, 40, 10): a 90° left bend, the second
/// segment climbing 4 m; half-width 8, half-height 3 (obstacles-5's corridor).
fn bend() -> Scenario {
    overlay(
        "open-5",
        "[goal]\nposition_enu_m = [40.0, 40.0, 10.0]\n[corridor]\nwaypoints_enu_m = [[40.0, 0.0, 6.0]]\n",
    )
    .expect("bend")
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn polyline_offsets_around_a_90_degree_bend_match_hand_values() {
    let c = World::generate(&bend(), 0).corridor;
    assert_eq!(c.segments.len(), 2);
    assert!(close(c.length_m, 80.0));
    // (point, nearest segment, along, lateral, vertical, left, to the bend), worked by
    // hand; left is the unit vector along which the lateral offset grows, and the
    // distance to the bend is along the segment's line to its end (none on the last):
    let cases = [
        // On segment 0: 3 m left of it (segment 1's line is 20 m away).
        ([20.0, 3.0, 7.0], 0, 20.0, 3.0, 1.0, [0.0, 1.0], 20.0),
        // Inside the bend: 5 m from segment 0, 2 m west (left) of segment 1, 5 m up
        // it, where its axis is at 6 + 4·5/40 = 6.5 m.
        (
            [38.0, 5.0, 6.0],
            1,
            45.0,
            2.0,
            -0.5,
            [-1.0, 0.0],
            f64::INFINITY,
        ),
        // Outside the bend, past both ends: the vertex (40, 0) is nearest to both
        // (5 m, a tie kept by segment 0), right of both: lateral −5, along 40; the
        // offset grows towards the vertex, (3, −4)/5 · (−1).
        ([43.0, -4.0, 6.0], 0, 40.0, -5.0, 0.0, [-0.6, 0.8], -3.0),
        // On segment 0's line past the vertex: 5 m from both, but segment 1 projects
        // it inside its extent: 5 m east = right of north.
        (
            [45.0, 0.0, 6.0],
            1,
            40.0,
            -5.0,
            0.0,
            [-1.0, 0.0],
            f64::INFINITY,
        ),
        // Before the start, the first segment extends backwards.
        ([-5.0, 2.0, 6.0], 0, -5.0, 2.0, 0.0, [0.0, 1.0], 45.0),
        // Past the goal, the last extends forwards (altitude held at the goal's 10 m).
        (
            [41.0, 60.0, 12.0],
            1,
            100.0,
            -1.0,
            2.0,
            [-1.0, 0.0],
            f64::INFINITY,
        ),
    ];
    for (p, seg, along, lat, ver, left, to_bend) in cases {
        let f = c.locate(&Vector3::from(p));
        assert_eq!(f.segment, seg, "{p:?}: {f:?}");
        assert!(
            close(f.along_m, along) && close(f.lateral_m, lat) && close(f.vertical_m, ver),
            "{p:?}: {f:?}, want along {along} lateral {lat} vertical {ver}"
        );
        assert_eq!(
            c.offsets(&Vector3::from(p)),
            (f.along_m, f.lateral_m, f.vertical_m)
        );
        let (dir, next) = if seg == 0 {
            ([1.0, 0.0], [0.0, 1.0])
        } else {
            ([0.0, 1.0], [0.0, 1.0])
        };
        assert_eq!([f.dir_xy.x, f.dir_xy.y], dir, "{p:?}");
        assert_eq!([f.next_dir_xy.x, f.next_dir_xy.y], next, "{p:?}");
        assert!(
            close(f.left_xy.x, left[0]) && close(f.left_xy.y, left[1]),
            "{p:?}: left {:?}, want {left:?}",
            f.left_xy
        );
        assert_eq!(f.to_bend_m, to_bend, "{p:?}");
    }
}

/// The progress term's distance: along the polyline round the bend (the axis left
/// past the nearest point, with the offsets), straight to the goal on a straight
/// corridor, worked by hand.
#[test]
fn progress_distance_runs_round_the_bend_and_is_straight_otherwise() {
    let c = World::generate(&bend(), 0).corridor;
    let goal = Vector3::new(40.0, 40.0, 10.0);
    // On segment 0, 20 m along, 3 m left, 1 m up: 60 m of axis left.
    let d = c.progress_distance(&Vector3::new(20.0, 3.0, 7.0), &goal);
    assert!(close(d, (3600.0f64 + 9.0 + 1.0).sqrt()), "{d}");
    // Straight to the goal would be √(20² + 37² + 3²) ≈ 42.2 m: flying east along
    // segment 0 lowers the distance by its speed, though it does not approach the goal.
    let a = c.progress_distance(&Vector3::new(10.0, 0.0, 6.0), &goal);
    let b = c.progress_distance(&Vector3::new(11.0, 0.0, 6.0), &goal);
    assert!(close(a - b, 1.0), "{a} → {b}");
    // Up segment 1 at (40, 30, 9): 10 m left, on the axis (its altitude 6 + 4·30/40).
    let d = c.progress_distance(&Vector3::new(40.0, 30.0, 9.0), &goal);
    assert!(close(d, 10.0), "{d}");
    // A straight corridor: the Euclidean distance, bit for bit.
    let s = load("obstacles-5");
    let w = World::generate(&s, 0);
    let p = Vector3::new(12.5, -3.25, 5.5);
    assert_eq!(
        w.corridor.progress_distance(&p, &w.goal),
        (w.goal - p).norm()
    );
}

#[test]
fn contains_at_the_bend_is_the_union_of_the_tubes_with_a_round_outer_join() {
    let c = World::generate(&bend(), 0).corridor;
    let inside = |x: f64, y: f64| c.contains(&Vector3::new(x, y, 6.0));
    // Inner corner: within segment 1's tube though 9 m from segment 0 (x = 33 is 7 m
    // west of segment 1).
    assert!(inside(33.0, 9.0));
    // Beyond both tubes (10 m from each).
    assert!(!inside(30.0, 10.0));
    // Outer corner: 5 m from the vertex is inside ...
    assert!(inside(43.0, -4.0));
    // ... 6 m from both lines but 8.49 m from the vertex is not (a mitre join would
    // take it in) ...
    assert!(!inside(46.0, -6.0));
    // ... and 7.9 m from the vertex along the diagonal is.
    let d = 7.9 / 2f64.sqrt();
    assert!(inside(40.0 + d, -d));
    // Vertically against the segment's interpolated altitude: 20 m up segment 1 the
    // axis is at 8 m, the tube 5..11 m.
    assert!(c.contains(&Vector3::new(40.0, 20.0, 10.9)));
    assert!(!c.contains(&Vector3::new(40.0, 20.0, 11.1)));
    assert!(!c.contains(&Vector3::new(40.0, 20.0, 4.9)));
}

#[test]
fn bends_over_90_degrees_and_degenerate_segments_are_rejected_naming_the_key() {
    let err = |extra: &str| {
        overlay("open-5", extra)
            .expect_err("must be rejected")
            .to_string()
    };
    // 91°: from east to (−tan 1°, 1) north-west-ish.
    let x = 40.0 - 40.0 * 1f64.to_radians().tan();
    let e = err(&format!(
        "[goal]\nposition_enu_m = [{x}, 40.0, 6.0]\n[corridor]\nwaypoints_enu_m = [[40.0, 0.0, 6.0]]\n"
    ));
    assert!(
        e.contains("corridor.waypoints_enu_m[0]") && e.contains("91.0°") && e.contains("90°"),
        "{e}"
    );
    // The corridor turns back (180°) at the second waypoint: named by its index.
    let e = err("[goal]\nposition_enu_m = [80.0, 40.0, 6.0]\n[corridor]\nwaypoints_enu_m = [[40.0, 0.0, 6.0], [40.0, 40.0, 6.0], [40.0, 10.0, 6.0]]\n");
    assert!(
        e.contains("corridor.waypoints_enu_m[1]") && e.contains("bends by 180.0°"),
        "{e}"
    );
    // A segment shorter than the half-width (8 m): 5 m.
    let e = err("[corridor]\nwaypoints_enu_m = [[5.0, 0.0, 6.0]]\n");
    assert!(
        e.contains("corridor.waypoints_enu_m[0]") && e.contains("5.000 m"),
        "{e}"
    );
    // The last segment (to the goal) too short.
    let e = err("[corridor]\nwaypoints_enu_m = [[78.0, 0.0, 6.0]]\n");
    assert!(e.contains("goal.position_enu_m"), "{e}");
    // A waypoint above the ceiling.
    let e = err("[corridor]\nwaypoints_enu_m = [[40.0, 0.0, 60.0]]\n");
    assert!(e.contains("corridor.waypoints_enu_m[0].z"), "{e}");
    // Exactly 90° is allowed (the bend() scenario), and so are the shipped files.
    bend();
    load("bent-5");
    load("bent-20");
    // The corridor guard holds on bends too.
    overlay(
        "open-5",
        "[goal]\nposition_enu_m = [40.0, 40.0, 10.0]\n[corridor]\nwaypoints_enu_m = [[40.0, 0.0, 6.0]]\nguard_margin_m = 1.0\n",
    )
    .expect("a guard on a bent corridor");
    let e = err("[corridor]\nguard_margin_m = 2.5\nhalf_height_m = 2.0\n");
    assert!(
        e.contains("corridor.guard_margin_m") && e.contains("[0, 2)"),
        "{e}"
    );
}

/// Points on an obstacle's outline (and its centre), to test where it lies.
fn outline(o: &Obstacle) -> Vec<Vector2<f64>> {
    let mut pts = Vec::new();
    match *o {
        Obstacle::Cylinder { center, radius } => {
            pts.push(center);
            for k in 0..64 {
                let a = std::f64::consts::TAU * k as f64 / 64.0;
                pts.push(center + Vector2::new(a.cos(), a.sin()) * radius);
            }
        }
        Obstacle::Box { center, half } => {
            pts.push(center);
            for k in 0..16 {
                let s = -1.0 + 2.0 * k as f64 / 16.0;
                for (x, y) in [(s, -1.0), (1.0, s), (-s, 1.0), (-1.0, -s)] {
                    pts.push(center + Vector2::new(x * half.x, y * half.y));
                }
            }
        }
    }
    pts
}

#[test]
fn band_obstacles_stand_outside_the_corridor_at_the_inside_density() {
    for name in ["corridor-true-5", "corridor-true-20", "bent-20"] {
        let s = load(name);
        let g = s.config.obstacles.generate.clone().expect("generate");
        let plain = Scenario::from_config(
            {
                let mut c = s.config.clone();
                if let Some(g) = c.obstacles.generate.as_mut() {
                    g.outside_band_m = 0.0;
                }
                c
            },
            &s.source,
        )
        .expect("without band");
        let (w, band) = (s.config.corridor.half_width_m, g.outside_band_m);
        // Nominal areas between the clear zones (the generator's areas).
        // Each field stops at the first obstacle past its target, so its density is at
        // most target + largest obstacle / area (the largest: a box of half extent 1.6,
        // 10.24 m², or a cylinder of radius 1.8, 10.18 m²); it falls short only when
        // the packing runs out of tries, by less than 0.02 (as world_gen checks inside).
        let along = World::generate(&s, 0).corridor.length_m - 2.0 * g.clear_zone_m;
        let (area_in, area_band) = (along * 2.0 * w, along * 2.0 * band);
        let a_max = 4.0 * g.box_half_extent_m[1].powi(2);
        let (mut sum_in, mut sum_band) = (0.0, 0.0);
        let seeds = 30;
        for seed in 0..seeds {
            let world = World::generate(&s, seed);
            let without = World::generate(&plain, seed);
            // The inside field is the same with or without the band.
            let n_in = world.obstacles.len() - world.band_obstacles;
            assert_eq!(
                world.obstacles[..n_in],
                without.obstacles[..],
                "{name} {seed}"
            );
            assert_eq!(world.density, without.density);
            assert!(world.band_obstacles > 0, "{name} {seed}");
            for (d, area) in [(world.density, area_in), (world.band_density, area_band)] {
                assert!(
                    d >= g.density - 0.02 && d <= g.density + a_max / area + 1e-12,
                    "{name} seed {seed}: density {d} outside [{}, {}]",
                    g.density - 0.02,
                    g.density + a_max / area
                );
            }
            sum_in += world.density;
            sum_band += world.band_density;
            let c = &world.corridor;
            for o in &world.obstacles[n_in..] {
                for p in outline(o) {
                    let f = c.locate(&Vector3::new(p.x, p.y, 6.0));
                    assert!(
                        f.lateral_m.abs() > w && f.lateral_m.abs() <= w + band + 1e-9,
                        "{name} seed {seed}: band obstacle {o:?} has a point {p} at lateral {}",
                        f.lateral_m
                    );
                    assert!(
                        f.along_m >= g.clear_zone_m - 1e-9
                            && f.along_m <= c.length_m - g.clear_zone_m + 1e-9,
                        "{name} seed {seed}: band obstacle {o:?} in a clear zone"
                    );
                }
            }
            // The minimum gap holds between every pair (band ones included): no outline
            // point of one is within the gap of the other.
            for (i, a) in world.obstacles.iter().enumerate() {
                for b in &world.obstacles[i + 1..] {
                    let near = outline(a)
                        .iter()
                        .map(|p| b.distance(*p))
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        near >= g.min_gap_m - 1e-9,
                        "{name} seed {seed}: {a:?} {b:?} {near}"
                    );
                }
            }
        }
        // Means over the seeds agree to within the one-obstacle overshoot (a shortfall
        // is rare: at most a few seeds of 30, so it moves a mean by well under 0.002).
        let (m_in, m_band) = (sum_in / seeds as f64, sum_band / seeds as f64);
        assert!(
            (m_in - m_band).abs() <= a_max / area_band,
            "{name}: inside {m_in} vs band {m_band}"
        );
    }
}

#[test]
fn start_lattice_and_goal_stay_clear_of_band_obstacles() {
    for name in [
        "corridor-true-5",
        "corridor-true-20",
        "corridor-true-50",
        "bent-5",
        "bent-20",
    ] {
        let s = load(name);
        let r_body = s.airframe.collision_radius_m();
        for seed in 0..20 {
            let w = World::generate(&s, seed);
            for o in &w.obstacles {
                for p in &w.starts {
                    let d = o.distance(Vector2::new(p.x, p.y));
                    assert!(
                        d > r_body + 2.0,
                        "{name} {seed}: {o:?} {d} m from start {p}"
                    );
                }
                let d = o.distance(Vector2::new(w.goal.x, w.goal.y));
                assert!(
                    d > w.goal_radius_m,
                    "{name} {seed}: {o:?} {d} m from the goal"
                );
            }
        }
    }
}

#[test]
fn bent_corridors_always_leave_a_free_path_inside() {
    for name in ["bent-5", "bent-20"] {
        let s = load(name);
        let gap = s.config.obstacles.generate.as_ref().expect("gen").min_gap_m;
        for seed in 0..20 {
            let w = World::generate(&s, seed);
            let clearance = gap / 2.0 - 0.2;
            assert!(
                w.free_path_exists(clearance, 0.25),
                "{name} seed {seed}: no free path of clearance {clearance}"
            );
            // The check can fail: a disc as wide as the corridor does not pass.
            assert!(!w.free_path_exists(s.config.corridor.half_width_m * 2.0, 0.5));
        }
    }
    // A wall across the second segment of the bend (x 30..50 at y = 20) blocks it.
    let s = overlay(
        "open-5",
        "[goal]\nposition_enu_m = [40.0, 40.0, 6.0]\n[corridor]\nwaypoints_enu_m = [[40.0, 0.0, 6.0]]\n[[obstacles.fixed]]\nkind = \"box\"\ncenter_m = [40.0, 20.0]\nhalf_extents_m = [10.0, 0.5]\n",
    )
    .expect("blocked bend");
    let w = World::generate(&s, 0);
    assert!(!w.free_path_exists(0.3, 0.25));
    // A gap of 2 m at the right-hand wall lets a 0.3 m disc through.
    let s = overlay(
        "open-5",
        "[goal]\nposition_enu_m = [40.0, 40.0, 6.0]\n[corridor]\nwaypoints_enu_m = [[40.0, 0.0, 6.0]]\n[[obstacles.fixed]]\nkind = \"box\"\ncenter_m = [38.0, 20.0]\nhalf_extents_m = [8.0, 0.5]\n",
    )
    .expect("open bend");
    assert!(World::generate(&s, 0).free_path_exists(0.3, 0.25));
}

#[test]
fn a_drone_leaving_and_coming_back_logs_exit_then_reentry() {
    let s = load("open-5");
    let mut env = Env::new(&s, 1);
    let n = s.config.agents;
    let start = env.world().starts[0];
    let at = |y: f64, z: f64| {
        Some(QuadState::hover(
            Vector3::new(start.x, y, z),
            0.0,
            &s.airframe,
        ))
    };
    // Drone 0 per tick 1..=12: in, in, out sideways (9 m > half-width 8) ×3, in ×2,
    // out above (z 9.5 > 6 + 3) ×2, in ×3. The others keep their start states.
    let script = [
        at(7.0, 6.0),
        at(7.0, 6.0),
        at(9.0, 6.0),
        at(9.5, 6.0),
        at(9.0, 6.0),
        at(7.0, 6.0),
        at(5.0, 6.0),
        at(5.0, 9.5),
        at(5.0, 9.5),
        at(5.0, 8.5),
        at(5.0, 8.5),
        at(5.0, 6.0),
    ];
    for st in script {
        let mut obs = vec![None; n];
        obs[0] = st;
        env.step_observed(&obs);
    }
    let corridor: Vec<(u64, EventKind)> = env
        .events()
        .iter()
        .filter(|e| matches!(e.kind, EventKind::CorridorExit | EventKind::CorridorReentry))
        .map(|e| {
            assert_eq!(e.agent, 0);
            (e.tick, e.kind)
        })
        .collect();
    assert_eq!(
        corridor,
        [
            (3, EventKind::CorridorExit),
            (6, EventKind::CorridorReentry),
            (8, EventKind::CorridorExit),
            (10, EventKind::CorridorReentry),
        ]
    );
    assert_eq!(EventKind::CorridorReentry.name(), "corridor_reentry");
    let m = env.metrics();
    // 2 exits over 5 agents; inside 4·12 + 7 of 60 agent-steps.
    assert_eq!(m.corridor_exits_per_agent, 0.4);
    assert_eq!(m.corridor_conformance, 55.0 / 60.0);
}

#[test]
fn v3_self_slice_near_a_bend_holds_the_nearest_and_next_segment() {
    let s = bend();
    let mut env = Env::new(&s, 2);
    let n = s.config.agents;
    // 36 m along segment 0, 2 m right of it, 0.5 m above; nose north (yaw 90°): the
    // vertex (40, 0) is 4.47 m away, so segment 0 (2 m) is nearest.
    let mut st = vec![None; n];
    st[0] = Some(QuadState::hover(
        Vector3::new(36.0, -2.0, 6.5),
        std::f64::consts::FRAC_PI_2,
        &s.airframe,
    ));
    env.reset_observed(&st);
    let o = &env.observations()[0];
    assert_eq!(o.corridor_segments_left, 1);
    let v3 = ObsLayout::of(&s);
    assert_eq!(v3.version, 3);
    let mut v = vec![0.0f32; v3.len()];
    v3.write(o, &mut v);
    // Hand values in H (forward = north, left = west):
    // lateral −2 / 8 along segment 0's left (north) = 0.25 south = (f −0.25, l 0);
    // vertical 0.5 / 3; segment 0 east = right (0, −1); next segment north = (1, 0).
    let want = [-0.25, 0.0, 0.5 / 3.0, 0.0, -1.0, 1.0, 0.0];
    for (k, w) in want.iter().enumerate() {
        assert!(
            (f64::from(v[5 + k]) - w).abs() < 1e-6,
            "entry {}: {:?}",
            5 + k,
            &v[..12]
        );
    }
    // Version 2 of the same observation: the first ten entries, then the neighbours.
    let v2l = v3.with_version(2).expect("v2");
    let mut v2 = vec![0.0f32; v2l.len()];
    v2l.write(o, &mut v2);
    assert_eq!(v2.len() + 2, v.len());
    assert_eq!(v2[..10], v[..10]);
    assert_eq!(v2[10..], v[12..]);
    // Past the bisector, on segment 1 (the last), the next direction is its own.
    st[0] = Some(QuadState::hover(
        Vector3::new(38.0, 5.0, 6.0),
        std::f64::consts::FRAC_PI_2,
        &s.airframe,
    ));
    env.reset_observed(&st);
    let o = &env.observations()[0];
    v3.write(o, &mut v);
    assert_eq!(o.corridor_segments_left, 0);
    // Segment 1 north = forward; lateral +2 m (west = left) / 8; axis 6.5 m → −0.5 / 3.
    let want = [0.0, 0.25, -0.5 / 3.0, 1.0, 0.0, 1.0, 0.0];
    for (k, w) in want.iter().enumerate() {
        assert!(
            (f64::from(v[5 + k]) - w).abs() < 1e-6,
            "entry {}: {:?}",
            5 + k,
            &v[..12]
        );
    }
}

/// Episode `k` of `s` (root seed 7) flown by Vásárhelyi, to the end.
fn vasarhelyi_episode(s: &Scenario, k: u64) -> flock::metrics::EpisodeMetrics {
    let mut env = Env::new(s, flock::rng::episode_seed(7, k));
    let mut c = controllers::by_name("vasarhelyi", s).expect("controller");
    let mut a = vec![Action::default(); s.config.agents];
    while !env.done() {
        c.act(env.observations(), &mut a);
        env.step(&a);
    }
    env.metrics()
}

/// The baselines follow the bends: every drone of bent-5 arrives, nearly always
/// inside the corridor (the shipped scenario, obstacles inside and outside).
#[test]
fn vasarhelyi_flies_a_bent_corridor() {
    let m = vasarhelyi_episode(&load("bent-5"), 0);
    assert_eq!(m.success_rate, 1.0, "{m:?}");
    assert!(m.corridor_conformance > 0.95, "{m:?}");
}

/// With the corridor guard on bends (bent-5 plus `guard_margin_m = 1`), Vásárhelyi's
/// drones never leave the corridor, and every one still arrives: the guard bounds
/// the distance to the nearest segment, radially around the outside of the bend,
/// and leaves the motion round it free.
#[test]
fn the_guard_holds_vasarhelyi_inside_a_bent_corridor_and_every_drone_arrives() {
    let s = overlay("bent-5", "[corridor]\nguard_margin_m = 1.0\n").expect("bent-5 + guard");
    for k in 0..3 {
        let m = vasarhelyi_episode(&s, k);
        assert_eq!(m.success_rate, 1.0, "episode {k}: {m:?}");
        assert_eq!(m.corridor_conformance, 1.0, "episode {k}: {m:?}");
    }
}

/// Agents get the corridor from the mission message's scenario text
/// (`Scenario::to_toml` → `Scenario::parse_with_airframe`): waypoints and the band
/// travel; a straight scenario's text has neither key (their defaults are skipped).
#[test]
fn waypoints_and_band_travel_in_the_mission_text() {
    let s = load("bent-5");
    let (text, af) = s.to_toml();
    let back = Scenario::parse_with_airframe(&text, &af, Path::new("<mission>")).expect("parses");
    assert_eq!(back.config, s.config);
    assert_eq!(back.config.corridor.waypoints_enu_m.len(), 2);
    assert_eq!(World::generate(&back, 4), World::generate(&s, 4));
    let (t, _) = load("obstacles-5").to_toml();
    assert!(
        !t.contains("waypoints_enu_m") && !t.contains("outside_band_m"),
        "{t}"
    );
}
