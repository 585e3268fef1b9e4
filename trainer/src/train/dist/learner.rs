//! The learner's side: a queryable answering workers (join, work, parameters,
//! results), a liveliness subscriber watching them, and [`Learner::collect`], which
//! hands out one update's chunks and gathers them (see the [module docs](super) for
//! the fault rules).

use std::collections::BTreeSet;
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::Context;
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::Wait;

use super::proto::{self, Hello, ResultReply, Welcome, WireSpec, Work, WorkReply, PROTOCOL};
use crate::train::rollout::{Collected, EpisodeSpec, Experience};

/// Name the learner uses for chunks it runs itself.
const SELF: &str = "learner";

enum ChunkState {
    Pending,
    Assigned {
        worker: String,
        since: Instant,
    },
    Done {
        exps: Vec<Experience>,
        env_s: f64,
        infer_s: f64,
    },
}

struct Chunk {
    work: Work,
    state: ChunkState,
    /// Positions of its episodes in `specs` of [`Learner::collect`].
    at: Vec<usize>,
}

struct State {
    /// The update being collected (None between collections).
    update: Option<u64>,
    version: u64,
    params: Arc<Vec<u8>>,
    chunks: Vec<Chunk>,
    finished: bool,
    alive: BTreeSet<String>,
    told_done: BTreeSet<String>,
    last_alive: Instant,
}

struct Shared {
    st: Mutex<State>,
    cv: Condvar,
    welcome: Vec<u8>,
    layout_version: u32,
    obs_dim: usize,
    prefix: String,
    log: Mutex<Option<std::fs::File>>,
    t0: Instant,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.st.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Prints an event and appends it to `workers.log`.
    fn event(&self, msg: &str) {
        let line = format!("[{:9.3} s] {msg}", self.t0.elapsed().as_secs_f64());
        eprintln!("learner: {line}");
        let mut log = self.log.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(f) = log.as_mut() {
            // The log is a record for people; training goes on if the disk is full.
            let _ = writeln!(f, "{line}").and_then(|()| f.flush());
        }
    }
}

/// How the learner serves workers.
#[derive(Debug, Clone)]
pub struct LearnerOptions {
    /// Workers to wait for before the first update (up to `timeout`).
    pub workers: usize,
    /// Episodes per chunk.
    pub chunk_episodes: usize,
    /// The session.
    pub session: wire::session::SessionOptions,
    /// Run name (key prefix `starling/train/<run>`).
    pub run: String,
    /// A chunk with no result this long after it was handed out goes to another worker;
    /// with no live worker this long, the learner runs it.
    pub timeout: Duration,
}

/// The learner's Zenoh side.
pub struct Learner {
    sh: Arc<Shared>,
    told_size: std::sync::atomic::AtomicBool,
    workers: usize,
    chunk_episodes: usize,
    timeout: Duration,
    _queryable: Queryable<()>,
    _alive: zenoh::pubsub::Subscriber<()>,
    session: zenoh::Session,
}

impl Learner {
    /// Opens the session and starts answering workers with `welcome`; events go to
    /// `log` (appended) as well as stderr.
    pub fn start(opts: &LearnerOptions, welcome: &Welcome, log: &Path) -> anyhow::Result<Self> {
        proto::check_name("--run", &opts.run)?;
        let config = opts.session.to_config()?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow::anyhow!("opening the learner's zenoh session: {e}"))?;
        let prefix = proto::prefix(&opts.run);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| format!("opening {}", log.display()))?;
        let sh = Arc::new(Shared {
            st: Mutex::new(State {
                update: None,
                version: 0,
                params: Arc::new(Vec::new()),
                chunks: Vec::new(),
                finished: false,
                alive: BTreeSet::new(),
                told_done: BTreeSet::new(),
                last_alive: Instant::now(),
            }),
            cv: Condvar::new(),
            welcome: serde_json::to_vec(welcome)?,
            layout_version: welcome.layout_version,
            obs_dim: welcome.net.obs_dim,
            prefix: prefix.clone(),
            log: Mutex::new(Some(file)),
            t0: Instant::now(),
        });
        let s2 = Arc::clone(&sh);
        let queryable = session
            .declare_queryable(format!("{prefix}/**"))
            .callback(move |q| answer(&s2, &q))
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the learner's queryable: {e}"))?;
        let s3 = Arc::clone(&sh);
        let alive_prefix = format!("{prefix}/worker/");
        let alive = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/worker/*"))
            .history(true)
            .callback(move |sample| {
                let Some(id) = sample.key_expr().as_str().strip_prefix(&alive_prefix) else {
                    return;
                };
                let id = id.to_string();
                let mut st = s3.lock();
                match sample.kind() {
                    SampleKind::Put => {
                        if st.alive.insert(id.clone()) {
                            drop(st);
                            s3.event(&format!("worker {id} is up"));
                        }
                    }
                    SampleKind::Delete => {
                        st.alive.remove(&id);
                        let u = st.update;
                        let mut lost = Vec::new();
                        for c in &mut st.chunks {
                            if matches!(&c.state, ChunkState::Assigned { worker, .. } if *worker == id)
                            {
                                c.state = ChunkState::Pending;
                                lost.push(c.work.chunk);
                            }
                        }
                        drop(st);
                        s3.cv.notify_all();
                        let what = match (u, lost.is_empty()) {
                            (Some(u), false) => format!(
                                "worker {id} left during update {u}: chunk(s) {lost:?} reassigned"
                            ),
                            _ => format!("worker {id} left"),
                        };
                        s3.event(&what);
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the liveliness subscriber: {e}"))?;
        sh.event(&format!(
            "expecting {} worker(s), {} episode(s) per chunk, on {prefix}/** (listening on {})",
            opts.workers,
            opts.chunk_episodes,
            if opts.session.listen.is_empty() {
                "the zenoh config's endpoints".to_string()
            } else {
                opts.session.listen.join(", ")
            }
        ));
        Ok(Self {
            sh,
            told_size: std::sync::atomic::AtomicBool::new(false),
            workers: opts.workers.max(1),
            chunk_episodes: opts.chunk_episodes.max(1),
            timeout: opts.timeout,
            _queryable: queryable,
            _alive: alive,
            session,
        })
    }

    /// Collects update `update`'s episodes `specs` (run with parameter message `params`
    /// of `version`) from workers, in chunks; `local` runs a chunk here when no worker
    /// can. Returns the experiences in the order of `specs` and the seconds stepping
    /// environments and in inference, summed over whoever ran the chunks.
    pub fn collect(
        &self,
        update: u64,
        version: u64,
        params: Vec<u8>,
        specs: &[EpisodeSpec],
        local: &dyn Fn(&[EpisodeSpec]) -> anyhow::Result<Collected>,
    ) -> anyhow::Result<Collected> {
        // Chunks of `chunk_episodes` episodes, the most expensive first (drones × ticks):
        // whoever asks gets the largest remaining, which balances the workers' loads;
        // the experiences go back in episode order whoever ran them.
        let mut order: Vec<usize> = (0..specs.len()).collect();
        let cost = |s: &EpisodeSpec| s.scenario.config.agents as u64 * s.scenario.max_ticks();
        order.sort_by(|a, b| cost(&specs[*b]).cmp(&cost(&specs[*a])).then(a.cmp(b)));
        let chunks: Vec<Chunk> = order
            .chunks(self.chunk_episodes.max(1))
            .enumerate()
            .map(|(c, at)| Chunk {
                work: Work {
                    update,
                    version,
                    chunk: c as u32,
                    episodes: at
                        .iter()
                        .map(|k| {
                            let s = &specs[*k];
                            WireSpec {
                                index: s.index,
                                file: s.file,
                                agents: s.scenario.config.agents,
                                world_seed: s.world_seed,
                                sample_seed: s.sample_seed,
                            }
                        })
                        .collect(),
                },
                state: ChunkState::Pending,
                at: at.to_vec(),
            })
            .collect();
        if !self
            .told_size
            .swap(true, std::sync::atomic::Ordering::Relaxed)
        {
            self.sh
                .event(&format!("parameters are {} bytes per update", params.len()));
            // Before the first update: wait (up to the timeout) for the expected workers.
            let t = Instant::now();
            loop {
                let up = self.sh.lock().alive.len();
                if up >= self.workers {
                    self.sh.event(&format!("{up} worker(s) up"));
                    break;
                }
                if t.elapsed() > self.timeout {
                    self.sh.event(&format!(
                        "only {up} of {} worker(s) up after {:.1} s: starting",
                        self.workers,
                        self.timeout.as_secs_f64()
                    ));
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        {
            let mut st = self.sh.lock();
            st.update = Some(update);
            st.version = version;
            st.params = Arc::new(params);
            st.chunks = chunks;
            if st.alive.is_empty() {
                st.last_alive = Instant::now();
            }
        }
        self.sh.cv.notify_all();
        let mut st = self.sh.lock();
        loop {
            if st
                .chunks
                .iter()
                .all(|c| matches!(c.state, ChunkState::Done { .. }))
            {
                break;
            }
            if !st.alive.is_empty() {
                st.last_alive = Instant::now();
            }
            // Overdue chunks go back to the queue.
            let mut overdue = Vec::new();
            for c in &mut st.chunks {
                if let ChunkState::Assigned { worker, since } = &c.state {
                    if worker != SELF && since.elapsed() > self.timeout {
                        overdue.push((c.work.chunk, worker.clone()));
                        c.state = ChunkState::Pending;
                    }
                }
            }
            if !overdue.is_empty() {
                drop(st);
                for (c, w) in overdue {
                    self.sh.event(&format!(
                        "update {update}: no result for chunk {c} from worker {w} within {:.1} s: reassigned",
                        self.timeout.as_secs_f64()
                    ));
                }
                st = self.sh.lock();
                continue;
            }
            // No live worker for the timeout: run a pending chunk here.
            let orphan = st.alive.is_empty() && st.last_alive.elapsed() > self.timeout;
            if let Some(k) = orphan
                .then(|| {
                    st.chunks
                        .iter()
                        .position(|c| matches!(c.state, ChunkState::Pending))
                })
                .flatten()
            {
                st.chunks[k].state = ChunkState::Assigned {
                    worker: SELF.into(),
                    since: Instant::now(),
                };
                let c = st.chunks[k].work.chunk;
                let range = index_range(&st.chunks[k].work);
                let mine: Vec<EpisodeSpec> =
                    st.chunks[k].at.iter().map(|i| specs[*i].clone()).collect();
                drop(st);
                self.sh.event(&format!(
                    "update {update}: no live worker for {:.1} s: the learner runs chunk {c} (episodes {range}) itself",
                    self.timeout.as_secs_f64()
                ));
                let (exps, env_s, infer_s) = local(&mine)?;
                st = self.sh.lock();
                if !matches!(st.chunks[k].state, ChunkState::Done { .. }) {
                    st.chunks[k].state = ChunkState::Done {
                        exps,
                        env_s,
                        infer_s,
                    };
                }
                continue;
            }
            st = self
                .sh
                .cv
                .wait_timeout(st, Duration::from_millis(100))
                .map(|(g, _)| g)
                .unwrap_or_else(|e| e.into_inner().0);
        }
        st.update = None;
        let chunks = std::mem::take(&mut st.chunks);
        drop(st);
        let mut slots: Vec<Option<Experience>> = vec![None; specs.len()];
        let (mut env, mut infer) = (0.0, 0.0);
        for c in chunks {
            if let ChunkState::Done {
                exps,
                env_s,
                infer_s,
            } = c.state
            {
                for (k, e) in c.at.iter().zip(exps) {
                    slots[*k] = Some(e);
                }
                env += env_s;
                infer += infer_s;
            }
        }
        let out: Vec<Experience> = slots.into_iter().flatten().collect();
        if out.len() != specs.len() {
            anyhow::bail!(
                "update {update}: {} of {} episodes came back",
                out.len(),
                specs.len()
            );
        }
        Ok((out, env, infer))
    }

    /// Tells workers that training is over (waiting up to 3 s for each live one to ask).
    pub fn finish(self) {
        self.sh.lock().finished = true;
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(3) {
            let st = self.sh.lock();
            if st.alive.iter().all(|w| st.told_done.contains(w)) {
                break;
            }
            drop(st);
            std::thread::sleep(Duration::from_millis(50));
        }
        self.sh.event("training over: workers told to exit");
        drop(self.session);
    }
}

/// A chunk's episode numbers, e.g. "[3, 0]".
fn index_range(w: &Work) -> String {
    let v: Vec<u64> = w.episodes.iter().map(|e| e.index).collect();
    format!("{v:?}")
}

fn reply_json<T: serde::Serialize>(q: &Query, v: &T) {
    match serde_json::to_vec(v) {
        Ok(b) => reply_bytes(q, b),
        Err(e) => reply_error(q, &format!("encoding the reply: {e}")),
    }
}

fn reply_bytes(q: &Query, b: Vec<u8>) {
    if let Err(e) = q.reply(q.key_expr().clone(), b).wait() {
        eprintln!("learner: a reply to {} failed: {e}", q.key_expr());
    }
}

fn reply_error(q: &Query, msg: &str) {
    if let Err(e) = q.reply_err(msg.to_string()).wait() {
        eprintln!("learner: an error reply to {} failed: {e}", q.key_expr());
    }
}

/// Answers one worker query.
fn answer(sh: &Shared, q: &Query) {
    let key = q.key_expr().as_str().to_string();
    let Some(rest) = key.strip_prefix(&format!("{}/", sh.prefix)) else {
        return;
    };
    let (kind, arg) = rest.split_once('/').unwrap_or((rest, ""));
    let payload: Vec<u8> = q
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    if matches!(kind, "work" | "result") {
        if let Err(e) = proto::check_name("worker", arg) {
            reply_error(q, &e.to_string());
            return;
        }
    }
    match kind {
        "join" => match check_hello(sh, arg, &payload) {
            Ok(h) => {
                sh.event(&format!(
                    "worker {} joined (build {}, layouts {:?})",
                    h.worker, h.build, h.layout_versions
                ));
                reply_bytes(q, sh.welcome.clone());
            }
            Err(e) => {
                sh.event(&format!("refused worker {arg}: {e}"));
                reply_error(q, &e);
            }
        },
        "work" => {
            let mut st = sh.lock();
            if st.finished {
                st.told_done.insert(arg.to_string());
                drop(st);
                reply_json(q, &WorkReply::Done);
                return;
            }
            let Some(update) = st.update else {
                drop(st);
                reply_json(q, &WorkReply::Wait(50));
                return;
            };
            let Some(c) = st
                .chunks
                .iter_mut()
                .find(|c| matches!(c.state, ChunkState::Pending))
            else {
                drop(st);
                reply_json(q, &WorkReply::Wait(50));
                return;
            };
            c.state = ChunkState::Assigned {
                worker: arg.to_string(),
                since: Instant::now(),
            };
            let work = c.work.clone();
            drop(st);
            sh.event(&format!(
                "update {update}: chunk {} (episodes {}) to worker {arg}",
                work.chunk,
                index_range(&work)
            ));
            reply_json(q, &WorkReply::Work(work));
        }
        "params" => {
            let st = sh.lock();
            match arg.parse::<u64>() {
                Ok(v) if v == st.version && st.update.is_some() => {
                    let p = Arc::clone(&st.params);
                    drop(st);
                    reply_bytes(q, p.as_ref().clone());
                }
                _ => {
                    let msg = format!(
                        "parameters `{arg}` are not current (version {}{})",
                        st.version,
                        if st.update.is_some() {
                            ""
                        } else {
                            ", between updates"
                        }
                    );
                    drop(st);
                    reply_error(q, &msg);
                }
            }
        }
        "result" => {
            let r = take_result(sh, arg, &payload);
            if !r.accepted {
                sh.event(&format!("dropped a result from worker {arg}: {}", r.note));
            }
            reply_json(q, &r);
        }
        other => reply_error(
            q,
            &format!("unknown request `{other}` (join, work, params, result)"),
        ),
    }
}

fn check_hello(sh: &Shared, arg: &str, payload: &[u8]) -> Result<Hello, String> {
    let h: Hello = serde_json::from_slice(payload).map_err(|e| format!("not a hello: {e}"))?;
    if h.worker != arg {
        return Err(format!("hello from `{}` on the key of `{arg}`", h.worker));
    }
    proto::check_name("worker", &h.worker).map_err(|e| e.to_string())?;
    if h.protocol != PROTOCOL {
        return Err(format!(
            "worker {} speaks rollout protocol {}, this learner {PROTOCOL}: run the same Starling version on both",
            h.worker, h.protocol
        ));
    }
    if !h.layout_versions.contains(&sh.layout_version) {
        return Err(format!(
            "worker {} writes observation layouts {:?}, the policy reads layout {}: its build cannot produce this policy's observations",
            h.worker, h.layout_versions, sh.layout_version
        ));
    }
    Ok(h)
}

fn take_result(sh: &Shared, worker: &str, payload: &[u8]) -> ResultReply {
    let no = |note: String| ResultReply {
        accepted: false,
        note,
    };
    let h = match proto::decode_header(payload) {
        Ok(h) => h,
        Err(e) => return no(format!("bad trajectory message: {e}")),
    };
    {
        let st = sh.lock();
        if st.update != Some(h.update) || st.version != h.version {
            return no(format!(
                "stale: update {} with parameters {}, the learner is at {} with parameters {}",
                h.update,
                h.version,
                st.update
                    .map_or("no update".into(), |u| format!("update {u}")),
                st.version
            ));
        }
    }
    if h.obs_dim as usize != sh.obs_dim {
        return no(format!(
            "observation length {}, the policy's is {}",
            h.obs_dim, sh.obs_dim
        ));
    }
    // Decode outside the lock (a message can be tens of MB).
    let (h, exps) = match proto::decode_trajectories(payload) {
        Ok(x) => x,
        Err(e) => return no(format!("bad trajectory message: {e}")),
    };
    let mut st = sh.lock();
    if st.update != Some(h.update) || st.version != h.version {
        return no("stale: the update ended while it was decoded".into());
    }
    let Some(c) = st.chunks.get_mut(h.chunk as usize) else {
        return no(format!("no chunk {} in update {}", h.chunk, h.update));
    };
    if matches!(c.state, ChunkState::Done { .. }) {
        return no(format!("chunk {} is already complete", h.chunk));
    }
    let want: Vec<(u64, u32)> = c
        .work
        .episodes
        .iter()
        .map(|e| (e.index, e.agents as u32))
        .collect();
    let got: Vec<(u64, u32)> = exps.iter().map(|e| (e.index, e.agents)).collect();
    if want != got {
        return no(format!(
            "chunk {}: episodes (number, drones) {got:?}, expected {want:?}",
            h.chunk
        ));
    }
    let samples: usize = exps.iter().map(Experience::len).sum();
    c.state = ChunkState::Done {
        exps,
        env_s: h.env_s,
        infer_s: h.infer_s,
    };
    drop(st);
    sh.cv.notify_all();
    sh.event(&format!(
        "update {}: chunk {} from worker {worker} ({samples} samples, {} bytes)",
        h.update,
        h.chunk,
        payload.len()
    ));
    ResultReply {
        accepted: true,
        note: format!("chunk {} of update {} taken", h.chunk, h.update),
    }
}
