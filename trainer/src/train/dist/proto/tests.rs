//! The rollout protocol's payloads: round trips of real episodes, the layout checked
//! by hand, every truncation and a million mutations rejected without a panic, and
//! the property distribution rests on — an update's episodes run in shares assemble
//! into exactly the batch of running them together.

use super::*;
use crate::train::common::{episode_specs, load_scenarios};
use crate::train::dist::{frozen_from_message, params_message};
use crate::train::ppo::Hyper;
use crate::train::rollout::{assemble, run_episodes, EpisodeSpec, Frozen};
use flock::obs::OBS_LAYOUT_VERSION;
use flock::rng::Rng;
use policy::net::{ActorCritic, NetConfig};
use policy::norm::RunningMeanStd;

fn setup(episodes: usize) -> (Frozen, Vec<EpisodeSpec>, ActorCritic, RunningMeanStd) {
    let files = vec![
        "../configs/scenarios/obstacles-5.toml".to_string(),
        "../configs/scenarios/open-5.toml".to_string(),
    ];
    let probe = flock::scenario::Scenario::load(std::path::Path::new(&files[0])).expect("scenario");
    let d = flock::obs::ObsLayout::of(&probe).len();
    let (scen, _) = load_scenarios(&files, &[[2, 6], [3, 4]], Some(4.0), d, OBS_LAYOUT_VERSION)
        .expect("scenarios");
    let specs = episode_specs(9, 40, episodes, &scen, &[[2, 6], [3, 4]]);
    let net = ActorCritic::new(NetConfig::new(d), 4).expect("net");
    // A normaliser that is not the identity, so normalisation is exercised.
    let mut obs_norm = RunningMeanStd::new(d);
    let mut rng = Rng::new(3);
    let rows: Vec<f32> = (0..50 * d)
        .map(|_| (rng.normal() * 2.0 + 0.5) as f32)
        .collect();
    obs_norm.update(&rows);
    let value_norm = RunningMeanStd {
        mean: vec![-3.5],
        var: vec![40.0],
        count: 1e4,
    };
    let frozen = Frozen::of(&net, &obs_norm, &value_norm, OBS_LAYOUT_VERSION).expect("frozen");
    (frozen, specs, net, obs_norm)
}

fn pool() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("pool")
}

fn header(d: usize, episodes: usize) -> TrajHeader {
    TrajHeader {
        update: 7,
        version: 6,
        chunk: 1,
        obs_dim: d as u32,
        episodes: episodes as u32,
        env_s: 0.25,
        infer_s: 0.125,
    }
}

#[test]
fn episodes_run_in_shares_assemble_into_the_batch_of_running_them_together() {
    let (frozen, specs, _, _) = setup(5);
    let h = Hyper::default();
    let p = pool();
    let (all, _, _) = run_episodes(&frozen, &specs, &h, 3.0, &p).expect("together");
    let mut parts = Vec::new();
    for share in [&specs[..1], &specs[1..3], &specs[3..]] {
        parts.extend(run_episodes(&frozen, share, &h, 3.0, &p).expect("share").0);
    }
    assert_eq!(
        all, parts,
        "an episode's experience depends on the other episodes run with it"
    );
    let (a, sa) = assemble(&all, &frozen.obs_norm, &h);
    let (b, sb) = assemble(&parts, &frozen.obs_norm, &h);
    assert_eq!(a, b);
    assert_eq!(sa.agent_steps, sb.agent_steps);
    assert!(a.len() > 100, "{} samples", a.len());
    // Samples are ordered by decision, then episode, then drone.
    let keys: Vec<(u64, u64)> = a.group.iter().map(|g| (g & 0xFFFF_FFFF, g >> 32)).collect();
    assert!(keys.windows(2).all(|w| w[0] <= w[1]));
}

#[test]
fn trajectories_round_trip_exactly() {
    let (frozen, specs, _, _) = setup(3);
    let (exps, _, _) = run_episodes(&frozen, &specs, &Hyper::default(), 3.0, &pool()).expect("run");
    let d = frozen.net.obs_dim();
    let h = header(d, exps.len());
    let bytes = encode_trajectories(&h, &exps);
    let (h2, back) = decode_trajectories(&bytes).expect("decode");
    assert_eq!(h, h2);
    assert_eq!(exps, back);
    assert!(exps
        .iter()
        .any(|e| e.end.contains(&End::Terminal) || e.end.contains(&End::Truncated)));
}

#[test]
fn the_layout_is_the_documented_one() {
    let (frozen, specs, _, _) = setup(2);
    let (exps, _, _) = run_episodes(&frozen, &specs, &Hyper::default(), 3.0, &pool()).expect("run");
    let d = frozen.net.obs_dim();
    let b = encode_trajectories(&header(d, exps.len()), &exps);
    let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4"));
    let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().expect("8"));
    let f64_at = |o: usize| f64::from_le_bytes(b[o..o + 8].try_into().expect("8"));
    let f32_at = |o: usize| f32::from_le_bytes(b[o..o + 4].try_into().expect("4"));
    assert_eq!(&b[0..4], b"STRJ");
    assert_eq!((u16_at(4), u16_at(6)), (PROTOCOL, 0));
    assert_eq!((u64_at(8), u64_at(16)), (7, 6));
    assert_eq!(
        (u32_at(24), u32_at(28), u32_at(32), u32_at(36)),
        (1, d as u32, 2, 0)
    );
    assert_eq!((f64_at(40), f64_at(48)), (0.25, 0.125));
    // Episode block: 24 bytes of counts, 5 f64, 4 opt (9 bytes), 2 f64, 2 opt, f64,
    // 3 u64, 12 f64, then 5 bytes per drone and 32 + 4·D per sample.
    let e = &exps[0];
    let o = 56;
    assert_eq!(u64_at(o), e.index);
    assert_eq!(u32_at(o + 8), e.agents);
    assert_eq!(u32_at(o + 12) as usize, e.len());
    assert_eq!(u64_at(o + 16), e.agent_steps);
    assert_eq!(f64_at(o + 24), e.out.metrics.success_rate);
    let metrics = 5 * 8 + 4 * 9 + 2 * 8 + 2 * 9 + 8 + 3 * 8;
    assert_eq!(
        f64_at(o + 24 + 5 * 8 + 4 * 9),
        e.out.metrics.corridor_conformance
    );
    let drones = o + 24 + metrics + 12 * 8;
    assert_eq!(f64_at(drones - 8), e.out.timeouts);
    assert_eq!(b[drones], e.end[0] as u8);
    assert_eq!(f32_at(drones + 1), e.bootstrap[0]);
    let s0 = drones + 5 * e.agents as usize;
    assert_eq!((u32_at(s0), u32_at(s0 + 4)), (e.decision[0], e.drone[0]));
    assert_eq!(f32_at(s0 + 8), e.logp[0]);
    assert_eq!(f32_at(s0 + 12), e.values[0]);
    assert_eq!(f32_at(s0 + 16), e.rewards[0]);
    assert_eq!(f32_at(s0 + 20), e.actions[0]);
    assert_eq!(f32_at(s0 + 32), e.raw_obs[0]);
    let per_episode =
        |e: &Experience| 24 + metrics + 12 * 8 + 5 * e.agents as usize + e.len() * (32 + 4 * d);
    assert_eq!(b.len(), 56 + exps.iter().map(per_episode).sum::<usize>());
}

#[test]
fn truncations_trailing_bytes_and_bad_fields_are_typed_errors() {
    let (frozen, specs, _, _) = setup(1);
    let (exps, _, _) = run_episodes(&frozen, &specs, &Hyper::default(), 3.0, &pool()).expect("run");
    let d = frozen.net.obs_dim();
    let b = encode_trajectories(&header(d, 1), &exps);
    for cut in 0..b.len() {
        let e = decode_trajectories(&b[..cut]).expect_err("a truncated message must be refused");
        assert!(e.at <= cut, "{e} at cut {cut}");
    }
    let mut long = b.clone();
    long.push(0);
    assert!(decode_trajectories(&long)
        .expect_err("trailing byte")
        .what
        .contains("after the last episode"));
    let bad = |o: usize, v: &[u8], what: &str| {
        let mut m = b.clone();
        m[o..o + v.len()].copy_from_slice(v);
        let e = decode_trajectories(&m).expect_err(what);
        assert!(e.what.contains(what), "{what}: {e}");
    };
    bad(0, b"XTRJ", "magic");
    bad(4, &2u16.to_le_bytes(), "protocol 2");
    bad(28, &0u32.to_le_bytes(), "observation length 0");
    bad(56 + 8, &0u32.to_le_bytes(), "0 drones");
    bad(56 + 12, &u32::MAX.to_le_bytes(), "do not fit");
    let metrics = 5 * 8 + 4 * 9 + 2 * 8 + 2 * 9 + 8 + 3 * 8;
    let drones = 56 + 24 + metrics + 12 * 8;
    bad(drones, &[3], "trajectory end code 3");
    bad(56 + 24 + 5 * 8, &[2], "presence flag 2");
    let s0 = drones + 5 * exps[0].agents as usize;
    bad(s0 + 4, &exps[0].agents.to_le_bytes(), "drone");
    // The second sample repeats the first's (decision, drone).
    let rec = 32 + 4 * d;
    let first = b[s0..s0 + 8].to_vec();
    bad(s0 + rec, &first, "not after the previous sample");
}

#[test]
fn a_million_mutated_messages_never_panic() {
    let (frozen, specs, _, _) = setup(1);
    let (exps, _, _) = run_episodes(&frozen, &specs, &Hyper::default(), 3.0, &pool()).expect("run");
    let d = frozen.net.obs_dim();
    // A short message (few samples) so a million decodes stay quick.
    let mut e = exps[0].clone();
    let keep = e.len().min(6);
    e.decision.truncate(keep);
    e.drone.truncate(keep);
    e.logp.truncate(keep);
    e.values.truncate(keep);
    e.rewards.truncate(keep);
    e.actions.truncate(keep * 3);
    e.raw_obs.truncate(keep * d);
    let b = encode_trajectories(&header(d, 1), &[e]);
    decode_trajectories(&b).expect("the unmutated message decodes");
    let mut rng = Rng::new(77);
    let (mut ok, mut err) = (0u32, 0u32);
    let mut m = b.clone();
    for k in 0..1_000_000u32 {
        m.clear();
        m.extend_from_slice(&b);
        // 1–4 random bytes changed, and now and then a random cut.
        for _ in 0..=rng.below(4) {
            let at = rng.below(m.len());
            m[at] = rng.next_u64() as u8;
        }
        if k % 7 == 0 {
            m.truncate(rng.below(b.len() + 1));
        }
        match decode_trajectories(&m) {
            Ok(_) => ok += 1,
            Err(e) => {
                assert!(e.at <= m.len(), "offset {} beyond {} bytes", e.at, m.len());
                err += 1;
            }
        }
    }
    assert!(err > 100_000 && ok > 1000, "ok {ok}, err {err}");
}

#[test]
fn parameters_round_trip_into_the_same_frozen_policy() {
    let (frozen, _, net, obs_norm) = setup(1);
    let msg = params_message(12, &net, &obs_norm, &frozen.value_norm).expect("params");
    let (v, back) = frozen_from_message(&msg, net.config, OBS_LAYOUT_VERSION).expect("back");
    assert_eq!(v, 12);
    assert_eq!(back.net, frozen.net);
    assert_eq!(back.obs_norm, frozen.obs_norm);
    assert_eq!(back.value_norm, frozen.value_norm);
    let mut bad = msg.clone();
    bad[0] = b'X';
    assert!(frozen_from_message(&bad, net.config, OBS_LAYOUT_VERSION).is_err());
    let mut other = net.config;
    other.hidden = 32;
    let e = frozen_from_message(&msg, other, OBS_LAYOUT_VERSION).expect_err("other sizes");
    assert!(format!("{e:#}").contains("shape"), "{e:#}");
}

/// The collision split is rebuilt from the shares the rollout sums (1/n once per
/// collided drone): k/n comes back bit for bit, as `EpisodeStats::finish` computes it,
/// for every k of every swarm up to 600 drones (training draws at most 100).
#[test]
fn collision_shares_give_back_the_exact_share_of_drones() {
    for n in 1..=600usize {
        let mut summed = 0.0f64;
        for k in 0..=n {
            assert_eq!(
                share_of_agents(summed, n).to_bits(),
                (k as f64 / n as f64).to_bits(),
                "{k} of {n}"
            );
            summed += 1.0 / n as f64;
        }
    }
    assert_eq!(share_of_agents(0.0, 0), 0.0);
}
