//! World generation: seeded and deterministic, dense where the scenario says so,
//! always leaving a way through, and start positions that respect the spacing.

use std::path::Path;

use flock::scenario::Scenario;
use flock::world::World;

fn scenario(name: &str) -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/scenarios/{name}.toml")),
    )
    .expect("scenario")
}

#[test]
fn generation_is_deterministic_and_seed_dependent() {
    let s = scenario("obstacles-20");
    let a = World::generate(&s, 11);
    let b = World::generate(&s, 11);
    let c = World::generate(&s, 12);
    assert_eq!(a, b);
    assert_ne!(a.obstacles, c.obstacles);
}

#[test]
fn dense_scenarios_are_dense_and_leave_a_path() {
    for name in ["obstacles-5", "obstacles-20", "obstacles-50", "demo"] {
        let s = scenario(name);
        let gen = s
            .config
            .obstacles
            .generate
            .clone()
            .expect("generated obstacles");
        for seed in 0..20 {
            let w = World::generate(&s, seed);
            assert!(
                w.density >= 0.10,
                "{name} seed {seed}: density {} < 0.10",
                w.density
            );
            assert!(
                (w.density - gen.density).abs() < 0.02,
                "{name} seed {seed}: density {} vs {}",
                w.density,
                gen.density
            );
            // A disc of radius just under half the gap passes; checked on a 0.25 m grid
            // independently of how obstacles were placed.
            let clearance = gen.min_gap_m / 2.0 - 0.2;
            assert!(
                w.free_path_exists(clearance, 0.25),
                "{name} seed {seed}: no free path of clearance {clearance}"
            );
            // And the check itself can fail: a disc wider than the corridor cannot pass.
            assert!(!w.free_path_exists(s.config.corridor.half_width_m * 2.0, 0.5));
        }
    }
}

#[test]
fn blocked_corridor_has_no_path() {
    // A wall of fixed boxes across the corridor: the path check must say so.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/open-5.toml");
    let text = std::fs::read_to_string(&path).expect("open-5").replace(
        "[sensing]",
        "[[obstacles.fixed]]\nkind = \"box\"\ncenter_m = [40.0, 0.0]\nhalf_extents_m = [1.0, 20.0]\n\n[sensing]",
    );
    let s = Scenario::parse(&text, &path).expect("parses");
    let w = World::generate(&s, 0);
    assert_eq!(w.obstacles.len(), 1);
    assert!(!w.free_path_exists(0.3, 0.25));
}

#[test]
fn start_positions_respect_min_spacing_and_the_box() {
    for (name, n) in [("open-5", 5), ("obstacles-50", 50), ("obstacles-50", 1000)] {
        let s = scenario(name).with_agents(n).expect("agents");
        let w = World::generate(&s, 3);
        assert_eq!(w.starts.len(), n);
        let min = s.config.start.min_spacing_m;
        for i in 0..n {
            let p = w.starts[i];
            assert!(
                p.z > 0.5 && p.z < s.config.ceiling_m - 0.5,
                "{name}: start z {}",
                p.z
            );
            for j in 0..i {
                let d = (w.starts[j] - p).norm();
                assert!(
                    d >= min - 1e-9,
                    "{name} N={n}: drones {i} and {j} start {d} m apart < {min}"
                );
            }
        }
    }
}
