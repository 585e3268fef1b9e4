//! Operator commands in the deployment layout the README documents: one Zenoh router
//! (here a bridge started with `--mode router`), bridges as its clients, and
//! `bridge-mavlink command` as a client too. A swarm-wide `land` must reach every bridge
//! (the router's own and the client's); the bridges have no autopilot, so each logs the
//! command and that it has no link to forward it on.

use std::process::Command;
use std::time::{Duration, Instant};

use starling_tests::{bin, fresh_dir, run_bounded, Proc};

fn wait_for(p: &Proc, what: &str, limit: Duration) {
    let t = Instant::now();
    while !p.stderr().contains(what) {
        assert!(
            t.elapsed() < limit,
            "{} never logged `{what}`; stderr:\n{}",
            p.name,
            p.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn land_reaches_router_and_client_bridges() {
    let dir = fresh_dir("mavlink-command", "router");
    let bridge = bin("bridge-mavlink", "bridge-mavlink");
    let router = format!("tcp/127.0.0.1:{}", wire::free_tcp_port());
    let start = |uav: &str, mode: &[&str], name: &str| {
        let mut c = Command::new(&bridge);
        c.args(["--uav", uav, "--swarm", "cmd"])
            .args([
                "--mavlink",
                &format!("udpin:127.0.0.1:{}", wire::free_udp_ports(1)),
            ])
            .args(mode);
        Proc::start(c, &dir, name)
    };
    let hub = start(
        "0",
        &["--mode", "router", "--listen", &router],
        "router-bridge",
    );
    wait_for(&hub, "listening on", Duration::from_secs(30));
    let client = start(
        "1",
        &["--mode", "client", "--connect", &router],
        "client-bridge",
    );
    wait_for(&client, "listening on", Duration::from_secs(30));

    let mut cmd = Command::new(&bridge);
    cmd.args(["command", "land", "--swarm", "cmd", "--mode", "client"])
        .args(["--connect", &router]);
    let out = run_bounded(cmd, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "command land failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for p in [&hub, &client] {
        wait_for(p, "operator command Land", Duration::from_secs(10));
    }
}
