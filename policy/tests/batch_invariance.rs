//! The rollout's inference ([`RolloutNet`]: the actor's means and the pooled critic's
//! values on plain numbers) gives each row the same bits whatever else is in the batch:
//! the same swarm alone, among other swarms of other sizes, first or last. Distributed
//! training relies on it (`trainer worker` collects a share of an update's episodes in
//! batches of its own and must give exactly the samples in-process training gives).
//! Candle's forward pass does not have this property (gemm picks kernels by shape);
//! the plain one agrees with it to 1e-5.

use candle_core::{Device, Tensor};
use flock::rng::Rng;
use policy::net::{ActorCritic, Groups, NetConfig};
use policy::plain::RolloutNet;

fn rows(rng: &mut Rng, n: usize, d: usize) -> Vec<f32> {
    (0..n * d).map(|_| (rng.normal() * 1.5) as f32).collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|f| f.to_bits()).collect()
}

#[test]
fn each_swarm_s_outputs_do_not_depend_on_the_rest_of_the_batch() {
    for (d, hidden) in [(61usize, 64usize), (107, 64), (107, 128)] {
        let mut cfg = NetConfig::new(d);
        cfg.hidden = hidden;
        cfg.embed = hidden;
        let net = ActorCritic::new(cfg, 11).expect("net");
        let plain = RolloutNet::of(&net).expect("plain net");
        let mut rng = Rng::new(5);
        // 1–4 rows and ≥ 100 rows are where gemm changes kernels.
        let sizes = [1usize, 7, 50, 23, 100, 3, 64, 17, 2, 130];
        let swarms: Vec<Vec<f32>> = sizes.iter().map(|n| rows(&mut rng, *n, d)).collect();
        let alone: Vec<(Vec<u32>, Vec<u32>)> = swarms
            .iter()
            .zip(&sizes)
            .map(|(x, n)| {
                (
                    bits(&plain.actor_means(x)),
                    bits(&plain.values(x, &vec![0; *n], 1)),
                )
            })
            .collect();
        for order in [
            (0..sizes.len()).collect::<Vec<_>>(),
            (0..sizes.len()).rev().collect(),
        ] {
            let mut x = Vec::new();
            let mut group = Vec::new();
            for (g, &s) in order.iter().enumerate() {
                x.extend_from_slice(&swarms[s]);
                group.extend(std::iter::repeat_n(g as u32, sizes[s]));
            }
            let mu = bits(&plain.actor_means(&x));
            let v = bits(&plain.values(&x, &group, order.len()));
            let mut at = 0;
            for &s in &order {
                let n = sizes[s];
                assert_eq!(
                    &mu[at * 3..(at + n) * 3],
                    &alone[s].0[..],
                    "actor, swarm {s} (d {d}, hidden {hidden}, at row {at})"
                );
                assert_eq!(
                    &v[at..at + n],
                    &alone[s].1[..],
                    "critic, swarm {s} (d {d}, hidden {hidden}, at row {at})"
                );
                at += n;
            }
        }
    }
}

/// |plain − candle| ≤ 1e-5 · max(|candle|, 1), as for the evaluation's plain actor.
fn close(plain: f32, candle: f32) -> bool {
    (plain - candle).abs() <= 1e-5 * candle.abs().max(1.0)
}

#[test]
fn plain_outputs_agree_with_candle() {
    let d = 90;
    let net = ActorCritic::new(NetConfig::new(d), 3).expect("net");
    let plain = RolloutNet::of(&net).expect("plain net");
    let mut rng = Rng::new(9);
    let n = 57;
    let x = rows(&mut rng, n, d);
    let ids: Vec<u64> = (0..n as u64).map(|r| r % 3).collect();
    let groups = Groups::from_ids(&ids);
    let xt = Tensor::from_vec(x.clone(), (n, d), &Device::Cpu).expect("tensor");
    let mu: Vec<f32> = net
        .actor_mean(&xt)
        .expect("actor")
        .flatten_all()
        .and_then(|t| t.to_vec1())
        .expect("actor values");
    let v: Vec<f32> = net
        .values(&xt, &groups)
        .and_then(|t| Ok(t.to_vec1()?))
        .expect("critic");
    let dense: Vec<u32> = groups.sample_group.clone();
    for (p, c) in plain.actor_means(&x).iter().zip(&mu) {
        assert!(close(*p, *c), "actor: plain {p} vs candle {c}");
    }
    for (p, c) in plain.values(&x, &dense, groups.count).iter().zip(&v) {
        assert!(close(*p, *c), "critic: plain {p} vs candle {c}");
    }
}
