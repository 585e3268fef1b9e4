//! `trainer worker`: a rollout worker. It joins a learner, then asks for work until
//! told training is over: each share of an update's episodes is run with that
//! update's parameters (fetched once per version) by the same code as in-process
//! training, and the trajectories go back in [`super::proto`]'s binary layout.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use flock::scenario::Scenario;
use zenoh::Wait;

use super::proto::{self, Hello, ResultReply, Welcome, WorkReply, PROTOCOL};
use crate::train::ppo::Hyper;
use crate::train::rollout::{self, EpisodeSpec, Frozen};

/// Arguments of `trainer worker`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorkerArgs {
    /// The learner's endpoint (its `--listen`), e.g. `tcp/127.0.0.1:7460`; repeatable.
    #[arg(long)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 configuration file to start from (TLS, routers; see the README).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Run name: the learner's `--run`.
    #[arg(long, default_value = "default")]
    pub run: String,
    /// This worker's name (default `worker-<pid>`); unique among a run's workers.
    #[arg(long)]
    pub id: Option<String>,
    /// Threads stepping environments.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Give up when the learner has not answered for this many seconds.
    #[arg(long, default_value_t = 60.0)]
    pub timeout_s: f64,
}

/// One query; `Ok(None)` when nobody answered, `Err` for an error reply.
fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
) -> anyhow::Result<Option<Vec<u8>>> {
    let mut get = session.get(key).timeout(timeout);
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = get
        .wait()
        .map_err(|e| anyhow::anyhow!("query {key}: {e}"))?;
    if let Ok(reply) = replies.recv() {
        return match reply.result() {
            Ok(s) => Ok(Some(s.payload().to_bytes().into_owned())),
            Err(e) => bail!("{}", String::from_utf8_lossy(&e.payload().to_bytes())),
        };
    }
    Ok(None)
}

/// The scenario files of a welcome, parsed as the learner resolved them.
fn scenarios(w: &Welcome) -> anyhow::Result<Vec<Scenario>> {
    let mut out = Vec::new();
    for s in &w.scenarios {
        let sc = Scenario::parse_with_airframe(&s.toml, &s.airframe, Path::new(&s.file))
            .map_err(anyhow::Error::new)
            .with_context(|| format!("the learner's scenario {}", s.file))?;
        let len = crate::train::common::layout(&sc, w.layout_version)?.len();
        if len != w.net.obs_dim {
            bail!(
                "mismatched policy layout: the learner's scenario {} gives {len} observation entries in layout {} with this build, the policy reads {}",
                s.file,
                w.layout_version,
                w.net.obs_dim
            );
        }
        out.push(sc);
    }
    Ok(out)
}

/// Runs `trainer worker` until the learner says training is over.
pub fn run(a: &WorkerArgs) -> anyhow::Result<()> {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    proto::check_name("--run", &a.run)?;
    let id =
        a.id.clone()
            .unwrap_or_else(|| format!("worker-{}", std::process::id()));
    proto::check_name("--id", &id)?;
    if a.connect.is_empty() && a.zenoh_config.is_none() {
        bail!("give the learner's endpoint with --connect (or a --zenoh-config that connects)");
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.max(1))
        .build()
        .context("building the environment thread pool")?;
    let opts = wire::session::SessionOptions {
        mode: wire::session::Mode::Peer,
        listen: Vec::new(),
        connect: a.connect.clone(),
        config_file: a.zenoh_config.clone(),
    };
    let session = zenoh::open(opts.to_config()?)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the worker's zenoh session: {e}"))?;
    let p = proto::prefix(&a.run);
    let patience = Duration::from_secs_f64(a.timeout_s.max(1.0));
    let hello = Hello {
        protocol: PROTOCOL,
        worker: id.clone(),
        layout_versions: flock::obs::SUPPORTED_LAYOUT_VERSIONS.to_vec(),
        build: env!("CARGO_PKG_VERSION").to_string(),
    };
    // Join (the learner may not be up yet, or its queryable not yet known here).
    let t = Instant::now();
    let welcome: Welcome = loop {
        let r = ask(
            &session,
            &format!("{p}/join/{id}"),
            Some(serde_json::to_vec(&hello)?),
            Duration::from_secs(5),
        )
        .map_err(|e| anyhow::anyhow!("the learner refused worker {id}: {e}"))?;
        if let Some(b) = r {
            break serde_json::from_slice(&b).context("the learner's welcome")?;
        }
        if t.elapsed() > patience {
            bail!(
                "no learner answered on {p} within {:.0} s (endpoints {:?})",
                patience.as_secs_f64(),
                a.connect
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let files = scenarios(&welcome)?;
    let h = Hyper {
        action_repeat: welcome.action_repeat,
        action_smoothing: welcome.action_smoothing,
        ..Hyper::default()
    };
    let _token = session
        .liveliness()
        .declare_token(format!("{p}/worker/{id}"))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the liveliness token: {e}"))?;
    eprintln!(
        "worker {id}: joined {p} ({} scenario file(s), observation length {})",
        files.len(),
        welcome.net.obs_dim
    );
    let mut cache: HashMap<(u32, usize), Arc<Scenario>> = HashMap::new();
    let mut frozen: Option<(u64, Frozen)> = None;
    let mut heard = Instant::now();
    loop {
        let reply = ask(
            &session,
            &format!("{p}/work/{id}"),
            None,
            Duration::from_secs(10),
        )?;
        let Some(bytes) = reply else {
            if heard.elapsed() > patience {
                bail!(
                    "the learner on {p} has not answered for {:.0} s",
                    patience.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(200));
            continue;
        };
        heard = Instant::now();
        let work = match serde_json::from_slice::<WorkReply>(&bytes).context("a work reply")? {
            WorkReply::Done => {
                eprintln!("worker {id}: training is over");
                return Ok(());
            }
            WorkReply::Wait(ms) => {
                std::thread::sleep(Duration::from_millis(ms.clamp(1, 5000)));
                continue;
            }
            WorkReply::Work(w) => w,
        };
        if frozen.as_ref().map(|f| f.0) != Some(work.version) {
            let key = format!("{p}/params/{}", work.version);
            match ask(&session, &key, None, Duration::from_secs(30)) {
                Ok(Some(b)) => {
                    let f = super::frozen_from_message(&b, welcome.net, welcome.layout_version)?;
                    if f.0 != work.version {
                        bail!("asked for parameters {}, got {}", work.version, f.0);
                    }
                    frozen = Some(f);
                }
                // Stale by now, or no answer: ask for work again.
                Ok(None) | Err(_) => continue,
            }
        }
        let Some((_, policy)) = frozen.as_ref() else {
            continue;
        };
        let mut specs = Vec::with_capacity(work.episodes.len());
        for e in &work.episodes {
            let Some(base) = files.get(e.file as usize) else {
                bail!("work for scenario file {} of {}", e.file, files.len());
            };
            let sc = match cache.get(&(e.file, e.agents)) {
                Some(s) => Arc::clone(s),
                None => {
                    let s = Arc::new(
                        base.with_agents(e.agents)
                            .map_err(|err| anyhow::anyhow!("{} drones: {err}", e.agents))?,
                    );
                    cache.insert((e.file, e.agents), Arc::clone(&s));
                    s
                }
            };
            specs.push(EpisodeSpec {
                index: e.index,
                file: e.file,
                scenario: sc,
                world_seed: e.world_seed,
                sample_seed: e.sample_seed,
            });
        }
        eprintln!(
            "worker {id}: update {} chunk {}: running {} episode(s) with parameters {}",
            work.update,
            work.chunk,
            specs.len(),
            work.version
        );
        let t0 = Instant::now();
        let (exps, env_s, infer_s) =
            rollout::run_episodes(policy, &specs, &h, welcome.v_max_m_s, &pool)?;
        let header = proto::TrajHeader {
            update: work.update,
            version: work.version,
            chunk: work.chunk,
            obs_dim: welcome.net.obs_dim as u32,
            episodes: exps.len() as u32,
            env_s,
            infer_s,
        };
        let samples: usize = exps.iter().map(rollout::Experience::len).sum();
        let msg = proto::encode_trajectories(&header, &exps);
        let bytes = msg.len();
        let r = ask(
            &session,
            &format!("{p}/result/{id}"),
            Some(msg),
            Duration::from_secs(60),
        )?;
        let note = match r {
            Some(b) => {
                let r: ResultReply = serde_json::from_slice(&b).context("a result reply")?;
                format!(
                    "{} ({})",
                    if r.accepted { "taken" } else { "dropped" },
                    r.note
                )
            }
            None => "no answer".into(),
        };
        eprintln!(
            "worker {id}: update {} chunk {}: {} episodes, {samples} samples, {bytes} bytes in {:.2} s: {note}",
            work.update,
            work.chunk,
            exps.len(),
            t0.elapsed().as_secs_f64()
        );
    }
}
