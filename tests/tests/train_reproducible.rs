//! MAPPO training gives the same bits on any x86-64 CPU: gemm (candle's CPU matmul)
//! splits long reductions into blocks sized from the CPU's cache sizes, which it reads
//! from `/sys/devices/system/cpu/*/cache`; the PPO update keeps every reduction within
//! one block (`PART_ROWS`), so the cache sizes must not change a single bit.
//!
//! The test runs the same short training three times: on this machine's caches and, in
//! a private mount namespace, with `/sys/devices/system/cpu` replaced by two other
//! CPUs' cache descriptions (32 KiB 8-way L1 with 256 KiB L2, as on many older
//! Xeons and Zen 2/3; and an extreme 1 MiB 64-way L1). Before the fix, these three
//! runs gave three different checkpoints. It needs root (for the namespace) and is
//! skipped with a message where that cannot be had.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, fresh_dir, metrics_without_timings, root, run_bounded};

const LIMIT: Duration = Duration::from_secs(300);

/// Writes a fake `/sys/devices/system/cpu` with one CPU's caches.
fn fake_cpu_dir(dir: &Path, l1_kib: u32, l1_ways: u32, l2_kib: u32) {
    let caches = [
        (1, "Data", l1_kib, l1_ways),
        (1, "Instruction", 32, 8),
        (2, "Unified", l2_kib, 16),
        (3, "Unified", 16384, 16),
    ];
    for (i, (level, kind, kib, ways)) in caches.iter().enumerate() {
        let d = dir.join(format!("cpu0/cache/index{i}"));
        std::fs::create_dir_all(&d).expect("fake cache dir");
        for (name, value) in [
            ("level", level.to_string()),
            ("type", kind.to_string()),
            ("size", format!("{kib}K")),
            ("ways_of_associativity", ways.to_string()),
            ("coherency_line_size", "64".to_string()),
            ("shared_cpu_list", "0".to_string()),
        ] {
            std::fs::write(d.join(name), format!("{value}\n")).expect("fake cache file");
        }
    }
}

fn can_unshare() -> bool {
    Command::new("unshare")
        .args(["--mount", "true"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

/// Trains 2 updates into `out`; with `fake`, under that fake CPU directory.
fn train(out: &Path, fake: Option<&Path>) {
    let trainer = bin("trainer", "trainer");
    let args = [
        "train",
        "--scenario",
        "configs/scenarios/obstacles-20.toml",
        "--steps",
        "30000",
        "--envs",
        "2",
        "--minibatches",
        "1",
        "--max-time-s",
        "10",
        "--eval-episodes",
        "0",
        "--seed",
        "3",
        "--out",
    ];
    let mut c = match fake {
        None => Command::new(&trainer),
        Some(dir) => {
            let mut c = Command::new("unshare");
            c.args(["--mount", "sh", "-c"])
                .arg(r#"mount --bind "$0" /sys/devices/system/cpu && exec "$@""#)
                .arg(dir)
                .arg(&trainer);
            c
        }
    };
    c.current_dir(root()).args(args).arg(out);
    let o = run_bounded(c, LIMIT);
    assert!(
        o.status.success(),
        "trainer train ({fake:?}) failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn training_bits_do_not_depend_on_the_cpu_cache_sizes() {
    if !can_unshare() {
        eprintln!(
            "SKIPPED: `unshare --mount` is not available here (needs root); the cache-size \
             independence of training is not checked"
        );
        return;
    }
    let dir = fresh_dir("train-reproducible", "caches");
    let (small, huge) = (dir.join("cpu-small"), dir.join("cpu-huge"));
    fake_cpu_dir(&small, 32, 8, 256);
    fake_cpu_dir(&huge, 1024, 64, 4096);
    let runs = [
        (dir.join("real"), None),
        (dir.join("small"), Some(small.as_path())),
        (dir.join("huge"), Some(huge.as_path())),
    ];
    for (out, fake) in &runs {
        train(out, *fake);
    }
    let reference = std::fs::read(runs[0].0.join("policy.safetensors")).expect("checkpoint");
    let reference_metrics = metrics_without_timings(&runs[0].0);
    assert_eq!(
        reference_metrics.len(),
        3,
        "header and two updates: {reference_metrics:?}"
    );
    for (out, fake) in &runs[1..] {
        assert_eq!(
            metrics_without_timings(out),
            reference_metrics,
            "metrics.csv differs with the caches of {fake:?}"
        );
        let ck = std::fs::read(out.join("policy.safetensors")).expect("checkpoint");
        assert!(
            ck == reference,
            "the checkpoint trained with the caches of {fake:?} differs from this machine's"
        );
    }
}

/// The stage-1 arguments of `scripts/train-mappo.sh` (both recipes start with it).
const RECIPE_STAGE1: &[&str] = &[
    "train",
    "--scenario",
    "configs/scenarios/obstacles-5.toml",
    "--agents-range",
    "3..8",
    "--scenario",
    "configs/scenarios/obstacles-20.toml",
    "--agents-range",
    "10..30",
    "--scenario",
    "configs/scenarios/obstacles-50.toml",
    "--agents-range",
    "40..100",
    "--steps",
    "180000000",
    "--seed",
    "0",
    "--envs",
    "6",
    "--minibatches",
    "8",
    "--ent-coef",
    "0.001",
    "--lr-decay",
    "--eval-episodes",
    "0",
];

/// The recipe's first two updates, every column but the timings, equal the committed
/// reference (`tests/data/train-mappo-first-updates.csv`, made with the release build on
/// a 2-core Xeon; this test runs the debug build, so it also checks that the optimisation
/// level changes no bit). The shipped policies' own `metrics.csv` predate the
/// cache-independent update and Starling's own tanh (`policy::act`), or (the corridor
/// policies) the rollouts' per-episode sampling streams and plain-number inference that
/// distributed training needs (`trainer::train::rollout`), so their rows differ from
/// update 1 or 2 on; retrained policies make their first rows this reference.
#[test]
fn the_recipe_s_first_two_updates_match_the_reference() {
    let out = fresh_dir("train-reproducible", "recipe");
    let mut c = Command::new(bin("trainer", "trainer"));
    c.current_dir(root())
        .args(RECIPE_STAGE1)
        .args(["--stop-after-updates", "2", "--out"])
        .arg(&out);
    let o = run_bounded(c, Duration::from_secs(900));
    assert!(
        o.status.success(),
        "trainer train failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let got = metrics_without_timings(&out);
    let reference =
        std::fs::read_to_string(root().join("tests/data/train-mappo-first-updates.csv"))
            .expect("tests/data/train-mappo-first-updates.csv");
    let want: Vec<String> = reference.lines().map(str::to_string).collect();
    assert_eq!(got.len(), 3, "header and two updates: {got:?}");
    assert_eq!(
        got, want,
        "the recipe's first two updates (every column but timings) differ from the reference"
    );
}
