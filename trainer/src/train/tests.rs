//! Bounded end-to-end runs of the trainer on a tiny scenario.

use super::*;

pub(crate) fn args(out: &Path, steps: u64) -> TrainArgs {
    TrainArgs {
        scenario: vec![PathBuf::from("../configs/scenarios/open-5.toml")],
        algo: "mappo".into(),
        out: out.to_path_buf(),
        steps,
        seed: 3,
        resume: false,
        obs_layout: None,
        new_stage: false,
        init_from: None,
        agents_range: vec!["3..3".into()],
        max_time_s: Some(6.0),
        threads: 2,
        envs: Some(4),
        epochs: Some(4),
        minibatches: Some(2),
        lr: Some(1e-3),
        lr_decay: false,
        ent_coef: None,
        value_clip: None,
        buffer: None,
        batch: None,
        tau: None,
        noise_std: None,
        warmup: None,
        replay_ratio: None,
        critic_lr: None,
        action_repeat: None,
        action_smoothing: None,
        hidden: Some(32),
        eval_episodes: 0,
        stop_after_updates: None,
        save_every: None,
        workers: None,
        chunk_episodes: 1,
        listen: "tcp/127.0.0.1:7460".into(),
        zenoh_config: None,
        run: "default".into(),
        worker_timeout_s: 60.0,
    }
}

pub(crate) fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trainer-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn smoke_run_on_a_tiny_scenario_improves_the_return() {
    // open-5 with 3 drones and a 6 s timeout: 900 agent steps per episode, 3600 per update.
    let out = tmp("smoke");
    let r = run(&args(&out, 3600 * 30)).expect("train");
    let c = &r.curve;
    assert!(c.len() >= 30, "{}", c.len());
    let first: f64 = c[..3].iter().map(|r| r[1]).sum::<f64>() / 3.0;
    let last: f64 = c[c.len() - 3..].iter().map(|r| r[1]).sum::<f64>() / 3.0;
    assert!(last > first + 5.0, "return {first:.2} → {last:.2}");
    for f in [
        "metrics.csv",
        "training.png",
        "policy.json",
        "policy.safetensors",
        "train_state.json",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn init_from_starts_from_the_upgraded_checkpoint() {
    // With a learning rate of 0, one update leaves the weights as they started: the
    // shipped layout-2 policy upgraded to layout 3, with its observation normaliser
    // (updated by one batch) carried over rather than a fresh one.
    let out = tmp("init-from");
    let shipped = PathBuf::from("../policies/flock-mappo");
    let mut a = args(&out, 3600);
    a.init_from = Some(shipped.clone());
    a.hidden = None;
    a.lr = Some(0.0);
    run(&a).expect("train");
    let got = Checkpoint::load(&out).expect("trained");
    let want = Checkpoint::load(&shipped)
        .expect("shipped")
        .upgraded(&shipped)
        .expect("up");
    assert_eq!(got.meta.obs_layout_version, 3);
    assert_eq!(got.meta.net, want.meta.net);
    for (name, t) in want.net.tensors().expect("t") {
        let g: Vec<f32> = got.net.tensors().expect("t")[&name]
            .flatten_all()
            .expect("f")
            .to_vec1()
            .expect("v");
        let w: Vec<f32> = t.flatten_all().expect("f").to_vec1().expect("v");
        assert!(g == w, "{name} changed");
    }
    assert!(
        got.obs_norm.count > want.obs_norm.count,
        "the shipped normaliser was not carried on"
    );
    let mut b = args(&out, 3600);
    b.init_from = Some(shipped.clone());
    b.hidden = Some(32);
    let e = format!("{:#}", run(&b).expect_err("hidden"));
    assert!(
        e.contains("--hidden 32: --init-from ../policies/flock-mappo has hidden width 64"),
        "{e}"
    );
    b.hidden = None;
    b.algo = "maddpg".into();
    let e = format!("{:#}", run(&b).expect_err("maddpg"));
    assert!(e.contains("--init-from: MAPPO only"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn resume_after_n_updates_equals_an_uninterrupted_run() {
    let (a, b) = (tmp("resume-a"), tmp("resume-b"));
    let steps = 3600 * 2;
    run(&args(&a, steps)).expect("uninterrupted");
    run(&args(&b, 3600)).expect("first half");
    let mut more = args(&b, steps);
    more.resume = true;
    run(&more).expect("resumed");
    let wa = std::fs::read(a.join("policy.safetensors")).expect("a");
    let wb = std::fs::read(b.join("policy.safetensors")).expect("b");
    assert!(wa == wb, "weights differ after resume");
    let sa = std::fs::read(a.join("train_state.safetensors")).expect("a");
    let sb = std::fs::read(b.join("train_state.safetensors")).expect("b");
    assert!(sa == sb, "optimiser state differs after resume");
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn new_stage_switches_the_scenarios_of_a_resumed_run_and_only_then() {
    let out = tmp("stage");
    let mut first = args(&out, 3600);
    first.eval_episodes = 1;
    run(&first).expect("stage 1");
    let eval_of = |out: &Path| {
        Checkpoint::load(&out.join("policy.json"))
            .expect("checkpoint")
            .meta
            .eval
    };
    assert!(
        eval_of(&out).is_some(),
        "stage 1 recorded its final evaluation"
    );
    let state = |out: &Path| -> TrainState {
        serde_json::from_slice(&std::fs::read(out.join("train_state.json")).expect("state"))
            .expect("state json")
    };
    // Plain --resume keeps the scenarios it started with, whatever --scenario says.
    let mut same = args(&out, 3600 * 2);
    same.resume = true;
    same.scenario = vec![PathBuf::from("../configs/scenarios/obstacles-5.toml")];
    run(&same).expect("resumed");
    assert!(
        eval_of(&out).is_none(),
        "an evaluation of the weights before the resume was kept"
    );
    let st = state(&out);
    assert_eq!(st.updates, 2);
    assert_eq!(st.scenario_files, ["../configs/scenarios/open-5.toml"]);
    assert_eq!(st.agents_ranges, [[3, 3]]);
    // --new-stage trains on the new ones from here on and records them.
    let mut next = same.clone();
    next.steps = 3600 * 2 + 4 * 1200;
    next.new_stage = true;
    next.agents_range = vec!["4..4".into()];
    run(&next).expect("new stage");
    let st = state(&out);
    assert!(st.updates >= 3, "{}", st.updates);
    assert_eq!(st.scenario_files, ["../configs/scenarios/obstacles-5.toml"]);
    assert_eq!(st.agents_ranges, [[4, 4]]);
    let ck = Checkpoint::load(&out.join("policy.json")).expect("checkpoint");
    assert_eq!(ck.meta.scenario, "obstacles-5");
    assert_eq!(ck.meta.updates, st.updates);
    // Each resume recorded the code it continued with, at the update it started from.
    let r = &ck.meta.resumed_git_commits;
    assert_eq!(r.len(), 2, "{r:?}");
    assert!(
        r[0].starts_with("update 1: ") && r[1].starts_with("update 2: "),
        "{r:?}"
    );
    // A stage whose v_max differs from the checkpoint's action bounds is refused.
    let text = std::fs::read_to_string("../configs/scenarios/obstacles-5.toml").expect("toml");
    let slow = out.join("slow.toml");
    std::fs::write(&slow, text.replace("v_max_m_s = 3.0", "v_max_m_s = 2.0")).expect("write");
    let mut bad = next.clone();
    bad.scenario = vec![slow];
    bad.steps = st.env_steps + 4 * 1200;
    let err = format!("{:#}", run(&bad).expect_err("v_max changed"));
    assert!(
        err.contains("--new-stage") && err.contains("v_max_m_s 2"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn parse_range_accepts_min_max_and_rejects_nonsense() {
    assert_eq!(parse_range("5..20").expect("ok"), [5, 20]);
    assert_eq!(parse_range("5..=5").expect("ok"), [5, 5]);
    assert!(parse_range("20..5").is_err());
    assert!(parse_range("x").is_err());
}

#[test]
fn stop_after_updates_gives_the_first_updates_of_the_full_run() {
    // The lr schedule follows --steps, so 2 updates of a 4-update run with lr decay are
    // the first 2 rows of the full run, bit for bit (timings aside).
    let (a, b) = (tmp("stop-a"), tmp("stop-b"));
    let mut full = args(&a, 3600 * 4);
    full.lr_decay = true;
    run(&full).expect("full");
    let mut part = args(&b, 3600 * 4);
    part.lr_decay = true;
    part.stop_after_updates = Some(2);
    run(&part).expect("stopped");
    let rows = |d: &Path| -> Vec<String> {
        std::fs::read_to_string(d.join("metrics.csv"))
            .expect("metrics")
            .lines()
            .skip(1)
            .map(|l| {
                // Drop wall_s (column 2) and the env/infer/update seconds and rate (22–25).
                let f: Vec<&str> = l.split(',').collect();
                f.iter()
                    .enumerate()
                    .filter(|(k, _)| *k != 2 && !(22..=25).contains(k))
                    .map(|(_, v)| *v)
                    .collect::<Vec<_>>()
                    .join(",")
            })
            .collect()
    };
    let (ra, rb) = (rows(&a), rows(&b));
    assert_eq!(ra.len(), 4);
    assert_eq!(rb, ra[..2].to_vec());
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn save_due_every_n_updates_and_after_the_last() {
    let due: Vec<u64> = (1..=7).filter(|&u| save_due(u, 3, u == 7)).collect();
    assert_eq!(due, vec![3, 6, 7]);
    let every: Vec<u64> = (1..=4).filter(|&u| save_due(u, 1, false)).collect();
    assert_eq!(every, vec![1, 2, 3, 4]);
}

#[test]
fn checkpoints_record_the_commit_the_trainer_was_built_from() {
    // The test binary is built from this checkout, so the commit build.rs recorded is
    // its HEAD now (the `-dirty` mark depends on edits since the build, so it is not
    // compared).
    let head = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let recorded = git_commit();
    assert_eq!(
        recorded.as_deref().map(|c| c.trim_end_matches("-dirty")),
        head.as_deref()
    );
    if let Some(c) = recorded {
        assert!(
            c.len() == 40 || (c.len() == 46 && c.ends_with("-dirty")),
            "{c}"
        );
    }
}

#[test]
fn the_filters_intervention_is_priced_in_r_c_without_changing_the_flight() {
    // corridor-true-5 (guard, shield, detour), every drone asked to fly at v_max
    // towards the corridor's left wall for 200 ticks: the guard cuts those setpoints.
    // The price changes the rewards, linearly in k, and nothing the drones do.
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/corridor-true-5.toml");
    let fly = |k: f64| {
        let mut s = flock::scenario::Scenario::load(&path).expect("corridor-true-5");
        s.config.reward.shield_intervention_penalty = k;
        let v_max = s.config.v_max_m_s;
        let s = std::sync::Arc::new(s);
        let mut h = common::Held::new(&s, 11);
        for _ in 0..200 {
            for i in 0..h.env.states().len() {
                let yaw = h.env.observations()[i].yaw_rad;
                // Heading frame: the world's +y direction.
                let (sy, cy) = yaw.sin_cos();
                h.decide(i, &[sy as f32, cy as f32, 0.0], v_max, 0.0);
            }
            h.step(1);
        }
        let pos: Vec<_> = h.env.states().iter().map(|s| s.position_enu).collect();
        let r: f64 = h.terms.iter().map(|t| t[6]).sum();
        let rc: f64 = h.terms.iter().map(|t| t[1]).sum();
        (pos, r, rc)
    };
    let (p0, r0, c0) = fly(0.0);
    let (p1, r1, c1) = fly(1.0);
    let (p2, r2, c2) = fly(2.0);
    assert_eq!(p0, p1);
    assert_eq!(p0, p2);
    let d = r1 - r0;
    assert!(d < -1.0, "the guard should have cut the setpoints: {d}");
    assert!((r2 - r0 - 2.0 * d).abs() < 1e-6 * d.abs(), "{r0} {r1} {r2}");
    assert!((c1 - c0 - d).abs() < 1e-9 * d.abs() && (c2 - c0 - 2.0 * d).abs() < 1e-6 * d.abs());
}

#[test]
fn a_save_killed_after_the_train_state_resumes_and_leaves_a_readable_policy() {
    // The files a save of update 3 leaves when killed after the train state's JSON (the
    // commit point) and before policy.json and the renames: train_state.json of update
    // 3, policy.json and both .safetensors of update 2, update 3's weights and
    // optimiser state in the .pending staging files. Made from runs stopped at updates
    // 2 and 3. A user's `policy:DIR` reads the update-2 pair; --resume continues from
    // update 3 and ends as the uninterrupted run does.
    let (a, b2, b3) = (tmp("killed-a"), tmp("killed-b2"), tmp("killed-b3"));
    let steps = 3600 * 4;
    run(&args(&a, steps)).expect("uninterrupted");
    let stop = |out: &Path, n: u64| {
        let mut x = args(out, steps);
        x.stop_after_updates = Some(n);
        x
    };
    run(&stop(&b2, 2)).expect("to update 2");
    run(&stop(&b3, 3)).expect("to update 3");
    let copy = |from: &Path, name: &str, to: &str| {
        std::fs::copy(from.join(name), b3.join(to)).expect(name);
    };
    copy(&b3, "policy.safetensors", "policy.safetensors.pending");
    copy(
        &b3,
        "train_state.safetensors",
        "train_state.safetensors.pending",
    );
    for f in [
        "policy.json",
        "policy.safetensors",
        "train_state.safetensors",
    ] {
        copy(&b2, f, f);
    }
    let user = Checkpoint::load(&b3).expect("the update-2 pair loads");
    assert_eq!(user.meta.updates, 2);
    let mut more = args(&b3, steps);
    more.resume = true;
    run(&more).expect("resumed from update 3");
    for f in ["policy.safetensors", "train_state.safetensors"] {
        let fa = std::fs::read(a.join(f)).expect("a");
        let fb = std::fs::read(b3.join(f)).expect("b");
        assert!(fa == fb, "{f} differs after the resume");
        assert!(
            !checkpoint::pending_path(&b3.join(f)).exists(),
            "{f}: staging file left"
        );
    }
    assert_eq!(Checkpoint::load(&b3).expect("final").meta.updates, 4);
    for d in [a, b2, b3] {
        let _ = std::fs::remove_dir_all(d);
    }
}
