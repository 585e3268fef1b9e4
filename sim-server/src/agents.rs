//! Spawned agent processes: started beside this executable, stopped at the end
//! (or when the server fails: the guard kills them on drop).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;

/// zenoh runtime of spawned agents (unless `ZENOH_RUNTIME` is already set): every pool
/// hands over to one app worker, so an agent runs 4 threads instead of 8; this cut the
/// decision latency and the lockstep tick time with 50 agents on 2 cores (ECOSYSTEM.md).
pub const AGENT_ZENOH_RUNTIME: &str = "(rx: (handover: app), acc: (handover: app), \
     tx: (handover: app), net: (handover: app), app: (worker_threads: 1))";

/// The agent processes of one run.
pub struct Agents {
    children: Vec<Child>,
}

/// Where the `agent` binary is: beside this executable.
pub fn agent_binary() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating sim-server's executable")?;
    let dir = exe
        .parent()
        .context("sim-server's executable has no directory")?;
    let p = dir.join(format!("agent{}", std::env::consts::EXE_SUFFIX));
    if !p.exists() {
        anyhow::bail!(
            "--spawn-agents: no agent binary at {} (build it with `cargo build -p agent`)",
            p.display()
        );
    }
    Ok(p)
}

impl Agents {
    /// Starts `n` agents connecting to `endpoint`; with `config`, agent i reads the zenoh
    /// configuration file `config` with `{id}` replaced by i.
    pub fn spawn(
        n: usize,
        endpoint: &str,
        swarm: &str,
        prefix: &str,
        controller: &str,
        config: Option<&str>,
    ) -> anyhow::Result<Self> {
        let bin = agent_binary()?;
        let mut children = Vec::with_capacity(n);
        for i in 0..n {
            let mut cmd = Command::new(&bin);
            if std::env::var_os("ZENOH_RUNTIME").is_none() {
                cmd.env("ZENOH_RUNTIME", AGENT_ZENOH_RUNTIME);
            }
            if let Some(t) = config {
                let file = t.replace("{id}", &i.to_string());
                if !std::path::Path::new(&file).is_file() {
                    anyhow::bail!("--agent-zenoh-config: agent {i}'s file {file} does not exist");
                }
                cmd.arg("--zenoh-config").arg(file);
            }
            let child = cmd
                .args([
                    "--id",
                    &i.to_string(),
                    "--swarm",
                    swarm,
                    "--prefix",
                    prefix,
                    "--controller",
                    controller,
                    "--connect",
                    endpoint,
                ])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
                .with_context(|| format!("starting agent {i} ({})", bin.display()))?;
            children.push(child);
        }
        Ok(Self { children })
    }

    /// Waits up to `grace` for the agents to exit on their own (after the shutdown
    /// clock), then kills the rest.
    pub fn stop(mut self, grace: Duration) {
        let t = Instant::now();
        while t.elapsed() < grace {
            if self
                .children
                .iter_mut()
                .all(|c| matches!(c.try_wait(), Ok(Some(_))))
            {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill_all();
    }

    fn kill_all(&mut self) {
        for c in &mut self.children {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }
}

impl Drop for Agents {
    fn drop(&mut self) {
        self.kill_all();
    }
}
