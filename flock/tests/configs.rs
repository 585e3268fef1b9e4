//! Every file under `configs/` loads, and malformed configs give errors that name
//! the file and the key.

use std::path::{Path, PathBuf};

use flock::airframe::Airframe;
use flock::scenario::Scenario;
use flock::ConfigError;

fn configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

fn toml_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).expect("configs dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            out.extend(toml_files(&p));
        } else if p.extension().is_some_and(|x| x == "toml") {
            out.push(p);
        }
    }
    out.sort();
    out
}

/// The corridor-route recipe's file a variant named `stem` is made from: a bent
/// training file or a corridor-true scenario.
fn corridor_route_file(stem: &str) -> Scenario {
    let b = if stem.starts_with("bent-") {
        configs_dir().join(format!("training/corridor-bent/{stem}.toml"))
    } else {
        configs_dir().join(format!("scenarios/{stem}.toml"))
    };
    Scenario::load(&b).unwrap_or_else(|e| panic!("{}: {e}", b.display()))
}

/// The file of the same stem as `f` in `configs/<dir>/`: the file a variant is made from.
fn suite_file(dir: &str, f: &Path) -> Scenario {
    let stem = f.file_stem().and_then(|x| x.to_str()).unwrap_or("");
    let b = configs_dir().join(dir).join(format!("{stem}.toml"));
    Scenario::load(&b).unwrap_or_else(|e| panic!("{}: {e}", b.display()))
}

#[test]
fn every_config_file_loads() {
    let files = toml_files(&configs_dir());
    assert!(
        files.len() >= 9,
        "expected airframes and scenarios, found {files:?}"
    );
    let mut scenarios = 0;
    // The corridor-true family's guard, detour and shield, which its scenarios and the
    // suite's cases must all carry.
    let ct5 = configs_dir().join("scenarios/corridor-true-5.toml");
    let ct5 = Scenario::load(&ct5).unwrap_or_else(|e| panic!("{}: {e}", ct5.display()));
    for f in &files {
        let kind = f
            .parent()
            .and_then(|p| p.file_name())
            .and_then(|n| n.to_str())
            .unwrap_or("");
        match kind {
            "airframes" => {
                Airframe::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            }
            "scenarios" => {
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                assert_eq!(
                    Some(s.config.name.as_str()),
                    f.file_stem().and_then(|x| x.to_str()),
                    "name matches file"
                );
                if s.config.name.starts_with("corridor-true-") {
                    // One guard, detour and shield for the corridor-true family; the
                    // `-px4` files take obstacles-5-shield's margin, lag and memory (the
                    // shield for real autopilots) and nothing else.
                    let t = &ct5;
                    let mut want = t.config.shield.clone();
                    if s.config.name.ends_with("-px4") {
                        let o = configs_dir().join("scenarios/obstacles-5-shield.toml");
                        let o =
                            Scenario::load(&o).unwrap_or_else(|e| panic!("{}: {e}", o.display()));
                        let (w, o) = (
                            want.as_mut().expect("corridor-true-5's shield"),
                            o.config
                                .shield
                                .as_ref()
                                .expect("obstacles-5-shield's shield"),
                        );
                        w.obstacle_margin_m = o.obstacle_margin_m;
                        w.response_time_s = o.response_time_s;
                        w.memory_s = o.memory_s;
                        assert_ne!(want, t.config.shield, "{}", f.display());
                        let mut rest = s.config.clone();
                        rest.name = t.config.name.clone();
                        rest.description = t.config.description.clone();
                        rest.shield = t.config.shield.clone();
                        assert_eq!(
                            rest,
                            t.config,
                            "{} differs from corridor-true-5 outside [shield]",
                            f.display()
                        );
                    }
                    assert_eq!(s.config.shield, want, "{}", f.display());
                    assert_eq!(
                        s.config.corridor.guard_margin_m,
                        t.config.corridor.guard_margin_m,
                        "{}",
                        f.display()
                    );
                    assert_eq!(
                        s.config.corridor.detour_speed_m_s,
                        t.config.corridor.detour_speed_m_s,
                        "{}",
                        f.display()
                    );
                }
                scenarios += 1;
            }
            k if k.starts_with("mappo-stage") => {
                // Training stages: overlays of the scenario of the same name in
                // configs/scenarios that set only [reward] keys (same world, sensing
                // and airframe).
                let raw: toml::Table = toml::from_str(&std::fs::read_to_string(f).expect("read"))
                    .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let mut keys: Vec<&str> = raw.keys().map(String::as_str).collect();
                keys.sort_unstable();
                assert_eq!(keys, ["base", "reward"], "{}", f.display());
                let name = f.file_name().and_then(|n| n.to_str()).expect("file name");
                assert_eq!(
                    raw["base"].as_str(),
                    Some(format!("../../scenarios/{name}").as_str()),
                    "{}",
                    f.display()
                );
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let base = configs_dir().join("scenarios").join(name);
                let b = Scenario::load(&base).unwrap_or_else(|e| panic!("{}: {e}", base.display()));
                let mut c = s.config.clone();
                c.reward = b.config.reward.clone();
                assert_eq!(
                    c,
                    b.config,
                    "{} differs from {} outside [reward]",
                    f.display(),
                    base.display()
                );
                assert_ne!(
                    s.config.reward,
                    b.config.reward,
                    "{}: same reward as its base",
                    f.display()
                );
            }
            "ood" => {
                // The out-of-distribution suite (configs/suites/ood/, `trainer report
                // --suite`): overlays of scenarios, named `ood-<file stem>`.
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let stem = f.file_stem().and_then(|x| x.to_str()).unwrap_or("");
                assert_eq!(s.config.name, format!("ood-{stem}"), "{}", f.display());
                // Every case has corridor-true's guard, detour and shield, so its cells
                // compare with the corridor-true ones like for like (the blocks are
                // written out in each file: one `base` per file).
                let t = &ct5;
                let guard = |c: &flock::scenario::ScenarioConfig| {
                    (
                        c.corridor.guard_margin_m,
                        c.corridor.guard_gain_per_s,
                        c.corridor.detour_speed_m_s,
                    )
                };
                assert_eq!(guard(&s.config), guard(&t.config), "{}", f.display());
                assert_eq!(s.config.shield, t.config.shield, "{}", f.display());
                assert!(s.config.shield.is_some(), "{}: no shield", f.display());
                scenarios += 1;
            }
            "corridor-priced" => {
                // The intervention-price probe (README, "Without the shield"): the
                // corridor-route recipe's files (corridor-true-N and the three bent files)
                // with only the price of the safety filter's interventions set.
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let stem = f.file_stem().and_then(|x| x.to_str()).unwrap_or("");
                let b = corridor_route_file(stem);
                assert!(
                    s.config.reward.shield_intervention_penalty > 0.0,
                    "{}",
                    f.display()
                );
                let mut c = s.config.clone();
                c.reward.shield_intervention_penalty = b.config.reward.shield_intervention_penalty;
                assert_eq!(c, b.config, "{} changes more than the price", f.display());
                scenarios += 1;
            }
            "corridor-own" => {
                // Stage 2 of the corridor-own recipe: the no-shield file of the same name
                // (the corridor guard only) with two prices in r_c set, the guard's
                // interventions and closing on obstacles, and nothing else changed.
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let b = suite_file("suites/no-shield", f);
                let r = &s.config.reward;
                assert!(
                    r.shield_intervention_penalty > 0.0 && r.obstacle_approach_penalty > 0.0,
                    "{}",
                    f.display()
                );
                assert!(s.config.shield.is_none() && s.config.corridor.guard_margin_m.is_some());
                let mut c = s.config.clone();
                c.reward.shield_intervention_penalty = b.config.reward.shield_intervention_penalty;
                c.reward.obstacle_approach_penalty = b.config.reward.obstacle_approach_penalty;
                assert_eq!(
                    c,
                    b.config,
                    "{} changes more than the two prices",
                    f.display()
                );
                scenarios += 1;
            }
            "no-shield" => {
                // corridor-true-N and the bent training files with the shield, the corner
                // detour (and so the drift estimate) taken off and nothing else changed:
                // the corridor guard stays.
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let stem = f.file_stem().and_then(|x| x.to_str()).unwrap_or("");
                let b = corridor_route_file(stem);
                assert_eq!(
                    s.config.name,
                    format!("{stem}-no-shield"),
                    "{}",
                    f.display()
                );
                assert!(s.config.shield.is_none(), "{}", f.display());
                assert_eq!(s.config.corridor.detour_speed_m_s, None, "{}", f.display());
                assert!(b.config.shield.is_some() && b.config.corridor.guard_margin_m.is_some());
                let mut c = s.config.clone();
                c.name = b.config.name.clone();
                c.description = b.config.description.clone();
                c.shield = b.config.shield.clone();
                c.corridor.detour_speed_m_s = b.config.corridor.detour_speed_m_s;
                assert_eq!(c, b.config, "{} changes more than the shield", f.display());
                scenarios += 1;
            }
            "ood-envelope" => {
                // The out-of-distribution cases on the wider envelope: each the file of the
                // same name in configs/suites/ood/ with only the airframe changed, to
                // sih-quadx-45, which differs from sih-quadx only in its envelope.
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let stem = f.file_stem().and_then(|x| x.to_str()).unwrap_or("");
                let b = suite_file("suites/ood", f);
                assert_eq!(s.config.name, format!("ood-{stem}-45"), "{}", f.display());
                let mut c = s.config.clone();
                c.name = b.config.name.clone();
                c.airframe = b.config.airframe.clone();
                assert_eq!(
                    c,
                    b.config,
                    "{} changes more than its airframe",
                    f.display()
                );
                let (mut a, w) = (s.airframe.config.clone(), &b.airframe.config);
                assert_eq!(a.name, "sih-quadx-45", "{}", f.display());
                assert_eq!(
                    (a.max_tilt_deg, a.gains.max_accel_m_s2),
                    (45.0, 9.8),
                    "{}",
                    f.display()
                );
                assert_eq!(a.gains.velocity_i_limit_m_s2, 6.0, "{}", f.display());
                a.name = w.name.clone();
                a.max_tilt_deg = w.max_tilt_deg;
                a.gains.max_accel_m_s2 = w.gains.max_accel_m_s2;
                a.gains.velocity_i_limit_m_s2 = w.gains.velocity_i_limit_m_s2;
                assert_eq!(
                    &a, w,
                    "sih-quadx-45 differs from sih-quadx outside its envelope"
                );
                scenarios += 1;
            }
            "randomized" => {
                // The domain-randomized training mixture: overlays of the stage-7 file of
                // the same name that change only [realism] and the loss and delay of
                // [sensing], with at least one range among them.
                let raw: toml::Table = toml::from_str(&std::fs::read_to_string(f).expect("read"))
                    .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let mut keys: Vec<&str> = raw.keys().map(String::as_str).collect();
                keys.sort_unstable();
                assert_eq!(keys, ["base", "realism", "sensing"], "{}", f.display());
                let name = f.file_name().and_then(|n| n.to_str()).expect("file name");
                assert_eq!(
                    raw["base"].as_str(),
                    Some(format!("../mappo-stage7/{name}").as_str()),
                    "{}",
                    f.display()
                );
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let base = configs_dir().join("training/mappo-stage7").join(name);
                let b = Scenario::load(&base).unwrap_or_else(|e| panic!("{}: {e}", base.display()));
                let mut c = s.config.clone();
                c.realism = b.config.realism.clone();
                c.sensing.packet_loss = b.config.sensing.packet_loss;
                c.sensing.delay_ticks = b.config.sensing.delay_ticks;
                assert_eq!(
                    c,
                    b.config,
                    "{} differs from {} outside [realism] and loss/delay",
                    f.display(),
                    base.display()
                );
                assert!(
                    matches!(
                        s.config.sensing.packet_loss,
                        flock::realism::Param::Range(_)
                    ) && matches!(
                        s.config.sensing.delay_ticks,
                        flock::realism::IntParam::Range(_)
                    ) && matches!(
                        s.config.realism.wind.steady_speed_m_s,
                        flock::realism::Param::Range(_)
                    ),
                    "{}: no ranges",
                    f.display()
                );
            }
            "corridor-stage2" => {
                // The corridor recipe's stage 2: the randomized file of the same drone
                // count in corridor-true's world (its band, guard and shield), nothing else.
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let stem = f.file_stem().and_then(|n| n.to_str()).expect("file name");
                let n = stem
                    .strip_prefix("corridor-true-")
                    .expect("corridor-true-N.toml");
                let r = configs_dir().join(format!("training/randomized/obstacles-{n}.toml"));
                let r = Scenario::load(&r).unwrap_or_else(|e| panic!("{}: {e}", r.display()));
                let t = configs_dir().join(format!("scenarios/{stem}.toml"));
                let t = Scenario::load(&t).unwrap_or_else(|e| panic!("{}: {e}", t.display()));
                let mut c = r.config.clone();
                c.name = t.config.name.clone();
                c.obstacles = t.config.obstacles.clone();
                c.corridor = t.config.corridor.clone();
                c.shield = t.config.shield.clone();
                assert_eq!(s.config, c, "{}", f.display());
                assert!(
                    s.config.corridor.guard_margin_m.is_some() && s.config.shield.is_some(),
                    "{}",
                    f.display()
                );
            }
            "corridor-bent" => {
                // The corridor-bent recipe's bent training files: obstacles-N with a
                // polyline corridor, the outside band and corridor-true's guard and shield,
                // and nothing else changed, so they
                // train with corridor-true-N (same observation length and v_max).
                let s = Scenario::load(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let raw: toml::Table = toml::from_str(&std::fs::read_to_string(f).expect("read"))
                    .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let base = raw["base"].as_str().expect("base");
                let n = base
                    .strip_prefix("../../scenarios/obstacles-")
                    .and_then(|b| b.strip_suffix(".toml"))
                    .unwrap_or_else(|| panic!("{}: base {base}", f.display()));
                let b = configs_dir().join(format!("scenarios/obstacles-{n}.toml"));
                let b = Scenario::load(&b).unwrap_or_else(|e| panic!("{}: {e}", b.display()));
                let t = configs_dir().join(format!("scenarios/corridor-true-{n}.toml"));
                let t = Scenario::load(&t).unwrap_or_else(|e| panic!("{}: {e}", t.display()));
                assert!(
                    !s.config.corridor.waypoints_enu_m.is_empty(),
                    "{}: no bend",
                    f.display()
                );
                assert_eq!(
                    (
                        s.config.corridor.guard_margin_m,
                        s.config.corridor.guard_gain_per_s
                    ),
                    (
                        t.config.corridor.guard_margin_m,
                        t.config.corridor.guard_gain_per_s
                    ),
                    "{}",
                    f.display()
                );
                assert_eq!(s.config.shield, t.config.shield, "{}", f.display());
                assert_eq!(s.config.obstacles, t.config.obstacles, "{}", f.display());
                let mut c = s.config.clone();
                c.name = b.config.name.clone();
                c.description = b.config.description.clone();
                c.max_time_s = b.config.max_time_s;
                c.goal = b.config.goal.clone();
                c.corridor = b.config.corridor.clone();
                c.obstacles = b.config.obstacles.clone();
                c.shield = b.config.shield.clone();
                assert_eq!(
                    c,
                    b.config,
                    "{} changes more than its corridor",
                    f.display()
                );
                assert_eq!(
                    flock::obs::ObsLayout::of(&s).len(),
                    flock::obs::ObsLayout::of(&t).len(),
                    "{}",
                    f.display()
                );
            }
            other => panic!(
                "config {} in unknown folder {other}: add a loader to this test",
                f.display()
            ),
        }
    }
    for name in [
        "open-5",
        "open-20",
        "open-50",
        "obstacles-5",
        "obstacles-20",
        "obstacles-50",
        "demo",
        "ood-gusts-5",
        "ood-noisy-5",
        "ood-lossy-5",
    ] {
        assert!(
            files
                .iter()
                .any(|f| f.file_stem().is_some_and(|s| s == name)),
            "missing scenario {name}"
        );
    }
    assert!(scenarios >= 7);
}

fn demo_text() -> String {
    std::fs::read_to_string(configs_dir().join("scenarios/demo.toml")).expect("demo.toml")
}

#[test]
fn unknown_key_is_rejected_naming_file_and_key() {
    let text = demo_text().replace("d_com_m = 8.0", "d_com_m = 8.0\nd_comm_m = 9.0");
    let err = Scenario::parse(&text, Path::new("typo.toml")).expect_err("must fail");
    let msg = err.to_string();
    assert!(matches!(err, ConfigError::Parse { .. }), "{msg}");
    assert!(
        msg.contains("typo.toml") && msg.contains("d_comm_m"),
        "{msg}"
    );
}

#[test]
fn out_of_range_value_names_key_and_range() {
    let text = demo_text().replace("theta_scan_deg = 270.0", "theta_scan_deg = 400.0");
    let err = Scenario::parse(&text, Path::new("bad.toml")).expect_err("must fail");
    match &err {
        ConfigError::Invalid { file, key, message } => {
            assert_eq!(file, Path::new("bad.toml"));
            assert_eq!(key, "sensing.theta_scan_deg");
            assert!(message.contains("360"), "{message}");
        }
        other => panic!("wrong error {other}"),
    }
    let text = demo_text().replace("control_hz = 50", "control_hz = 70");
    let err = Scenario::parse(&text, Path::new("bad.toml")).expect_err("must fail");
    assert!(err.to_string().contains("control_hz"), "{err}");
    let text = demo_text().replace("airframe = \"sih-quadx\"", "airframe = \"nope\"");
    let err = Scenario::parse(&text, Path::new("bad.toml")).expect_err("must fail");
    assert!(err.to_string().contains("`airframe`"), "{err}");
    let text = demo_text().replace("[reward]", "[reward]\nprogress_cap = 1.5");
    let err = Scenario::parse(&text, Path::new("bad.toml")).expect_err("must fail");
    assert!(
        err.to_string().contains("reward.progress_cap") && err.to_string().contains("(0, 1]"),
        "{err}"
    );
}

#[test]
fn missing_key_and_wrong_type_are_errors() {
    let text = demo_text().replace("v_max_m_s = 3.0\n", "");
    let err = Scenario::parse(&text, Path::new("m.toml")).expect_err("must fail");
    assert!(err.to_string().contains("v_max_m_s"), "{err}");
    let text = demo_text().replace("agents = 10", "agents = \"ten\"");
    let err = Scenario::parse(&text, Path::new("t.toml")).expect_err("must fail");
    assert!(err.to_string().contains("agents"), "{err}");
    let err = Scenario::load(Path::new("/nonexistent/x.toml")).expect_err("must fail");
    assert!(err.to_string().contains("/nonexistent/x.toml"), "{err}");
}

#[test]
fn agents_override_is_validated() {
    let s = Scenario::load(&configs_dir().join("scenarios/demo.toml")).expect("demo");
    assert_eq!(s.with_agents(37).expect("37 ok").config.agents, 37);
    let err = s.with_agents(1001).expect_err("too many");
    assert!(err.to_string().contains("agents"), "{err}");
    assert!(s.with_agents(0).is_err());
}

#[test]
fn scenario_round_trips_through_toml_text_with_its_airframe() {
    for name in ["demo", "obstacles-50"] {
        let s = Scenario::load(&configs_dir().join(format!("scenarios/{name}.toml")))
            .expect("load")
            .with_agents(13)
            .expect("13");
        let (text, airframe) = s.to_toml();
        assert!(!text.is_empty() && !airframe.is_empty());
        let back = Scenario::parse_with_airframe(&text, &airframe, Path::new("<mission>"))
            .expect("parse back");
        assert_eq!(back.config, s.config);
        assert_eq!(back.airframe.config, s.airframe.config);
    }
}

/// A fresh folder under the temp dir for one test.
fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flock-configs-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

#[test]
fn overlay_replaces_only_the_keys_it_names_through_a_chain_of_bases() {
    let d = scratch("overlay");
    std::fs::create_dir_all(d.join("a/b")).expect("dirs");
    std::fs::write(d.join("base.toml"), demo_text()).expect("base");
    // a/mid.toml: 7 drones and a heavier goal term; a/b/top.toml: a collision
    // penalty, and the goal weight again.
    std::fs::write(
        d.join("a/mid.toml"),
        "base = \"../base.toml\"\nagents = 7\n[reward]\nw_goal = 2.5\n",
    )
    .expect("mid");
    std::fs::write(
        d.join("a/b/top.toml"),
        "base = \"../mid.toml\"\n[reward]\ncollision_penalty = 321.0\nw_goal = 4.0\n",
    )
    .expect("top");
    let demo = Scenario::load(&configs_dir().join("scenarios/demo.toml")).expect("demo");
    let mid = Scenario::load(&d.join("a/mid.toml")).expect("mid loads");
    let top = Scenario::load(&d.join("a/b/top.toml")).expect("top loads");
    let mut want = demo.config.clone();
    want.agents = 7;
    want.reward.w_goal = 2.5;
    assert_eq!(mid.config, want);
    want.reward.w_goal = 4.0;
    want.reward.collision_penalty = 321.0;
    assert_eq!(top.config, want);
    assert_eq!(top.source, d.join("a/b/top.toml"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn overlay_errors_name_the_file_the_key_and_the_base() {
    let d = scratch("overlay-err");
    std::fs::write(d.join("base.toml"), demo_text()).expect("base");
    let write = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).expect("write");
        p
    };
    // An unknown key in the overlay is rejected like one in a plain file.
    let p = write(
        "typo.toml",
        "base = \"base.toml\"\n[reward]\nw_gaol = 1.0\n",
    );
    let msg = Scenario::load(&p).expect_err("unknown key").to_string();
    assert!(
        msg.contains("typo.toml") && msg.contains("w_gaol") && msg.contains("base.toml"),
        "{msg}"
    );
    // A range error names the overlay and the dotted key.
    let p = write(
        "range.toml",
        "base = \"base.toml\"\n[sensing]\ntheta_scan_deg = 400.0\n",
    );
    match Scenario::load(&p).expect_err("out of range") {
        ConfigError::Invalid { file, key, .. } => {
            assert_eq!(file, p);
            assert_eq!(key, "sensing.theta_scan_deg");
        }
        other => panic!("wrong error {other}"),
    }
    // A missing base names the file it looked for.
    let p = write("lost.toml", "base = \"nowhere.toml\"\n");
    let msg = Scenario::load(&p).expect_err("missing base").to_string();
    assert!(
        msg.contains("nowhere.toml") && msg.contains("cannot read"),
        "{msg}"
    );
    // A cycle and a non-string base are errors on the key `base`.
    write("x.toml", "base = \"y.toml\"\n");
    let p = write("y.toml", "base = \"x.toml\"\n");
    let msg = Scenario::load(&p).expect_err("cycle").to_string();
    assert!(msg.contains("`base`") && msg.contains("cycle"), "{msg}");
    let p = write("num.toml", "base = 3\n");
    let msg = Scenario::load(&p).expect_err("not a string").to_string();
    assert!(msg.contains("num.toml") && msg.contains("`base`"), "{msg}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn relative_airframe_of_a_base_stays_relative_to_the_base() {
    let d = scratch("overlay-airframe");
    std::fs::create_dir_all(d.join("a")).expect("a");
    std::fs::create_dir_all(d.join("b")).expect("b");
    std::fs::copy(
        configs_dir().join("airframes/cf2x.toml"),
        d.join("a/frame.toml"),
    )
    .expect("airframe");
    std::fs::write(
        d.join("a/base.toml"),
        demo_text().replace("airframe = \"sih-quadx\"", "airframe = \"frame.toml\""),
    )
    .expect("base");
    std::fs::write(
        d.join("b/over.toml"),
        "base = \"../a/base.toml\"\nagents = 4\n",
    )
    .expect("over");
    let s = Scenario::load(&d.join("b/over.toml")).expect("loads from b/");
    let cf2x = Airframe::load(&configs_dir().join("airframes/cf2x.toml")).expect("cf2x");
    assert_eq!(s.airframe.config, cf2x.config);
    assert_eq!(s.config.agents, 4);
    let _ = std::fs::remove_dir_all(&d);
}
