//! Realism against independent truth: the defaults reproduce the perfect world bit for
//! bit (digests recorded before `[realism]` existed), steady wind moves the hover
//! equilibrium as drag predicts, observation noise has the configured statistics and never
//! reaches the truth, airframe factors and range keys draw deterministically per episode,
//! and malformed `[realism]` tables are rejected naming the key.

use std::path::{Path, PathBuf};

use flock::airframe::{Airframe, GRAVITY_M_S2};
use flock::controllers::{self, Action};
use flock::dynamics::{self, QuadState};
use flock::env::Env;
use flock::realism::{IntParam, Param};
use flock::rng::splitmix64;
use flock::scenario::Scenario;
use flock::ConfigError;
use nalgebra::Vector3;

fn scenario_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/scenarios/{name}.toml"))
}

fn with_text(name: &str, edit: impl Fn(String) -> String) -> Scenario {
    let path = scenario_path(name);
    let text = edit(std::fs::read_to_string(&path).expect("read"));
    Scenario::parse(&text, &path).expect("parse")
}

/// One drone of open-5 with `realism` appended (TOML tables).
fn single(max_time_s: f64, realism: &str) -> Scenario {
    with_text("open-5", |t| {
        t.replace("agents = 5", "agents = 1")
            .replace("max_time_s = 90.0", &format!("max_time_s = {max_time_s}"))
            + realism
    })
}

/// A digest of every state, observation (velocity, rays, goal, corridor, neighbours) and
/// the final metrics of an episode flown by Vásárhelyi.
fn episode_digest(s: &Scenario, seed: u64, ticks: u64) -> u64 {
    let mut env = Env::new(s, seed);
    let mut c = controllers::by_name("vasarhelyi", s).expect("controller");
    let mut a = vec![Action::default(); s.config.agents];
    let mut h = 0u64;
    let mut mix = |x: f64| h = splitmix64(h ^ x.to_bits());
    for _ in 0..ticks {
        if env.done() {
            break;
        }
        c.act(env.observations(), &mut a);
        env.step(&a);
        for (st, o) in env.states().iter().zip(env.observations()) {
            let q = st.attitude.quaternion();
            for x in [
                st.position_enu.x,
                st.position_enu.y,
                st.position_enu.z,
                st.velocity_enu.x,
                st.velocity_enu.y,
                st.velocity_enu.z,
                q.w,
                q.i,
                q.j,
                q.k,
            ] {
                mix(x);
            }
            for x in o.velocity_enu.iter().chain(o.rays_m.iter()) {
                mix(*x);
            }
            mix(o.goal_distance_m);
            mix(o.corridor_lateral_m);
            for n in &o.neighbours {
                mix(n.id as f64);
                for x in n.rel_position_enu.iter().chain(n.rel_velocity_enu.iter()) {
                    mix(*x);
                }
            }
        }
    }
    let m = env.metrics();
    mix(m.success_rate);
    mix(m.min_separation_m.unwrap_or(-1.0));
    h
}

/// Every `[realism]` key written out at its "off" value.
const REALISM_ZERO: &str = "
[realism.wind]
steady_speed_m_s = 0.0
steady_toward_deg = 30.0
gust_std_m_s = 0.0
gust_vertical_std_m_s = 0
gust_time_constant_s = 3.0
gust_shared_fraction = 0.5

[realism.noise]
position_std_m = 0.0
position_bias_std_m = 0.0
velocity_std_m_s = 0.0
velocity_bias_std_m_s = 0.0
bias_time_constant_s = 10.0
neighbour_position_std_m = 0.0
neighbour_velocity_std_m_s = [0.0, 0.0]

[realism.scan]
range_std_m = 0.0
dropout = 0.0

[realism.airframe]
mass_spread = 0.0
thrust_spread = [0.0, 0.0]
drag_spread = 0.0
";

#[test]
fn defaults_reproduce_the_perfect_world_bit_for_bit() {
    // Digests of 400 ticks of obstacles-5 under Vásárhelyi, recorded at commit 866c664
    // (before `[realism]` existed) with this very digest function.
    const PLAIN: u64 = 0x8aca_4d56_5850_113e;
    const LOSSY: u64 = 0x2861_cf88_10b3_5f61;
    let lossy = |t: String| {
        t.replace("packet_loss = 0.0", "packet_loss = 0.2")
            .replace("delay_ticks = 0", "delay_ticks = 2")
    };
    let absent = with_text("obstacles-5", |t| t);
    assert_eq!(episode_digest(&absent, 11, 400), PLAIN);
    let zero = with_text("obstacles-5", |t| t + REALISM_ZERO);
    assert_eq!(
        zero.config.realism.wind.gust_shared_fraction,
        Param::Fixed(0.5)
    );
    assert_eq!(episode_digest(&zero, 11, 400), PLAIN);
    assert_eq!(
        episode_digest(&with_text("obstacles-5", lossy), 12, 400),
        LOSSY
    );
    // A degenerate range is its value: packet_loss = [0.2, 0.2] is 0.2, bit for bit.
    let ranged = with_text("obstacles-5", |t| {
        lossy(t)
            .replace("packet_loss = 0.2", "packet_loss = [0.2, 0.2]")
            .replace("delay_ticks = 2", "delay_ticks = [2, 2]")
            + REALISM_ZERO
    });
    assert_eq!(episode_digest(&ranged, 12, 400), LOSSY);
    // And the digest is sensitive: any realism at all changes the episode.
    let windy = with_text("obstacles-5", |t| {
        t + "\n[realism.wind]\nsteady_speed_m_s = 0.1\n"
    });
    assert_ne!(episode_digest(&windy, 11, 400), PLAIN);
}

#[test]
fn steady_wind_drifts_a_level_drone_toward_the_wind_speed_as_drag_predicts() {
    // Level, thrust = weight: m v̇ = −k_d (v − w) horizontally, so
    // v(t) = w (1 − e^(−k_d t / m)); vertical stays at rest. First-order integrator at
    // 2 ms: error O(dt·k_d/m) relative, < 1e-3 · |w|.
    for name in Airframe::PRESETS {
        let af = Airframe::preset(name).expect("preset");
        let (m, k) = (af.mass_kg(), af.config.linear_drag_n_s_per_m);
        let w = Vector3::new(3.0, -1.0, 0.0);
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 50.0), 0.0, &af);
        let hover = [af.hover_rotor_speed_rad_s(); 4];
        let dt = 0.002;
        for n in 1..=1500 {
            dynamics::step_in_wind(&af, &mut s, &hover, dt, &w);
            let t = n as f64 * dt;
            let want = w * (1.0 - (-k * t / m).exp());
            assert!(
                (s.velocity_enu - want).norm() < 1e-3 * w.norm(),
                "{name} t={t}: {} vs {want}",
                s.velocity_enu
            );
        }
        assert!(
            s.velocity_enu.z.abs() < 1e-9,
            "{name}: {}",
            s.velocity_enu.z
        );
    }
}

/// Mean velocity and tilt (rad) of a lone drone commanded to hover for `t_s` seconds in
/// a steady east wind of `w` m/s, averaged over the last 2 s.
fn hover_in_wind(w: f64, t_s: f64) -> (Vector3<f64>, f64) {
    let s = single(
        t_s + 1.0,
        &format!("\n[realism.wind]\nsteady_speed_m_s = {w}\nsteady_toward_deg = 0.0\n"),
    );
    let mut env = Env::new(&s, 1);
    let ticks = (t_s * 50.0) as usize;
    let (mut v, mut tilt, mut n) = (Vector3::zeros(), 0.0, 0.0);
    for k in 0..ticks {
        env.step(&[Action::default()]);
        if k >= ticks - 100 {
            let st = &env.states()[0];
            v += st.velocity_enu;
            tilt += st.body_z_enu().z.acos();
            n += 1.0;
        }
    }
    assert_eq!(env.flying(), 1);
    (v / n, tilt / n)
}

#[test]
fn steady_wind_moves_the_hover_equilibrium_as_drag_predicts() {
    // sih-quadx: k_d/m = 1/s, k_p = 3/s, integral limit 2 m/s². Hovering (v_sp = 0) in a
    // steady wind w along x, the equilibrium balances drag k_d (w − v)/m with the
    // controller's horizontal acceleration −k_p v + I:
    // * w = 1.5 m/s: the integrator (|I| = 1.5 < 2) removes all drift, v = 0, and the
    //   thrust tilts by atan(k_d w / (m g)) = atan(1.5 / 9.80665) = 8.697°. The slow PI
    //   pole is 0.077/s: after 100 s the residue is e^(−7.7) ≈ 5e-4 of ~0.4 m/s.
    // * w = 4 m/s: the integrator saturates at −2, so −3v − 2 + (4 − v) = 0, v = 0.5 m/s
    //   downwind, and the tilt is atan((4 − 0.5) / 9.80665) = 19.64°.
    let (v, tilt) = hover_in_wind(1.5, 100.0);
    assert!(v.norm() < 0.005, "{v}");
    let want = (1.5f64 / GRAVITY_M_S2).atan();
    assert!(
        (tilt - want).abs() < 0.1f64.to_radians(),
        "{} vs {}",
        tilt.to_degrees(),
        want.to_degrees()
    );
    let (v, tilt) = hover_in_wind(4.0, 20.0);
    assert!(
        (v.x - 0.5).abs() < 0.005 && v.y.abs() < 0.005 && v.z.abs() < 0.005,
        "{v}"
    );
    let want = (3.5f64 / GRAVITY_M_S2).atan();
    assert!(
        (tilt - want).abs() < 0.1f64.to_radians(),
        "{} vs {}",
        tilt.to_degrees(),
        want.to_degrees()
    );
}

#[test]
fn position_and_scan_noise_never_reach_the_truth() {
    // The cascade flies on the velocity estimate, so with *position* and scan noise only
    // the true trajectory, the events (an obstacle collision included) and the metrics
    // are those of the noise-free episode bit for bit, while what the drone observes
    // differs. Scripted actions (constant velocity toward a cylinder) keep the actions
    // independent of the observations.
    let obstacle = "[[obstacles.fixed]]\nkind = \"cylinder\"\ncenter_m = [10.0, 0.0]\nradius_m = 1.0\n\n[sensing]";
    let clean = with_text("open-5", |t| t.replace("[sensing]", obstacle));
    let noisy = with_text("open-5", |t| {
        t.replace("[sensing]", obstacle)
            + "\n[realism.noise]\nposition_std_m = 0.5\nposition_bias_std_m = 1.0\nneighbour_position_std_m = 0.3\n[realism.scan]\nrange_std_m = 0.5\ndropout = 0.3\n"
    });
    let (mut a, mut b) = (Env::new(&clean, 4), Env::new(&noisy, 4));
    let p0 = a.states()[0].position_enu;
    let mut act = vec![Action::default(); 5];
    act[0].velocity_enu = (Vector3::new(10.0, 0.0, p0.z) - p0).normalize() * 2.0;
    let mut differ = 0;
    while !a.done() {
        a.step(&act);
        b.step(&act);
        for (x, y) in a.states().iter().zip(b.states()) {
            assert_eq!(x, y);
        }
        if a.observations() != b.observations() {
            differ += 1;
        }
    }
    assert!(b.done());
    assert_eq!(a.events(), b.events());
    assert_eq!(a.metrics(), b.metrics());
    assert!(
        a.events().iter().any(|e| e.kind.is_collision()),
        "{:?}",
        a.events()
    );
    assert!(
        differ > 100,
        "observations must differ ({differ} ticks did)"
    );
    let r: Vec<f64> = (0..a.rewards().len())
        .map(|i| a.rewards()[i].total)
        .collect();
    let q: Vec<f64> = (0..b.rewards().len())
        .map(|i| b.rewards()[i].total)
        .collect();
    assert_eq!(r, q, "the reward is computed on truth");
}

#[test]
fn observed_own_velocity_and_neighbours_carry_the_configured_noise() {
    // White velocity noise σ = 0.08 m/s (no bias) and neighbour noise σ_p = 0.2 m,
    // σ_v = 0.1 m/s: observation − truth over 5 drones × 1000 ticks × 3 axes (N = 15,000
    // independent samples) has a sample std within 1/√(2N) = 0.6 % of σ (1σ): 3 % is 5σ.
    // Neighbour samples number ≥ 15,000 too (4 neighbours each).
    let s = with_text("open-5", |t| {
        t + "\n[realism.noise]\nvelocity_std_m_s = 0.08\nneighbour_position_std_m = 0.2\nneighbour_velocity_std_m_s = 0.1\n"
    });
    let mut env = Env::new(&s, 3);
    let act = vec![Action::default(); 5];
    let (mut dv, mut dp, mut dw) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..1000 {
        env.step(&act);
        let st = env.states();
        for o in env.observations().iter().filter(|o| o.active) {
            dv.extend((o.velocity_enu - st[o.id].velocity_enu).iter());
            for n in &o.neighbours {
                let p = n.rel_position_enu - (st[n.id].position_enu - st[o.id].position_enu);
                let w = n.rel_velocity_enu - (st[n.id].velocity_enu - st[o.id].velocity_enu);
                dp.extend(p.iter());
                dw.extend(w.iter());
                assert!((n.distance_m - n.rel_position_enu.norm()).abs() < 1e-12);
            }
        }
    }
    assert_eq!(env.flying(), 5);
    let std = |x: &[f64]| (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
    assert!(dp.len() >= 15_000, "{}", dp.len());
    assert!(
        (std(&dv) - 0.08).abs() < 0.03 * 0.08,
        "velocity {}",
        std(&dv)
    );
    assert!(
        (std(&dp) - 0.2).abs() < 0.03 * 0.2,
        "neighbour position {}",
        std(&dp)
    );
    assert!(
        (std(&dw) - 0.1).abs() < 0.03 * 0.1,
        "neighbour velocity {}",
        std(&dw)
    );
    // The noisy velocity estimate is what the controller flies on: the true trajectory
    // moves, deterministically per seed.
    let clean = with_text("open-5", |t| t);
    let fly = |s: &Scenario| {
        let mut e = Env::new(s, 3);
        for _ in 0..100 {
            e.step(&act);
        }
        e.states().to_vec()
    };
    assert_ne!(fly(&s), fly(&clean));
    assert_eq!(fly(&s), fly(&s));
}

#[test]
fn airframe_variation_perturbs_the_plant_within_the_spread_deterministically() {
    let s = with_text("open-5", |t| {
        t + "\n[realism.airframe]\nmass_spread = 0.05\nthrust_spread = 0.03\ndrag_spread = [0.0, 0.1]\n"
    });
    let nominal = &s.airframe;
    let (a, b, c) = (Env::new(&s, 21), Env::new(&s, 21), Env::new(&s, 22));
    for i in 0..5 {
        let f = a.realism().airframe_factors()[i];
        assert_eq!(f, b.realism().airframe_factors()[i]);
        assert_ne!(f, c.realism().airframe_factors()[i]);
        assert!((0.95..=1.05).contains(&f.mass) && (0.97..=1.03).contains(&f.thrust));
        assert!((0.9..=1.1).contains(&f.drag));
        let p = a.realism().plant(i).expect("a perturbed plant");
        assert_eq!(p.mass_kg(), nominal.mass_kg() * f.mass);
        assert_eq!(
            p.config.thrust_coeff,
            nominal.config.thrust_coeff * f.thrust
        );
        assert_eq!(
            p.config.linear_drag_n_s_per_m,
            nominal.config.linear_drag_n_s_per_m * f.drag
        );
        // Derived quantities follow: hover speed √(m g / 4 k_t).
        let hover = (p.mass_kg() * GRAVITY_M_S2 / (4.0 * p.config.thrust_coeff)).sqrt();
        assert!((p.hover_rotor_speed_rad_s() - hover).abs() < 1e-9);
    }
    // A heavier plant than the controller believes sags before its integrator catches up:
    // a hovering drone with mass ×1.05 and nominal thrust starts to sink.
    let heavy = with_text("open-5", |t| {
        t.replace("agents = 5", "agents = 1") + "\n[realism.airframe]\nmass_spread = [0.2, 0.2]\n"
    });
    let mut e = Env::new(&heavy, 8);
    let f = e.realism().airframe_factors()[0];
    let z0 = e.states()[0].position_enu.z;
    for _ in 0..10 {
        e.step(&[Action::default()]);
    }
    let dz = e.states()[0].position_enu.z - z0;
    // Sinks if heavier, climbs if lighter (the factor is uniform in [0.8, 1.2)).
    assert!(dz * (f.mass - 1.0) < 0.0, "factor {} dz {dz}", f.mass);
}

#[test]
fn range_keys_draw_per_episode_within_bounds() {
    let s = with_text("obstacles-5", |t| {
        t.replace("packet_loss = 0.0", "packet_loss = [0.0, 0.1]")
            .replace("delay_ticks = 0", "delay_ticks = [0, 2]")
            + "\n[realism.wind]\nsteady_speed_m_s = [1.0, 4.0]\nsteady_toward_deg = [0.0, 360.0]\n"
    });
    assert_eq!(s.config.sensing.packet_loss, Param::Range([0.0, 0.1]));
    assert_eq!(s.config.sensing.delay_ticks, IntParam::Range([0, 2]));
    let mut losses = std::collections::BTreeSet::new();
    let mut delays = [0usize; 3];
    for seed in 0..60u64 {
        let (e, f) = (Env::new(&s, seed), Env::new(&s, seed));
        let (c, w) = (e.comm(), e.realism().steady_wind_enu().expect("wind"));
        assert!((0.0..0.1).contains(&c.packet_loss), "{}", c.packet_loss);
        assert!((1.0..4.0).contains(&w.norm()), "{w}");
        assert_eq!(c, f.comm());
        assert_eq!(Some(w), f.realism().steady_wind_enu());
        losses.insert(c.packet_loss.to_bits());
        delays[c.delay_ticks] += 1;
    }
    assert_eq!(losses.len(), 60, "each episode draws its own loss");
    // 60 draws of 3 values: each about 20 (binomial sd 3.7); none below 5 by chance.
    assert!(delays.iter().all(|&n| n >= 5), "{delays:?}");
    // A range survives the mission text a distributed agent receives.
    let (text, airframe) = s.to_toml();
    let back =
        Scenario::parse_with_airframe(&text, &airframe, Path::new("<mission>")).expect("back");
    assert_eq!(back.config, s.config);
}

fn demo_err(extra: &str) -> ConfigError {
    let path = scenario_path("demo");
    let text = std::fs::read_to_string(&path).expect("demo") + extra;
    Scenario::parse(&text, Path::new("bad.toml")).expect_err("must fail")
}

#[test]
fn malformed_realism_is_rejected_naming_the_key() {
    // Unknown keys, in every table.
    for (extra, key) in [
        ("\n[realism.wind]\ngust_sdt_m_s = 1.0\n", "gust_sdt_m_s"),
        ("\n[realism.noise]\nposition_m = 1.0\n", "position_m"),
        ("\n[realism.scan]\ndrop = 0.1\n", "drop"),
        (
            "\n[realism.airframe]\ninertia_spread = 0.1\n",
            "inertia_spread",
        ),
        ("\n[realism.weather]\nrain = 1\n", "weather"),
    ] {
        let e = demo_err(extra);
        assert!(matches!(e, ConfigError::Parse { .. }), "{e}");
        assert!(
            e.to_string().contains(key) && e.to_string().contains("bad.toml"),
            "{e}"
        );
    }
    // lo > hi, out of range, and a range of the wrong length.
    for (extra, key) in [
        (
            "\n[realism.wind]\ngust_std_m_s = [2.0, 1.0]\n",
            "realism.wind.gust_std_m_s",
        ),
        ("\n[realism.scan]\ndropout = 1.5\n", "realism.scan.dropout"),
        (
            "\n[realism.airframe]\nmass_spread = [0.0, 0.5]\n",
            "realism.airframe.mass_spread[1]",
        ),
        (
            "\n[realism.noise]\nbias_time_constant_s = 0.0\n",
            "realism.noise.bias_time_constant_s",
        ),
    ] {
        match demo_err(extra) {
            ConfigError::Invalid { key: k, file, .. } => {
                assert_eq!(k, key);
                assert_eq!(file, Path::new("bad.toml"));
            }
            other => panic!("{extra}: wrong error {other}"),
        }
    }
    let path = scenario_path("demo");
    let text = std::fs::read_to_string(&path)
        .expect("demo")
        .replace("delay_ticks = 0", "delay_ticks = [3, 1]");
    match Scenario::parse(&text, Path::new("bad.toml")).expect_err("lo > hi") {
        ConfigError::Invalid { key, message, .. } => {
            assert_eq!(key, "sensing.delay_ticks");
            assert!(message.contains("lo must not exceed hi"), "{message}");
        }
        other => panic!("wrong error {other}"),
    }
    let e = demo_err("\n[realism.wind]\ngust_std_m_s = [1.0, 2.0, 3.0]\n");
    assert!(e.to_string().contains("gust_std_m_s"), "{e}");
    // An airframe too weak for its spreads: thrust-to-weight 1.2 with mass +10 % and
    // thrust −10 % leaves 1.2 · 0.9 / 1.1 = 0.98 < 1.05.
    let d = std::env::temp_dir().join(format!("flock-realism-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("dir");
    let sih = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes/sih-quadx.toml"),
    )
    .expect("sih");
    // k_t ω_max² · 4 = 5e-6 · ω² · 4 = 1.2 · 9.80665  →  ω_max = 767.07 rad/s.
    std::fs::write(
        d.join("weak.toml"),
        sih.replace(
            "max_rotor_speed_rad_s = 1000.0",
            "max_rotor_speed_rad_s = 767.07",
        ),
    )
    .expect("write");
    let text = std::fs::read_to_string(&path)
        .expect("demo")
        .replace("airframe = \"sih-quadx\"", "airframe = \"weak.toml\"");
    let weak = d.join("s.toml");
    assert!(
        Scenario::parse(&text, &weak).is_ok(),
        "fine without variation"
    );
    let text = text + "\n[realism.airframe]\nmass_spread = 0.1\nthrust_spread = 0.1\n";
    match Scenario::parse(&text, &weak).expect_err("too weak") {
        ConfigError::Invalid { key, .. } => assert_eq!(key, "realism.airframe.thrust_spread"),
        other => panic!("wrong error {other}"),
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn ood_files_change_only_what_they_name() {
    let base = with_text("obstacles-5", |t| t).config;
    for name in ["ood-gusts-5", "ood-noisy-5", "ood-lossy-5"] {
        let s = Scenario::load(&scenario_path(name)).expect("load");
        let c = &s.config;
        assert_eq!(c.name, name);
        let mut same = c.clone();
        same.name = base.name.clone();
        same.description = base.description.clone();
        same.realism = base.realism.clone();
        same.sensing = base.sensing.clone();
        assert_eq!(same, base, "{name} changes more than realism and sensing");
        let gusty = c.realism.wind.gust_std_m_s != Param::Fixed(0.0);
        let noisy = c.realism.noise.position_std_m != Param::Fixed(0.0)
            && c.realism.scan.dropout != Param::Fixed(0.0);
        let lossy = c.sensing.packet_loss == Param::Fixed(0.3)
            && c.sensing.delay_ticks == IntParam::Fixed(3);
        let want = match name {
            "ood-gusts-5" => (true, false, false),
            "ood-noisy-5" => (false, true, false),
            _ => (true, true, true),
        };
        assert_eq!((gusty, noisy, lossy), want, "{name}");
        // It flies: a short episode with every drone observing noisy, finite numbers.
        let mut env = Env::new(&s, 1);
        let mut ctl = controllers::by_name("vasarhelyi", &s).expect("controller");
        let mut a = vec![Action::default(); c.agents];
        for _ in 0..100 {
            ctl.act(env.observations(), &mut a);
            env.step(&a);
        }
        assert_eq!(env.flying(), c.agents, "{name}: {:?}", env.events());
        for o in env.observations() {
            assert!(o
                .velocity_enu
                .iter()
                .chain(&o.rays_m)
                .all(|x| x.is_finite()));
        }
    }
}
