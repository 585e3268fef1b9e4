//! A multi-machine harness on one host: network namespaces as machines, each joined to a
//! hub namespace by its own veth pair, and delaying TCP relays in the hub between them
//! (`scripts/lib/delay_relay.py`: this kernel has no netem, so delay and jitter come from
//! user space). Machine k is `10.77.k.2`; the hub's side of its link is `10.77.k.1`. A
//! relay listens on the hub side of one machine's link and forwards to another machine, so
//! traffic between machines crosses two links and the relay's delay. `cut`/`restore` take
//! a machine's link down and up (`ip link set … down`).
//!
//! Needs root and `ip`: [`Net::create`] returns `Err` with the reason when the first
//! namespace cannot be made (callers skip with that message); any later failure is a
//! panic, never a skip. Everything is deleted on drop (namespaces with their veths,
//! relay processes).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Harnesses made by this process (their names must differ).
static MADE: AtomicUsize = AtomicUsize::new(0);

/// A relayed link's impairments.
#[derive(Debug, Clone, Copy)]
pub struct Link {
    /// Mean one-way delay (ms).
    pub delay_ms: f64,
    /// Uniform jitter (± ms).
    pub jitter_ms: f64,
    /// Share of chunks held one retransmission timeout (200 ms) more.
    pub loss: f64,
}

impl Link {
    /// 2 ms ± 1 ms and 1 % loss: the harness's default link.
    pub const WAN: Link = Link {
        delay_ms: 2.0,
        jitter_ms: 1.0,
        loss: 0.01,
    };
}

/// The namespaces of one harness.
pub struct Net {
    tag: String,
    machines: usize,
    relays: Vec<Child>,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

impl Net {
    /// `machines` namespaces plus the hub; `None` (with why) where they cannot be made.
    ///
    /// # Panics
    /// If a namespace, link or address cannot be set up once the first namespace exists.
    pub fn create(machines: usize) -> Result<Net, String> {
        let tag = format!(
            "sl{}x{}",
            std::process::id() % 100_000,
            MADE.fetch_add(1, Ordering::Relaxed)
        );
        let hub = format!("{tag}hub");
        ip(&["netns", "add", &hub]).map_err(|e| format!("cannot make namespaces: {e}"))?;
        let net = Net {
            tag,
            machines,
            relays: Vec::new(),
        };
        if let Err(e) = net.build() {
            panic!("setting up the namespaces: {e}");
        }
        Ok(net)
    }

    fn build(&self) -> Result<(), String> {
        let (net, machines, hub) = (self, self.machines, self.hub());
        ip(&["-n", &hub, "link", "set", "lo", "up"])?;
        for k in 0..machines {
            let ns = net.ns(k);
            let (a, b) = (format!("{}h{k}", net.tag), format!("{}m{k}", net.tag));
            ip(&["netns", "add", &ns])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
            ip(&[
                "-n", &hub, "link", "add", &a, "type", "veth", "peer", "name", &b, "netns", &ns,
            ])?;
            ip(&[
                "-n",
                &hub,
                "addr",
                "add",
                &format!("10.77.{k}.1/24"),
                "dev",
                &a,
            ])?;
            ip(&[
                "-n",
                &ns,
                "addr",
                "add",
                &format!("10.77.{k}.2/24"),
                "dev",
                &b,
            ])?;
            ip(&["-n", &hub, "link", "set", &a, "up"])?;
            ip(&["-n", &ns, "link", "set", &b, "up"])?;
            ip(&[
                "-n",
                &ns,
                "route",
                "add",
                "default",
                "via",
                &format!("10.77.{k}.1"),
            ])?;
        }
        Ok(())
    }

    fn hub(&self) -> String {
        format!("{}hub", self.tag)
    }

    /// Machine k's namespace name.
    pub fn ns(&self, k: usize) -> String {
        format!("{}n{k}", self.tag)
    }

    /// Machine k's address.
    pub fn addr(&self, k: usize) -> String {
        format!("10.77.{k}.2")
    }

    /// `program` run on machine k (`ip netns exec`); add arguments to the result.
    pub fn command(&self, k: usize, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(k)]).arg(program);
        c
    }

    /// A relay in the hub: machines on link `from` reach `to_machine:port` at
    /// `10.77.<from>.1:listen_port`, every byte delayed by `link.delay_ms` ±
    /// `link.jitter_ms`, and a share `link.loss` of the chunks held a retransmission
    /// timeout more (TCP's loss: late, never gone). Returns that endpoint address.
    pub fn relay(
        &mut self,
        from: usize,
        listen_port: u16,
        to_machine: usize,
        port: u16,
        link: Link,
    ) -> Result<String, String> {
        let script = crate::root().join("scripts/lib/delay_relay.py");
        let listen = format!("10.77.{from}.1:{listen_port}");
        let mut child = Command::new("ip")
            .args(["netns", "exec", &self.hub(), "python3"])
            .arg(&script)
            .arg(&listen)
            .arg(format!("{}:{port}", self.addr(to_machine)))
            .args(["--delay-ms", &link.delay_ms.to_string()])
            .args(["--jitter-ms", &link.jitter_ms.to_string()])
            .args(["--loss", &link.loss.to_string()])
            .args([
                "--seed",
                &(from as u64 * 7919 + listen_port as u64).to_string(),
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("starting the relay: {e}"))?;
        let mut line = String::new();
        if let Some(out) = child.stdout.take() {
            let _ = BufReader::new(out).read_line(&mut line);
        }
        if line.trim() != "ready" {
            let _ = child.kill();
            return Err(format!("the relay on {listen} did not start"));
        }
        self.relays.push(child);
        Ok(listen)
    }

    /// Takes machine k's link down.
    pub fn cut(&self, k: usize) -> Result<(), String> {
        self.set_link(k, "down")
    }

    /// Brings machine k's link back up.
    pub fn restore(&self, k: usize) -> Result<(), String> {
        self.set_link(k, "up")
    }

    fn set_link(&self, k: usize, state: &str) -> Result<(), String> {
        let dev = format!("{}h{k}", self.tag);
        ip(&["-n", &self.hub(), "link", "set", &dev, state])
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for r in &mut self.relays {
            let _ = r.kill();
            let _ = r.wait();
        }
        for k in 0..self.machines {
            let _ = ip(&["netns", "del", &self.ns(k)]);
        }
        let _ = ip(&["netns", "del", &self.hub()]);
    }
}
