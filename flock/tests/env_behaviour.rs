//! The environment against independent truth: sensing equals brute force,
//! scripted flights produce the events they must, and the same seed gives the same
//! trajectory bit for bit.

use std::path::Path;

use flock::controllers::{self, Action};
use flock::env::{Env, Status};
use flock::metrics::EventKind;
use flock::scenario::Scenario;
use nalgebra::{Vector2, Vector3};

fn load(name: &str) -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/scenarios/{name}.toml")),
    )
    .expect("scenario")
}

fn with_text(name: &str, edit: impl Fn(String) -> String) -> Scenario {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/scenarios/{name}.toml"));
    let text = edit(std::fs::read_to_string(&path).expect("read"));
    Scenario::parse(&text, &path).expect("parse")
}

fn digest(env: &Env) -> Vec<u64> {
    env.states()
        .iter()
        .flat_map(|s| {
            let q = s.attitude.quaternion();
            [
                s.position_enu.x,
                s.position_enu.y,
                s.position_enu.z,
                s.velocity_enu.x,
                s.velocity_enu.y,
                s.velocity_enu.z,
                q.w,
                q.i,
                q.j,
                q.k,
            ]
        })
        .map(f64::to_bits)
        .collect()
}

fn fly(s: &Scenario, seed: u64, controller: &str, ticks: u64) -> (Vec<Vec<u64>>, Env) {
    let mut env = Env::new(s, seed);
    let mut c = controllers::by_name(controller, s).expect("controller");
    let mut a = vec![Action::default(); s.config.agents];
    let mut trace = Vec::new();
    for _ in 0..ticks {
        if env.done() {
            break;
        }
        c.act(env.observations(), &mut a);
        env.step(&a);
        trace.push(digest(&env));
    }
    (trace, env)
}

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let s = load("obstacles-20");
    let (a, ea) = fly(&s, 5, "reynolds", 400);
    let (b, eb) = fly(&s, 5, "reynolds", 400);
    assert_eq!(a, b);
    assert_eq!(ea.events(), eb.events());
    assert_eq!(ea.metrics(), eb.metrics());
    let (c, _) = fly(&s, 6, "reynolds", 400);
    assert_ne!(a, c, "another seed must give another episode");
}

#[test]
fn neighbours_are_the_k_nearest_within_range_by_brute_force() {
    let s = load("open-50");
    let (_, env) = fly(&s, 1, "vasarhelyi", 150);
    let se = &s.config.sensing;
    let states = env.states();
    let mut checked = 0;
    for o in env.observations() {
        if !o.active {
            continue;
        }
        let p = states[o.id].position_enu;
        let mut want: Vec<(f64, usize)> = (0..states.len())
            .filter(|&j| j != o.id && env.status()[j] == Status::Flying)
            .map(|j| ((states[j].position_enu - p).norm(), j))
            .filter(|(d, _)| *d <= se.d_com_m)
            .collect();
        want.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        want.truncate(se.max_neighbours);
        let got: Vec<usize> = o.neighbours.iter().map(|n| n.id).collect();
        assert_eq!(
            got,
            want.iter().map(|w| w.1).collect::<Vec<_>>(),
            "drone {}",
            o.id
        );
        for n in &o.neighbours {
            let rel = states[n.id].position_enu - p;
            assert!((n.rel_position_enu - rel).norm() < 1e-12);
            assert!(
                (n.rel_velocity_enu - (states[n.id].velocity_enu - states[o.id].velocity_enu))
                    .norm()
                    < 1e-12
            );
        }
        checked += 1;
    }
    assert!(checked > 40);
}

#[test]
fn rays_equal_brute_force_intersection_over_all_obstacles() {
    let s = load("obstacles-20");
    let (_, env) = fly(&s, 2, "reynolds", 300);
    let se = &s.config.sensing;
    let fov = se.theta_scan_deg.to_radians();
    let mut hits = 0;
    for o in env.observations().iter().filter(|o| o.active) {
        let p = env.states()[o.id].position_enu;
        let p2 = Vector2::new(p.x, p.y);
        assert_eq!(o.rays_m.len(), se.rays);
        for (k, &got) in o.rays_m.iter().enumerate() {
            let a = flock::obs::ray_angle(o.yaw_rad, fov, se.rays, k);
            let dir = Vector2::new(a.cos(), a.sin());
            // Independent brute force: march along the ray in 1 mm steps over every obstacle.
            let mut want = se.d_scan_m;
            let mut t = 0.0;
            while t < se.d_scan_m {
                let q = p2 + dir * t;
                if env.world().obstacles.iter().any(|ob| ob.distance(q) <= 0.0) {
                    want = t;
                    break;
                }
                t += 0.001;
            }
            assert!(
                (got - want).abs() < 0.002,
                "drone {} ray {k}: {got} vs {want}",
                o.id
            );
            if got < se.d_scan_m {
                hits += 1;
            }
        }
    }
    assert!(hits > 0, "the test must see some obstacles");
}

#[test]
fn packet_loss_drops_about_the_configured_share() {
    let s = with_text("open-50", |t| {
        t.replace("packet_loss = 0.0", "packet_loss = 0.5")
            .replace("max_neighbours = 6", "max_neighbours = 64")
    });
    let full = with_text("open-50", |t| {
        t.replace("max_neighbours = 6", "max_neighbours = 64")
    });
    let count = |s: &Scenario| -> usize {
        let env = Env::new(s, 9);
        env.observations().iter().map(|o| o.neighbours.len()).sum()
    };
    let (lossy, all) = (count(&s), count(&full));
    let share = lossy as f64 / all as f64;
    assert!(
        all > 500 && (share - 0.5).abs() < 0.06,
        "{lossy}/{all} = {share}"
    );
}

#[test]
fn delayed_messages_carry_old_positions() {
    let d = 5;
    let s = with_text("open-5", |t| {
        t.replace("delay_ticks = 0", &format!("delay_ticks = {d}"))
    });
    let mut env = Env::new(&s, 3);
    let mut history = Vec::new();
    let a = vec![
        Action {
            velocity_enu: Vector3::new(2.0, 0.0, 0.0)
        };
        5
    ];
    for _ in 0..20 {
        history.push(
            env.states()
                .iter()
                .map(|x| x.position_enu)
                .collect::<Vec<_>>(),
        );
        env.step(&a);
    }
    history.push(env.states().iter().map(|x| x.position_enu).collect());
    let now = history.len() - 1;
    let o = &env.observations()[0];
    assert!(!o.neighbours.is_empty());
    for n in &o.neighbours {
        let expected = history[now - d][n.id] - history[now][0];
        assert!(
            (n.rel_position_enu - expected).norm() < 1e-12,
            "{:?} vs {:?}",
            n.rel_position_enu,
            expected
        );
    }
}

/// One drone in an otherwise empty world, flown by scripted setpoints.
fn single(edit: impl Fn(String) -> String) -> Scenario {
    with_text("open-5", |t| edit(t.replace("agents = 5", "agents = 1")))
}

#[test]
fn flying_into_an_obstacle_is_a_collision() {
    let s = single(|t| {
        t.replace("[sensing]", "[[obstacles.fixed]]\nkind = \"cylinder\"\ncenter_m = [10.0, 0.0]\nradius_m = 1.0\n\n[sensing]")
    });
    let mut env = Env::new(&s, 0);
    let p0 = env.states()[0].position_enu;
    // Aim straight at the cylinder centre.
    let dir = (Vector3::new(10.0, 0.0, p0.z) - p0).normalize();
    let a = [Action {
        velocity_enu: dir * 2.0,
    }];
    while !env.done() {
        env.step(&a);
    }
    let ev: Vec<_> = env
        .events()
        .iter()
        .filter(|e| e.kind.is_collision())
        .collect();
    assert_eq!(ev.len(), 1, "{:?}", env.events());
    assert_eq!(ev[0].kind, EventKind::CollisionObstacle);
    // It hit at the surface plus the body radius, within one control step of travel.
    let hit = Vector2::new(ev[0].position_enu[0], ev[0].position_enu[1]);
    let d = (hit - Vector2::new(10.0, 0.0)).norm() - 1.0;
    assert!(
        d < s.airframe.collision_radius_m() && d > s.airframe.collision_radius_m() - 0.1,
        "{d}"
    );
    assert_eq!(env.metrics().collision_rate, 1.0);
    assert!(matches!(env.status()[0], Status::Crashed(_)));
}

#[test]
fn flying_to_the_goal_is_an_arrival_with_straight_path() {
    let s = single(|t| t);
    let mut env = Env::new(&s, 0);
    while !env.done() {
        let o = &env.observations()[0];
        let a = [Action {
            velocity_enu: o.goal_direction_enu * 3.0,
        }];
        env.step(&a);
    }
    let m = env.metrics();
    assert_eq!(m.success_rate, 1.0);
    assert_eq!(m.collision_rate, 0.0);
    // ~76 m at up to 3 m/s: just over 25 s, plus the acceleration.
    let t = m.mean_time_to_goal_s.expect("arrived");
    assert!(t > 25.0 && t < 30.0, "{t}");
    assert!(m.path_efficiency.expect("arrived") > 0.99);
    assert_eq!(
        env.events().last().map(|e| e.kind),
        Some(EventKind::Arrival)
    );
}

#[test]
fn descending_into_the_ground_is_a_ground_collision() {
    let s = single(|t| t);
    let mut env = Env::new(&s, 0);
    let a = [Action {
        velocity_enu: Vector3::new(0.0, 0.0, -2.0),
    }];
    while !env.done() {
        env.step(&a);
    }
    assert_eq!(
        env.events()
            .iter()
            .find(|e| e.kind.is_collision())
            .map(|e| e.kind),
        Some(EventKind::CollisionGround)
    );
    // From 6 m at 2 m/s: about 3 s.
    assert!((env.time_s() - 2.9).abs() < 0.5, "{}", env.time_s());
}

#[test]
fn two_drones_flying_head_on_collide_with_each_other_after_losing_separation() {
    let s = with_text("open-5", |t| t.replace("agents = 5", "agents = 2"));
    let mut env = Env::new(&s, 0);
    let p = [env.states()[0].position_enu, env.states()[1].position_enu];
    let mid = (p[0] + p[1]) / 2.0;
    let a: Vec<Action> = p
        .iter()
        .map(|q| Action {
            velocity_enu: (mid - q).normalize() * 1.0,
        })
        .collect();
    while !env.done() {
        env.step(&a);
    }
    let kinds: Vec<EventKind> = env.events().iter().map(|e| e.kind).collect();
    assert!(
        kinds.contains(&EventKind::LossOfSeparation(1))
            && kinds.contains(&EventKind::LossOfSeparation(0)),
        "{kinds:?}"
    );
    assert!(
        kinds.contains(&EventKind::CollisionDrone(1))
            && kinds.contains(&EventKind::CollisionDrone(0)),
        "{kinds:?}"
    );
    let m = env.metrics();
    assert_eq!((m.collision_rate, m.deconfliction_rate), (1.0, 1.0));
    // Both collided with each other, neither with an obstacle.
    assert_eq!(
        (m.collision_drone_rate, m.collision_obstacle_rate),
        (1.0, 0.0)
    );
    assert!(m.min_separation_m.expect("had a neighbour") < 2.0 * s.airframe.collision_radius_m());
}

#[test]
fn velocity_commands_follow_enu() {
    // east = +x, north = +y, up = +z
    for (cmd, axis) in [
        (Vector3::new(1.0, 0.0, 0.0), 0),
        (Vector3::new(0.0, 1.0, 0.0), 1),
        (Vector3::new(0.0, 0.0, 1.0), 2),
    ] {
        let s = single(|t| t);
        let mut env = Env::new(&s, 0);
        let p0 = env.states()[0].position_enu;
        for _ in 0..100 {
            env.step(&[Action { velocity_enu: cmd }]);
        }
        let d = env.states()[0].position_enu - p0;
        assert!(d[axis] > 1.2 && d[axis] < 2.0, "axis {axis}: {d:?}");
        for k in 0..3 {
            if k != axis {
                // The yaw turn towards the new heading (up to 90°) couples a few cm into the other axes.
                assert!(d[k].abs() < 0.1, "axis {axis} leaks into {k}: {d:?}");
            }
        }
    }
}

#[test]
fn non_finite_actions_hover_and_speed_is_bounded() {
    let s = single(|t| t);
    let mut env = Env::new(&s, 0);
    let p0 = env.states()[0].position_enu;
    for _ in 0..50 {
        env.step(&[Action {
            velocity_enu: Vector3::new(f64::NAN, 1.0, f64::INFINITY),
        }]);
    }
    assert!((env.states()[0].position_enu - p0).norm() < 0.05);
    for _ in 0..200 {
        env.step(&[Action {
            velocity_enu: Vector3::new(100.0, 0.0, 0.0),
        }]);
    }
    let v = env.states()[0].velocity_enu.norm();
    assert!(
        v <= s.config.v_max_m_s * 1.1 && v > s.config.v_max_m_s * 0.9,
        "{v}"
    );
}

#[test]
fn observation_vector_has_the_documented_layout() {
    let s = load("obstacles-5");
    let env = Env::new(&s, 0);
    // Version 2 (what the shipped policies read); version 3 adds two self entries.
    assert_eq!(flock::obs::ObsLayout::of(&s).len(), 12 + 8 * 6 + 18 + 4);
    let layout = flock::obs::ObsLayout::of(&s).with_version(2).expect("v2");
    assert_eq!(layout.len(), 10 + 8 * 6 + 18 + 4);
    let mut v = vec![0.0f32; layout.len()];
    let o = &env.observations()[0];
    layout.write(o, &mut v);
    // self: heading east along the corridor axis (east): the axis is "forward".
    assert!(
        (v[8] - 1.0).abs() < 1e-6 && v[9].abs() < 1e-6,
        "{:?}",
        &v[..10]
    );
    // The goal is ahead (forward), beyond the clip distance.
    let g = layout.len() - 4;
    assert!(v[g] > 0.95, "goal forward {}", v[g]);
    assert_eq!(v[g + 3], 1.0, "goal beyond clip distance");
    // neighbour slot 0 has its mask set and a distance; slot K−1 of 4 neighbours is
    // empty (5 drones).
    assert_eq!(v[10 + 7], 1.0);
    assert!(v[10 + 6] > 0.0);
    assert!(v[10 + 8 * 5..10 + 8 * 6].iter().all(|x| *x == 0.0));
}

/// A world without dynamics ([`Env::step_observed`]) fed the states a physics episode
/// flew reproduces that episode's events, observations and metrics exactly: the
/// external-vehicle world server detects what the model detects.
#[test]
fn observed_states_reproduce_the_physics_episode() {
    let s = load("obstacles-5");
    let mut flown = Env::new(&s, 7);
    let mut observer = Env::new(&s, 7);
    let mut c = controllers::by_name("reynolds", &s).expect("controller");
    let mut a = vec![Action::default(); s.config.agents];
    while !flown.done() {
        c.act(flown.observations(), &mut a);
        flown.step(&a);
        let seen: Vec<_> = flown.states().iter().map(|x| Some(*x)).collect();
        observer.step_observed(&seen);
        assert_eq!(observer.tick(), flown.tick());
        assert_eq!(observer.status(), flown.status(), "tick {}", flown.tick());
        for (o, f) in observer.observations().iter().zip(flown.observations()) {
            assert_eq!(o.rays_m, f.rays_m);
        }
    }
    assert!(observer.done());
    assert_eq!(observer.events(), flown.events());
    let (m, f) = (observer.metrics(), flown.metrics());
    assert_eq!(format!("{m:?}"), format!("{f:?}"));
    assert!(f.success_rate > 0.0, "the episode flew somewhere: {f:?}");
}

/// A drone whose telemetry goes silent keeps its last observed state; one observed
/// inside a virtual obstacle has collided with it.
#[test]
fn observed_states_detect_a_virtual_obstacle_hit() {
    let s = load("obstacles-5");
    let mut env = Env::new(&s, 3);
    let o = env.world().obstacles[0];
    let (lo, hi) = o.aabb();
    let centre = (lo + hi) / 2.0;
    let mut seen: Vec<_> = env.states().iter().map(|x| Some(*x)).collect();
    let mut inside = env.states()[0];
    inside.position_enu = Vector3::new(centre.x, centre.y, inside.position_enu.z);
    seen[0] = Some(inside);
    seen[1] = None;
    let before = env.states()[1];
    env.step_observed(&seen);
    assert_eq!(env.status()[0], Status::Crashed(1));
    assert!(env
        .events()
        .iter()
        .any(|e| e.agent == 0 && e.kind == EventKind::CollisionObstacle));
    // One drone of the scenario's five hit an obstacle, none another drone.
    let m = env.metrics();
    let n = s.config.agents as f64;
    assert_eq!(
        (m.collision_obstacle_rate, m.collision_drone_rate),
        (1.0 / n, 0.0)
    );
    assert_eq!(m.collision_rate, 1.0 / n);
    assert_eq!(env.states()[1], before);
    assert_eq!(env.status()[1], Status::Flying);
}

/// The episode's minimum obstacle clearance is the brute-force minimum, over every tick
/// and every drone flying into it, of the distance to the nearest obstacle surface
/// (every obstacle, no grid) less the collision radius; a drone observed inside an
/// obstacle makes it negative.
#[test]
fn the_minimum_obstacle_clearance_is_the_brute_force_minimum() {
    let s = load("obstacles-5");
    let r = s.airframe.collision_radius_m();
    let mut env = Env::new(&s, 11);
    let mut c = controllers::by_name("reynolds", &s).expect("controller");
    let mut a = vec![Action::default(); s.config.agents];
    let mut truth = f64::INFINITY;
    while !env.done() {
        let flying: Vec<bool> = env.status().iter().map(|x| *x == Status::Flying).collect();
        c.act(env.observations(), &mut a);
        env.step(&a);
        for (i, st) in env.states().iter().enumerate() {
            if !flying[i] {
                continue;
            }
            let p = Vector2::new(st.position_enu.x, st.position_enu.y);
            for o in &env.world().obstacles {
                truth = truth.min(o.distance(p) - r);
            }
        }
    }
    let m = env.metrics();
    let got = m.min_obstacle_clearance_m.expect("obstacles were in range");
    assert!(truth.is_finite() && truth > 0.0, "{truth}");
    assert!(
        (got - truth).abs() < 1e-12,
        "metric {got}, brute force {truth}"
    );

    let mut env = Env::new(&s, 3);
    let (lo, hi) = env.world().obstacles[0].aabb();
    let centre = (lo + hi) / 2.0;
    let mut seen: Vec<_> = env.states().iter().map(|x| Some(*x)).collect();
    let mut inside = env.states()[0];
    inside.position_enu = Vector3::new(centre.x, centre.y, inside.position_enu.z);
    seen[0] = Some(inside);
    env.step_observed(&seen);
    let o = env.world().obstacles[0].distance(Vector2::new(centre.x, centre.y));
    assert!(o <= 0.0);
    assert_eq!(env.metrics().min_obstacle_clearance_m, Some(o - r));
}
