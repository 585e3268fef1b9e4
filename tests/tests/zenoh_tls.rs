//! A locked-down deployment: mutual TLS with a certificate per process, made here with
//! rcgen (nothing committed), and zenoh access control on the router (`sim-server
//! --mode router --zenoh-acl`, `wire::lockdown`): the agent of drone i shows a certificate
//! with common name `agent-<i>` and may put only on its own setpoint key.
//!
//! - A correct deployment flies as before: lockstep over TLS with the ACL gives exactly
//!   what `trainer eval` gives.
//! - A client without a certificate, or with one from another CA, gets nothing: its
//!   session does not open, or it hears nothing of the swarm.
//! - A client with agent 3's certificate hears the clock (it is connected and may read)
//!   but its setpoints for drone 4, tagged with the right ticks, never arrive: the run is
//!   unchanged. Without `--zenoh-acl` the same attack moves drone 4 (so the first
//!   assertion can fail).

use std::net::{IpAddr, Ipv4Addr};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair, SanType};
use starling_tests::{bin, fresh_dir, root, run_bounded};
use wire::{ClockMsg, ClockPhase, Keys, SetpointKindMsg, SetpointMsg, WireMsg, YawMsg};

const LIMIT: Duration = Duration::from_secs(300);
const AGENTS: u32 = 5;

/// A certificate authority and the certificates it signs, written as PEM files.
struct Pki {
    dir: PathBuf,
    ca: CertifiedIssuer<'static, KeyPair>,
}

impl Pki {
    fn new(dir: &Path, name: &str) -> Pki {
        let mut p = CertificateParams::new(Vec::<String>::new()).expect("CA params");
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.distinguished_name.push(DnType::CommonName, name);
        let key = KeyPair::generate().expect("CA key");
        let ca = CertifiedIssuer::self_signed(p, key).expect("CA certificate");
        std::fs::write(dir.join(format!("{name}.pem")), ca.pem()).expect("CA file");
        Pki {
            dir: dir.to_path_buf(),
            ca,
        }
    }

    fn ca_file(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.pem"))
    }

    /// A certificate with common name `cn` for 127.0.0.1 and localhost; returns
    /// (certificate, key) files named `file`.
    fn issue(&self, cn: &str, file: &str) -> (PathBuf, PathBuf) {
        let mut p = CertificateParams::new(vec!["localhost".to_string()]).expect("params");
        p.subject_alt_names
            .push(SanType::IpAddress(IpAddr::V4(Ipv4Addr::LOCALHOST)));
        p.distinguished_name.push(DnType::CommonName, cn);
        let key = KeyPair::generate().expect("key");
        let cert = p.signed_by(&key, &self.ca).expect("certificate");
        let (c, k) = (
            self.dir.join(format!("{file}.pem")),
            self.dir.join(format!("{file}-key.pem")),
        );
        std::fs::write(&c, cert.pem()).expect("certificate file");
        std::fs::write(&k, key.serialize_pem()).expect("key file");
        (c, k)
    }
}

fn json_path(p: &Path) -> String {
    serde_json::to_string(&p.display().to_string()).expect("path as JSON")
}

/// The router's file: mutual TLS with `cert`, trusting `ca`, scouting off.
fn router_config(dir: &Path, ca: &Path, cert: &(PathBuf, PathBuf)) -> PathBuf {
    let text = format!(
        r#"{{
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  transport: {{ link: {{ tls: {{
    root_ca_certificate: {},
    listen_certificate: {},
    listen_private_key: {},
    enable_mtls: true,
  }} }} }},
}}"#,
        json_path(ca),
        json_path(&cert.0),
        json_path(&cert.1)
    );
    let f = dir.join("router.json5");
    std::fs::write(&f, text).expect("router config");
    f
}

/// A connecting process's zenoh config: trusts `ca`, shows `cert` (none: no client
/// certificate), connects to `endpoint`, scouting off; gives up after `give_up_ms`.
fn client_config(
    ca: &Path,
    cert: Option<&(PathBuf, PathBuf)>,
    endpoint: &str,
    mode: &str,
    give_up_ms: i64,
) -> String {
    let client = match cert {
        Some((c, k)) => format!(
            "enable_mtls: true, connect_certificate: {}, connect_private_key: {},",
            json_path(c),
            json_path(k)
        ),
        None => String::new(),
    };
    let exit = give_up_ms >= 0;
    format!(
        r#"{{
  mode: "{mode}",
  connect: {{ endpoints: ["{endpoint}"],
    timeout_ms: {{ router: {give_up_ms}, peer: {give_up_ms}, client: {give_up_ms} }},
    exit_on_failure: {{ router: {exit}, peer: {exit}, client: {exit} }},
    retry: {{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }} }},
  listen: {{ endpoints: [] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  transport: {{ link: {{ tls: {{ root_ca_certificate: {}, {client} }} }} }},
}}"#,
        json_path(ca)
    )
}

/// Everything a run needs: the PKI, the router file and one file per agent.
struct Deployment {
    dir: PathBuf,
    endpoint: String,
    router: PathBuf,
    ca: PathBuf,
    rogue_ca: Pki,
}

fn deployment(name: &str) -> Deployment {
    let dir = fresh_dir("zenoh-tls", name);
    let pki = Pki::new(&dir, "starling-ca");
    let ca = pki.ca_file("starling-ca");
    let router_cert = pki.issue("sim-server", "sim-server");
    let router = router_config(&dir, &ca, &router_cert);
    let endpoint = format!("tls/127.0.0.1:{}", wire::free_tcp_port());
    for i in 0..AGENTS {
        let cert = pki.issue(&wire::lockdown::agent_common_name(i), &format!("agent-{i}"));
        std::fs::write(
            dir.join(format!("agent-{i}.json5")),
            client_config(&ca, Some(&cert), &endpoint, "peer", -1),
        )
        .expect("agent config");
    }
    let rogue_ca = Pki::new(&dir, "rogue-ca");
    Deployment {
        dir,
        endpoint,
        router,
        ca,
        rogue_ca,
    }
}

/// The scenario, seed and episode every run here flies (`trainer eval` takes the same).
const COMMON: &[&str] = &[
    "--scenario",
    "configs/scenarios/obstacles-5.toml",
    "--episodes",
    "1",
    "--seed",
    "4",
    "--agents",
    "5",
];

fn sim_command(d: &Deployment, swarm: &str, acl: bool, out: &Path) -> Command {
    bin("agent", "agent");
    let mut sim = Command::new(bin("sim-server", "sim-server"));
    sim.current_dir(root())
        .args(COMMON)
        .args(["--spawn-agents", "--controller", "vasarhelyi", "--lockstep"])
        // Slow enough for the test's own clients to join while it flies.
        .args(["--max-speed", "4", "--json", "--swarm", swarm])
        .args(["--agent-timeout-s", "30", "--mode", "router"])
        .args(["--listen", &d.endpoint])
        .arg("--zenoh-config")
        .arg(&d.router)
        .arg("--agent-zenoh-config")
        .arg(d.dir.join("agent-{id}.json5"))
        .arg("--out")
        .arg(out);
    if acl {
        sim.arg("--zenoh-acl");
    }
    sim
}

fn eval_reference(dir: &Path) -> PathBuf {
    let out = dir.join("eval");
    let mut eval = Command::new(bin("trainer", "trainer"));
    eval.current_dir(root())
        .arg("eval")
        .args(COMMON)
        .args(["--controller", "vasarhelyi", "--json", "--out"])
        .arg(&out);
    let o = run_bounded(eval, LIMIT);
    assert!(
        o.status.success(),
        "trainer eval: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

fn sim_json(o: &std::process::Output) -> serde_json::Value {
    assert!(
        o.status.success(),
        "sim-server failed ({}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).expect("one JSON object")
}

fn read(dir: &Path, f: &str) -> String {
    std::fs::read_to_string(dir.join(f))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

async fn open(config: String) -> zenoh::Result<zenoh::Session> {
    let c = zenoh::Config::from_json5(&config)?;
    zenoh::open(c).await
}

/// What the attacker with agent 3's certificate saw and did.
struct Attack {
    clocks_heard: u64,
    setpoints_sent: u64,
}

/// Connects with agent 3's certificate and answers every running clock with a setpoint
/// for drone 4 (straight down at 3 m/s) tagged with that tick, until the sim shuts down
/// or its process has ended (`done`).
async fn attack_drone_4(d: &Deployment, swarm: &str, done: &AtomicBool) -> Attack {
    let cert = (d.dir.join("agent-3.pem"), d.dir.join("agent-3-key.pem"));
    let session = tokio::time::timeout(
        Duration::from_secs(30),
        open(client_config(
            &d.ca,
            Some(&cert),
            &d.endpoint,
            "client",
            20_000,
        )),
    )
    .await
    .expect("agent 3's certificate opens a session within 30 s")
    .expect("agent 3's certificate opens a session");
    eprintln!("attacker connected");
    let keys = Keys::new(wire::DEFAULT_PREFIX, swarm).expect("keys");
    let clocks = Arc::new(AtomicU64::new(0));
    let sent = Arc::new(AtomicU64::new(0));
    let sub = session
        .declare_subscriber(keys.clock())
        .with(fifo())
        .await
        .expect("subscribing to the clock");
    let key4 = keys.setpoint(4);
    while !done.load(Ordering::Relaxed) {
        let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await
        else {
            continue;
        };
        let Ok(c) = ClockMsg::decode(&sample.payload().to_bytes()) else {
            continue;
        };
        clocks.fetch_add(1, Ordering::Relaxed);
        match c.phase {
            ClockPhase::Shutdown => break,
            ClockPhase::EpisodeEnd => continue,
            ClockPhase::Running => {}
        }
        let m = SetpointMsg {
            episode: c.episode,
            tick: c.tick,
            id: 4,
            setpoint: SetpointKindMsg::Velocity {
                velocity_enu_m_s: [0.0, 0.0, -3.0],
                yaw: YawMsg::FollowVelocity,
            },
        };
        if session
            .put(key4.clone(), m.to_bytes())
            .encoding(wire::encoding())
            .await
            .is_ok()
        {
            sent.fetch_add(1, Ordering::Relaxed);
        }
    }
    eprintln!("attacker done");
    let _ = tokio::time::timeout(Duration::from_secs(5), session.close()).await;
    Attack {
        clocks_heard: clocks.load(Ordering::Relaxed),
        setpoints_sent: sent.load(Ordering::Relaxed),
    }
}

fn fifo() -> zenoh::handlers::FifoChannel {
    zenoh::handlers::FifoChannel::new(4096)
}

/// A client that must not get in: its session fails to open, or it hears nothing of the
/// swarm for 2 s while the swarm flies. Returns what happened and how many of the swarm's
/// samples it heard (the caller asserts none).
async fn shut_out(config: String, swarm: &str) -> (String, usize) {
    // zenoh retries a refused link until its connect timeout; a session that has not
    // opened after 10 s is as shut out as one that failed.
    let session = match tokio::time::timeout(Duration::from_secs(10), open(config)).await {
        Err(_) => return ("no session within 10 s".to_string(), 0),
        Ok(Err(e)) => return (format!("refused: {e}"), 0),
        Ok(Ok(s)) => s,
    };
    let keys = Keys::new(wire::DEFAULT_PREFIX, swarm).expect("keys");
    let Ok(sub) = session
        .declare_subscriber(format!("{}/{}/**", keys.prefix(), keys.swarm()))
        .with(fifo())
        .await
    else {
        return ("opened, but could not subscribe".to_string(), 0);
    };
    tokio::time::sleep(Duration::from_secs(2)).await;
    let heard = sub.drain().count();
    let _ = tokio::time::timeout(Duration::from_secs(5), session.close()).await;
    ("opened".to_string(), heard)
}

/// Runs the sim-server on its own thread; the flag turns true when its process has ended.
fn spawn_sim(
    sim: Command,
) -> (
    std::thread::JoinHandle<std::process::Output>,
    Arc<AtomicBool>,
) {
    let done = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&done);
    let run = std::thread::spawn(move || {
        let o = run_bounded(sim, LIMIT);
        flag.store(true, Ordering::Relaxed);
        o
    });
    (run, done)
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime")
}

#[test]
fn a_locked_down_deployment_flies_as_before_and_keeps_intruders_out() {
    let d = deployment("locked");
    let swarm = "tls-locked";
    let reference = eval_reference(&d.dir);
    let out = d.dir.join("sim");
    let sim = sim_command(&d, swarm, true, &out);
    let (run, done) = spawn_sim(sim);

    // Each client in its own thread and runtime: a session that keeps retrying a refused
    // link must not hold up the others.
    std::thread::sleep(Duration::from_millis(1500));
    let shut_out_in_thread = |cert: Option<(PathBuf, PathBuf)>| {
        let config = client_config(&d.ca, cert.as_ref(), &d.endpoint, "client", 3000);
        let swarm = swarm.to_string();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(runtime().block_on(shut_out(config, &swarm)));
        });
        rx
    };
    let no_cert = shut_out_in_thread(None);
    let foreign = shut_out_in_thread(Some(d.rogue_ca.issue("agent-2", "rogue-agent-2")));
    let attack = runtime().block_on(attack_drone_4(&d, swarm, &done));
    // A client still trying after 30 s is shut out; one whose thread died is a failure.
    let verdict = |rx: std::sync::mpsc::Receiver<(String, usize)>, who: &str| {
        let (what, heard) = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(v) => v,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                ("no session after 30 s".to_string(), 0)
            }
            Err(e) => panic!("the client with {who}: its thread ended without a verdict ({e})"),
        };
        assert_eq!(
            heard, 0,
            "the client with {who} got in ({what}) and heard {heard} samples"
        );
        what
    };
    let no_cert = verdict(no_cert, "no certificate");
    let foreign = verdict(foreign, "another CA's certificate");
    let o = run.join().expect("sim-server thread");
    let s = sim_json(&o);
    eprintln!(
        "no certificate: {no_cert}; another CA's certificate: {foreign}; agent 3's certificate: \
         {} clocks heard, {} setpoints for drone 4 sent",
        attack.clocks_heard, attack.setpoints_sent
    );
    assert!(
        attack.clocks_heard >= 10 && attack.setpoints_sent >= 10,
        "the attacker must have been connected and reading while the swarm flew: {} clocks, \
         {} setpoints",
        attack.clocks_heard,
        attack.setpoints_sent
    );
    // The run's own account first: a failsafe (an agent that fell silent) or a rejected
    // setpoint changes the run for a reason other than the attack.
    assert_eq!(s["rejected_setpoints"], 0, "{s}");
    assert_eq!(s["failsafe_events"], 0, "{s}");
    assert_eq!(s["agents"], AGENTS, "{s}");
    for f in ["episodes.csv", "final_positions.csv", "events.csv"] {
        let (got, want) = (read(&out, f), read(&reference, f));
        assert!(
            got == want,
            "{f}: the locked-down run differs from trainer eval ({}); the sim-server said {s}",
            differing_lines(&got, &want)
        );
    }
}

/// The lines two CSV files differ in, as `line N: got | want`, for a failure message.
fn differing_lines(got: &str, want: &str) -> String {
    let (g, w): (Vec<&str>, Vec<&str>) = (got.lines().collect(), want.lines().collect());
    let mut out: Vec<String> = (0..g.len().max(w.len()))
        .filter(|&i| g.get(i) != w.get(i))
        .map(|i| {
            format!(
                "line {}: {} | {}",
                i + 1,
                g.get(i).unwrap_or(&"(none)"),
                w.get(i).unwrap_or(&"(none)")
            )
        })
        .collect();
    let more = out.len().saturating_sub(12);
    out.truncate(12);
    if more > 0 {
        out.push(format!("and {more} more"));
    }
    out.join("; ")
}

#[test]
fn without_the_acl_agent_3s_certificate_moves_drone_4() {
    let d = deployment("open");
    let swarm = "tls-open";
    let reference = eval_reference(&d.dir);
    let out = d.dir.join("sim");
    let sim = sim_command(&d, swarm, false, &out);
    let (run, done) = spawn_sim(sim);
    std::thread::sleep(Duration::from_millis(1500));
    let attack = runtime().block_on(attack_drone_4(&d, swarm, &done));
    let o = run.join().expect("sim-server thread");
    let s = sim_json(&o);
    assert!(
        attack.setpoints_sent >= 10,
        "{} sent",
        attack.setpoints_sent
    );
    // TLS alone (no ACL): the attacker's setpoints reach the server and change the run.
    assert_ne!(
        read(&out, "final_positions.csv"),
        read(&reference, "final_positions.csv"),
        "without access control, drone 4 should have taken the attacker's setpoints ({s})"
    );
}
