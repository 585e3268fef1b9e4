//! The replay buffer: swarm-steps, sized in agent transitions, sampled uniformly.
//!
//! The critic pools over the drones of a swarm-step (one environment at one
//! decision), so a swarm-step is stored whole: every drone that was flying at the
//! decision, with its raw observation, the action flown, the decision reward, the
//! next raw observation and its done flag. Observations are stored raw and
//! normalised when sampled, with the statistics of that moment.
//!
//! Capacity is in agent transitions (drones × swarm-steps): pushing a swarm-step
//! evicts the oldest swarm-steps while the total exceeds the capacity (a single
//! swarm-step larger than the capacity is kept alone). Sampling draws swarm-steps
//! uniformly with replacement until the minibatch holds at least the asked number
//! of transitions, so every stored transition is equally likely to be in it.
//!
//! On disk (`replay.bin`, written atomically, size and FNV-1a 64 in the train
//! state): `STRLRPL1`, u32 D, u64 capacity, u64 swarm-steps, then per swarm-step
//! u32 n, n·D f32 observations, 3n f32 actions, n f32 rewards, n u8 done, n·D f32
//! next observations; little-endian.

use std::collections::VecDeque;
use std::path::Path;

use anyhow::{bail, Context};
use flock::rng::Rng;
use policy::checkpoint::fnv64;

use super::critic::ACT;

const MAGIC: &[u8; 8] = b"STRLRPL1";

/// One swarm-step: n drones of one environment at one decision.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SwarmStep {
    /// Raw observations (n × D).
    pub obs: Vec<f32>,
    /// Actions flown (n × 3, units of v_max, in [−1, 1]).
    pub actions: Vec<f32>,
    /// Decision rewards (n).
    pub rewards: Vec<f32>,
    /// Terminal (arrived or collided) after the decision (n); a timeout is not.
    pub done: Vec<bool>,
    /// Raw observations after the decision (n × D; unused where done).
    pub next_obs: Vec<f32>,
}

impl SwarmStep {
    /// Drones in it.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether it has no drone.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

/// Swarm-steps, oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// Capacity in agent transitions.
    pub capacity: usize,
    /// Observation length D.
    pub obs_dim: usize,
    steps: VecDeque<SwarmStep>,
    transitions: usize,
}

impl Replay {
    /// An empty buffer.
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            obs_dim,
            steps: VecDeque::new(),
            transitions: 0,
        }
    }

    /// Agent transitions stored.
    pub fn transitions(&self) -> usize {
        self.transitions
    }

    /// Swarm-steps stored.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Swarm-step `k` (0 = oldest).
    pub fn get(&self, k: usize) -> &SwarmStep {
        &self.steps[k]
    }

    /// Appends a swarm-step (empty ones are dropped), evicting the oldest while
    /// the total exceeds the capacity.
    pub fn push(&mut self, s: SwarmStep) {
        if s.is_empty() {
            return;
        }
        self.transitions += s.len();
        self.steps.push_back(s);
        while self.transitions > self.capacity && self.steps.len() > 1 {
            if let Some(old) = self.steps.pop_front() {
                self.transitions -= old.len();
            }
        }
    }

    /// Swarm-step indices drawn uniformly (with replacement) until they hold at
    /// least `rows` transitions; empty if the buffer is.
    pub fn sample(&self, rng: &mut Rng, rows: usize) -> Vec<usize> {
        let mut out = Vec::new();
        if self.is_empty() {
            return out;
        }
        let mut total = 0;
        while total < rows.max(1) {
            let k = rng.below(self.len());
            total += self.steps[k].len();
            out.push(k);
        }
        out
    }

    /// Stages the buffer for `path` (`policy::checkpoint::stage_atomic`: the train
    /// state's save renames it in); returns (bytes, checksum).
    pub fn save(&self, path: &Path) -> anyhow::Result<(u64, String)> {
        let d = self.obs_dim;
        let mut b: Vec<u8> =
            Vec::with_capacity(28 + self.transitions * ((2 * d + ACT + 1) * 4 + 1));
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&(d as u32).to_le_bytes());
        b.extend_from_slice(&(self.capacity as u64).to_le_bytes());
        b.extend_from_slice(&(self.steps.len() as u64).to_le_bytes());
        let f32s = |b: &mut Vec<u8>, v: &[f32]| {
            for x in v {
                b.extend_from_slice(&x.to_le_bytes());
            }
        };
        for s in &self.steps {
            b.extend_from_slice(&(s.len() as u32).to_le_bytes());
            f32s(&mut b, &s.obs);
            f32s(&mut b, &s.actions);
            f32s(&mut b, &s.rewards);
            b.extend(s.done.iter().map(|d| u8::from(*d)));
            f32s(&mut b, &s.next_obs);
        }
        policy::checkpoint::stage_atomic(path, &b)?;
        Ok((b.len() as u64, fnv64(&b)))
    }

    /// Reads a buffer written by [`Replay::save`], checking size, checksum and
    /// structure.
    pub fn load(path: &Path, bytes: u64, fnv: &str) -> anyhow::Result<Self> {
        // The size and checksum the train state recorded; the staging file when a
        // save was killed before renaming it in.
        let data = policy::checkpoint::read_checked(path, bytes, fnv)
            .with_context(|| format!("{}: torn or corrupt write", path.display()))?;
        let bad = || anyhow::anyhow!("{}: not a replay buffer (truncated)", path.display());
        let mut at = 0usize;
        let mut take = |n: usize| -> anyhow::Result<&[u8]> {
            let s = data.get(at..at + n).ok_or_else(bad)?;
            at += n;
            Ok(s)
        };
        if take(8)? != MAGIC {
            bail!("{}: not a replay buffer (magic)", path.display());
        }
        let u32_of = |s: &[u8]| u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize;
        let u64_of = |s: &[u8]| {
            let mut a = [0u8; 8];
            a.copy_from_slice(s);
            u64::from_le_bytes(a) as usize
        };
        let d = u32_of(take(4)?);
        let capacity = u64_of(take(8)?);
        let count = u64_of(take(8)?);
        let mut r = Self::new(capacity, d);
        let f32s = |s: &[u8]| -> Vec<f32> {
            s.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        for _ in 0..count {
            let n = u32_of(take(4)?);
            let s = SwarmStep {
                obs: f32s(take(n * d * 4)?),
                actions: f32s(take(n * ACT * 4)?),
                rewards: f32s(take(n * 4)?),
                done: take(n)?.iter().map(|x| *x != 0).collect(),
                next_obs: f32s(take(n * d * 4)?),
            };
            r.transitions += s.len();
            r.steps.push_back(s);
        }
        if at != data.len() {
            bail!(
                "{}: trailing bytes after the last swarm-step",
                path.display()
            );
        }
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(n: usize, tag: f32) -> SwarmStep {
        SwarmStep {
            obs: vec![tag; n * 2],
            actions: vec![tag; n * 3],
            rewards: vec![tag; n],
            done: (0..n).map(|k| k % 2 == 0).collect(),
            next_obs: vec![tag + 0.5; n * 2],
        }
    }

    #[test]
    fn sampled_indices_are_in_bounds_and_cover_the_batch() {
        let mut r = Replay::new(1000, 2);
        let mut rng = Rng::new(1);
        assert!(r.sample(&mut rng, 10).is_empty());
        for k in 0..37 {
            r.push(step(1 + k % 4, k as f32));
        }
        let mut seen = vec![false; r.len()];
        for _ in 0..500 {
            let idx = r.sample(&mut rng, 16);
            let rows: usize = idx.iter().map(|k| r.get(*k).len()).sum();
            assert!(rows >= 16, "{rows}");
            // Stops as soon as it has enough: without the last draw it would not.
            let last = r.get(idx[idx.len() - 1]).len();
            assert!(rows - last < 16);
            for k in idx {
                assert!(k < r.len());
                seen[k] = true;
            }
        }
        assert!(seen.iter().all(|s| *s), "every swarm-step gets sampled");
    }

    #[test]
    fn wrap_around_evicts_the_oldest_and_counts_transitions() {
        // Capacity 10 transitions; swarm-steps of 3 drones tagged 0, 1, 2, ...
        let mut r = Replay::new(10, 2);
        for k in 0..3 {
            r.push(step(3, k as f32));
        }
        assert_eq!((r.len(), r.transitions()), (3, 9));
        r.push(step(3, 3.0)); // 12 > 10: the oldest (tag 0) goes.
        assert_eq!((r.len(), r.transitions()), (3, 9));
        assert_eq!(r.get(0).rewards[0], 1.0);
        assert_eq!(r.get(2).rewards[0], 3.0);
        r.push(step(1, 4.0)); // 10: nothing goes.
        assert_eq!((r.len(), r.transitions()), (4, 10));
        r.push(step(5, 5.0)); // 15: tags 1 and 2 go → 3 + 1 + 5 = 9.
        assert_eq!((r.len(), r.transitions()), (3, 9));
        let tags: Vec<f32> = (0..r.len()).map(|k| r.get(k).rewards[0]).collect();
        assert_eq!(tags, vec![3.0, 4.0, 5.0]);
        // Larger than the capacity on its own: kept alone.
        r.push(step(12, 6.0));
        assert_eq!((r.len(), r.transitions()), (1, 12));
        r.push(SwarmStep::default());
        assert_eq!(r.len(), 1);
    }

    #[test]
    fn save_and_load_round_trip_and_reject_corruption() {
        let mut r = Replay::new(50, 2);
        for k in 0..9 {
            r.push(step(1 + k % 3, k as f32 * 1.25));
        }
        let dir = std::env::temp_dir().join(format!("replay-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("replay.bin");
        let (bytes, sum) = r.save(&p).expect("save");
        // Staged: read through the staging file until it is renamed in.
        assert!(!p.exists());
        let back = Replay::load(&p, bytes, &sum).expect("load staged");
        assert_eq!(back, r);
        policy::checkpoint::commit_pending(&p).expect("commit");
        let back = Replay::load(&p, bytes, &sum).expect("load");
        assert_eq!(back, r);
        let mut data = std::fs::read(&p).expect("read");
        data[40] ^= 1;
        std::fs::write(&p, &data).expect("write");
        let e = Replay::load(&p, bytes, &sum)
            .expect_err("corrupt")
            .to_string();
        assert!(e.contains("corrupt"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
