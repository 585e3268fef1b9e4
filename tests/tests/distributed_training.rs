//! Distributed MAPPO training (`trainer train --workers N` + `trainer worker`) over real
//! Zenoh sessions on 127.0.0.1, against in-process training with the same seed: the
//! weights, the optimiser state and every non-timing column of metrics.csv must be
//! the same bytes — with two workers, with a worker killed mid-update, with a worker
//! that hangs past the timeout (its late result must be dropped), with a worker that
//! joins mid-run, and with workers in other network namespaces behind delayed links
//! (one of them cut off for 2 s). A worker whose build
//! cannot produce the policy's observations, or that speaks another protocol, is
//! refused with an error naming the mismatch.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use starling_tests::netns::{Link, Net};
use starling_tests::{bin, fresh_dir, metrics_without_timings, root, run_bounded, Proc};
use zenoh::Wait;

const LIMIT: Duration = Duration::from_secs(300);

/// 3 updates of 4 episodes of 16–20 drones, 12 s each: long enough that a worker's
/// chunk (2 episodes) takes a good fraction of a second, so a kill lands mid-chunk.
fn train_args(out: &Path) -> Vec<String> {
    train_args_for(out, 3)
}

/// [`train_args`] for `updates` updates.
fn train_args_for(out: &Path, updates: u32) -> Vec<String> {
    let updates = updates.to_string();
    [
        "train",
        "--scenario",
        "configs/scenarios/obstacles-20.toml",
        "--agents-range",
        "16..20",
        "--steps",
        "10000000",
        "--envs",
        "4",
        "--minibatches",
        "2",
        "--epochs",
        "2",
        "--max-time-s",
        "12",
        "--eval-episodes",
        "0",
        "--seed",
        "5",
        "--stop-after-updates",
        &updates,
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain(std::iter::once(out.display().to_string()))
    .collect()
}

fn trainer() -> Command {
    let mut c = Command::new(bin("trainer", "trainer"));
    c.current_dir(root());
    c
}

/// In-process training into `dir/inproc`.
fn in_process(dir: &Path) -> PathBuf {
    in_process_for(dir, 3)
}

/// [`in_process`] for `updates` updates.
fn in_process_for(dir: &Path, updates: u32) -> PathBuf {
    let out = dir.join("inproc");
    let mut c = trainer();
    c.args(train_args_for(&out, updates));
    let o = run_bounded(c, LIMIT);
    assert!(
        o.status.success(),
        "in-process training failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

fn endpoint() -> String {
    format!("tcp/127.0.0.1:{}", wire::free_tcp_port())
}

fn learner(dir: &Path, out: &Path, ep: &str, workers: u32, timeout_s: f64) -> Proc {
    let mut c = trainer();
    c.args(train_args(out)).args([
        "--workers",
        &workers.to_string(),
        "--listen",
        ep,
        "--worker-timeout-s",
        &timeout_s.to_string(),
    ]);
    Proc::start(c, dir, "learner")
}

fn worker(dir: &Path, ep: &str, id: &str) -> Proc {
    let mut c = trainer();
    c.args(["worker", "--connect", ep, "--id", id, "--timeout-s", "60"]);
    Proc::start(c, dir, id)
}

/// The run in `got` trained exactly what the run in `want` trained (3 updates).
fn assert_same_training(want: &Path, got: &Path) {
    assert_same_training_for(want, got, 3);
}

fn assert_same_training_for(want: &Path, got: &Path, updates: usize) {
    for f in ["policy.safetensors", "train_state.safetensors"] {
        let a = std::fs::read(want.join(f)).expect("in-process file");
        let b = std::fs::read(got.join(f)).expect("distributed file");
        assert!(
            a == b,
            "{f} differs between in-process and distributed training"
        );
    }
    let (a, b) = (metrics_without_timings(want), metrics_without_timings(got));
    assert_eq!(a.len(), updates + 1, "header and {updates} updates: {a:?}");
    assert_eq!(a, b, "metrics.csv (every column but timings) differs");
}

fn log(out: &Path) -> String {
    std::fs::read_to_string(out.join("workers.log")).unwrap_or_default()
}

/// The text of `line` between the first `after` and the next `until`.
fn between(line: &str, after: &str, until: &str) -> String {
    line.split(after)
        .nth(1)
        .and_then(|s| s.split(until).next())
        .unwrap_or_else(|| panic!("no `{after}` in {line}"))
        .to_string()
}

/// Waits until `workers.log` has a line matching `pred`; returns it.
fn wait_for_line(out: &Path, learner: &mut Proc, pred: impl Fn(&str) -> bool) -> String {
    let t = Instant::now();
    loop {
        if let Some(l) = log(out).lines().find(|l| pred(l)) {
            return l.to_string();
        }
        assert!(
            learner.running(),
            "the learner exited early: {}",
            learner.stderr()
        );
        assert!(
            t.elapsed() < LIMIT,
            "no such line in workers.log:\n{}",
            log(out)
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn two_workers_train_bit_for_bit_what_one_process_trains() {
    let dir = fresh_dir("distributed", "two");
    let want = in_process(&dir);
    let out = dir.join("dist");
    let ep = endpoint();
    let mut l = learner(&dir, &out, &ep, 2, 60.0);
    let mut w1 = worker(&dir, &ep, "w1");
    let mut w2 = worker(&dir, &ep, "w2");
    l.wait_ok(LIMIT);
    w1.wait_ok(Duration::from_secs(30));
    w2.wait_ok(Duration::from_secs(30));
    assert_same_training(&want, &out);
    let text = log(&out);
    for w in ["w1", "w2"] {
        assert!(
            text.contains(&format!("to worker {w}")) && text.contains(&format!("from worker {w}")),
            "worker {w} did no work:\n{text}"
        );
    }
    assert!(
        !text.contains("the learner runs"),
        "the learner ran chunks itself:\n{text}"
    );
}

#[test]
fn a_worker_killed_mid_update_has_its_chunk_reassigned_and_training_is_unchanged() {
    let dir = fresh_dir("distributed", "kill");
    let want = in_process(&dir);
    let out = dir.join("dist");
    let ep = endpoint();
    let mut l = learner(&dir, &out, &ep, 2, 60.0);
    let mut victim = worker(&dir, &ep, "victim");
    let mut other = worker(&dir, &ep, "other");
    let line = wait_for_line(&out, &mut l, |s| {
        s.contains("update 2: chunk") && s.ends_with("to worker victim")
    });
    victim.kill();
    let chunk: String = line
        .split("update 2: chunk ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .expect("chunk number")
        .to_string();
    l.wait_ok(LIMIT);
    other.wait_ok(Duration::from_secs(30));
    let text = log(&out);
    assert!(
        text.contains(&format!(
            "worker victim left during update 2: chunk(s) [{chunk}] reassigned"
        )),
        "no reassignment recorded:\n{text}"
    );
    let after = text
        .split("worker victim left during update 2")
        .nth(1)
        .unwrap_or_default();
    assert!(
        after.contains(&format!("update 2: chunk {chunk} (")) && after.contains("to worker other"),
        "chunk {chunk} did not go to the other worker:\n{text}"
    );
    assert!(
        !text.contains(&format!("update 2: chunk {chunk} from worker victim")),
        "the victim finished before it was killed; the test did not test a death:\n{text}"
    );
    assert_same_training(&want, &out);
}

#[test]
fn a_worker_joining_mid_run_gets_work_and_training_is_unchanged() {
    let dir = fresh_dir("distributed", "join");
    // 8 updates: the late worker must start, join and get work before the run ends.
    let want = in_process_for(&dir, 8);
    let out = dir.join("dist");
    let ep = endpoint();
    let mut c = trainer();
    c.args(train_args_for(&out, 8))
        .args(["--workers", "1", "--listen", &ep]);
    let mut l = Proc::start(c, &dir, "learner");
    let mut first = worker(&dir, &ep, "first");
    wait_for_line(&out, &mut l, |s| s.contains("update 2: chunk"));
    let mut late = worker(&dir, &ep, "late");
    l.wait_ok(LIMIT);
    first.wait_ok(Duration::from_secs(30));
    late.wait_ok(Duration::from_secs(30));
    let text = log(&out);
    let after = text.split("worker late joined").nth(1).unwrap_or_default();
    assert!(
        after.contains("to worker late") && after.contains("from worker late"),
        "the late worker got no work:\n{text}"
    );
    assert!(
        !text
            .split("worker late joined")
            .next()
            .unwrap_or_default()
            .contains("to worker late"),
        "{text}"
    );
    assert_same_training_for(&want, &out, 8);
}

#[test]
fn a_hung_worker_s_chunk_goes_elsewhere_after_the_timeout_and_its_late_result_is_dropped() {
    let dir = fresh_dir("distributed", "hung");
    let want = in_process(&dir);
    let out = dir.join("dist");
    let ep = endpoint();
    let mut l = learner(&dir, &out, &ep, 2, 3.0);
    let mut hung = worker(&dir, &ep, "hung");
    let mut other = worker(&dir, &ep, "other");
    let pid = hung.child.id().to_string();
    let signal = |sig: &str| {
        let s = Command::new("kill").args([sig, &pid]).status();
        assert!(s.is_ok_and(|s| s.success()), "kill {sig} {pid}");
    };
    // Stop the worker once it holds the parameters and runs its chunk: stopped before,
    // it would find the parameters gone when it goes on and fetch new work instead,
    // with no late result to drop. If its chunk still came back before the stop took
    // effect (a slow scheduler), try the next update.
    let mut stopped = None;
    for update in 1..=3 {
        let line = wait_for_line(&out, &mut l, |s| {
            s.contains(&format!("update {update}: chunk")) && s.ends_with("to worker hung")
        });
        let chunk = between(&line, "chunk ", " ");
        let running = format!("update {update} chunk {chunk}: running");
        let t = Instant::now();
        while !hung.stderr().contains(&running) {
            assert!(
                t.elapsed() < LIMIT,
                "worker hung never ran: {}",
                hung.stderr()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        signal("-STOP");
        std::thread::sleep(Duration::from_millis(50));
        if log(&out).contains(&format!("update {update}: chunk {chunk} from worker hung")) {
            signal("-CONT");
            continue;
        }
        stopped = Some((update, chunk));
        break;
    }
    let (update, chunk) = stopped.expect("worker hung was stopped mid-chunk in one of 3 updates");
    wait_for_line(&out, &mut l, |s| {
        s.contains(&format!(
            "update {update}: no result for chunk {chunk} from worker hung within 3.0 s"
        ))
    });
    // Once the other worker has delivered that chunk, the update is complete: the hung
    // worker's result, sent when it goes on, is stale.
    wait_for_line(&out, &mut l, |s| {
        s.contains(&format!("update {update}: chunk {chunk} from worker other"))
    });
    signal("-CONT");
    wait_for_line(&out, &mut l, |s| {
        s.contains(&format!(
            "dropped a result from worker hung: stale: update {update} with parameters"
        ))
    });
    l.wait_ok(LIMIT);
    other.wait_ok(Duration::from_secs(30));
    hung.wait(Duration::from_secs(60));
    assert_same_training(&want, &out);
}

#[test]
fn a_worker_that_cannot_produce_the_policy_s_observations_is_refused() {
    let dir = fresh_dir("distributed", "refuse");
    let out = dir.join("dist");
    let ep = endpoint();
    // One chunk, no worker: the learner runs it itself after 3 s.
    let mut l = learner(&dir, &out, &ep, 1, 3.0);
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("listen/endpoints", "[]".into()),
        ("connect/endpoints", format!("[\"{ep}\"]")),
    ] {
        config.insert_json5(k, &v).expect("zenoh config");
    }
    let session = zenoh::open(config).wait().expect("zenoh session");
    let ask = |id: &str, hello: String| -> Result<String, String> {
        let t = Instant::now();
        loop {
            let replies = session
                .get(format!("starling/train/default/join/{id}"))
                .payload(hello.clone())
                .timeout(Duration::from_secs(5))
                .wait()
                .expect("get");
            if let Ok(r) = replies.recv() {
                return match r.result() {
                    Ok(s) => Ok(String::from_utf8_lossy(&s.payload().to_bytes()).into_owned()),
                    Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
                };
            }
            assert!(t.elapsed() < Duration::from_secs(60), "no learner answered");
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let hello = |id: &str, protocol: u16, layouts: &str| {
        format!(
            r#"{{"protocol":{protocol},"worker":"{id}","layout_versions":{layouts},"build":"0.0.0-test"}}"#
        )
    };
    let e = ask("old", hello("old", 1, "[1]")).expect_err("layout 1 must be refused");
    assert!(
        e.contains("observation layouts [1]") && e.contains("the policy reads layout 3"),
        "{e}"
    );
    let e = ask("future", hello("future", 99, "[3]")).expect_err("protocol 99 must be refused");
    assert!(
        e.contains("rollout protocol 99") && e.contains("this learner 1"),
        "{e}"
    );
    let e = ask("junk", "{not json".into()).expect_err("junk must be refused");
    assert!(e.contains("not a hello"), "{e}");
    // A work request on a key that is not one worker name is refused too.
    let replies = session
        .get("starling/train/default/work/a/b")
        .timeout(Duration::from_secs(5))
        .wait()
        .expect("get");
    let r = replies.recv().expect("a reply");
    let e = r.result().expect_err("a bad worker name must be refused");
    let e = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
    assert!(e.contains("worker `a/b`"), "{e}");
    // A matching hello is welcomed with the run's scenarios.
    let w = ask("good", hello("good", 1, "[2, 3]")).expect("welcome");
    let v: serde_json::Value = serde_json::from_str(&w).expect("welcome JSON");
    assert_eq!(v["layout_version"], 3);
    assert!(v["scenarios"][0]["toml"]
        .as_str()
        .is_some_and(|t| t.contains("obstacles")));
    drop(session);
    l.wait_ok(LIMIT);
    let text = log(&out);
    for w in ["old", "future", "junk"] {
        assert!(text.contains(&format!("refused worker {w}:")), "{text}");
    }
    assert!(
        text.contains("no live worker for 3.0 s: the learner runs chunk 0"),
        "{text}"
    );
}

/// Workers `m1` and `m2` on machines 1 and 2, each reaching the learner (machine 0,
/// `port`) through a relay with [`Link::WAN`].
fn relayed_workers(net: &mut Net, dir: &Path, port: u16) -> Vec<Proc> {
    [1usize, 2]
        .iter()
        .map(|&k| {
            let relay = net
                .relay(k, 17000 + k as u16, 0, port, Link::WAN)
                .expect("relay");
            let mut c = net.command(k, &bin("trainer", "trainer"));
            c.args(["worker", "--connect", &format!("tcp/{relay}")])
                .args(["--id", &format!("m{k}")]);
            Proc::start(c, dir, &format!("m{k}"))
        })
        .collect()
}

#[test]
fn workers_on_other_machines_behind_delayed_links_train_the_same_bits() {
    // Three "machines" (network namespaces): the learner on 0, a worker on each of 1 and
    // 2, each worker reaching the learner through a relay that delays every byte by
    // 2 ms ± 1 ms, with 1 % of chunks held 200 ms more (TCP's loss).
    let mut net = match Net::create(3) {
        Ok(n) => n,
        Err(why) => {
            eprintln!("skipped: {why} (network namespaces need root and `ip`)");
            return;
        }
    };
    let dir = fresh_dir("distributed", "netns");
    let want = in_process(&dir);
    let out = dir.join("dist");
    let port = wire::free_tcp_port();
    let trainer = bin("trainer", "trainer");
    let mut c = net.command(0, &trainer);
    c.args(train_args(&out)).args([
        "--workers",
        "2",
        "--listen",
        &format!("tcp/{}:{port}", net.addr(0)),
    ]);
    let mut l = Proc::start(c, &dir, "learner");
    let mut workers = relayed_workers(&mut net, &dir, port);
    l.wait_ok(LIMIT);
    for w in &mut workers {
        w.wait_ok(Duration::from_secs(30));
    }
    assert_same_training(&want, &out);
    let text = log(&out);
    for w in ["m1", "m2"] {
        assert!(
            text.contains(&format!("from worker {w}")),
            "{w} did no work:\n{text}"
        );
    }
}

#[test]
fn a_worker_cut_off_for_two_seconds_loses_its_chunk_and_rejoins() {
    // The learner on machine 0, workers on 1 and 2 behind delayed relays; machine 1's
    // link goes down for 2 s right after it is handed a chunk of update 2. With a 1 s
    // worker timeout the chunk goes to machine 2; when the link is back, machine 1's
    // late result is dropped and it works on.
    let mut net = match Net::create(3) {
        Ok(n) => n,
        Err(why) => {
            eprintln!("skipped: {why} (network namespaces need root and `ip`)");
            return;
        }
    };
    let dir = fresh_dir("distributed", "cut");
    // 12 updates (≈ 0.4 s each on a quiet machine): the run must go on well past the
    // restore for m1 to work again.
    let want = in_process_for(&dir, 12);
    let out = dir.join("dist");
    let port = wire::free_tcp_port();
    let trainer = bin("trainer", "trainer");
    let mut c = net.command(0, &trainer);
    c.args(train_args_for(&out, 12)).args([
        "--workers",
        "2",
        "--listen",
        &format!("tcp/{}:{port}", net.addr(0)),
        "--worker-timeout-s",
        "1",
    ]);
    let mut l = Proc::start(c, &dir, "learner");
    let mut workers = relayed_workers(&mut net, &dir, port);
    let line = wait_for_line(&out, &mut l, |s| {
        s.contains("update 2: chunk") && s.ends_with("to worker m1")
    });
    net.cut(1).expect("cut");
    let t = Instant::now();
    let chunk: String = line
        .split("update 2: chunk ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .expect("chunk number")
        .to_string();
    std::thread::sleep(Duration::from_secs(2));
    net.restore(1).expect("restore");
    let cut_s = t.elapsed().as_secs_f64();
    l.wait_ok(LIMIT);
    for w in &mut workers {
        w.wait_ok(Duration::from_secs(60));
    }
    let text = log(&out);
    assert!(
        text.contains(&format!(
            "update 2: no result for chunk {chunk} from worker m1 within 1.0 s: reassigned"
        )),
        "no reassignment after the cut ({cut_s:.1} s):\n{text}"
    );
    let after = text
        .split(&format!("no result for chunk {chunk} from worker m1"))
        .nth(1)
        .unwrap_or_default();
    assert!(
        after.contains("to worker m1") || after.contains("from worker m1"),
        "m1 did not work again after the link came back:\n{text}"
    );
    assert_same_training_for(&want, &out, 12);
}
