//! The `starling` Python package (`python/`): the test builds its wheel with maturin,
//! installs it into the test venv (so what is checked is what `pip install ./python`
//! gives a user, built from this tree) and runs `tests/python/starling_env.py` there:
//! PettingZoo's own `parallel_api_test` and `parallel_seed_test`; episodes flown from
//! Python with a baseline acting from Python equal `trainer eval`'s (every metric and
//! every final position, to the last bit); every observation lies in its space;
//! non-finite and out-of-range actions hover or clip as documented; bad input raises
//! an exception naming what was wrong; the vector env equals the parallel env through
//! its autoreset, and releases the GIL while Rust steps.

use std::process::Command;
use std::time::Duration;

use starling_tests::{bin, fresh_dir, python, root, run_bounded, without_cargo_test_env};

#[test]
fn python_package_against_pettingzoo_and_trainer_eval() {
    let trainer = bin("trainer", "trainer");
    let py = python(&["maturin", "pettingzoo", "gymnasium", "numpy"]);
    let dir = fresh_dir("python_env", "package");
    let wheels = dir.join("wheels");
    let mut build = Command::new(&py);
    build
        .current_dir(root().join("python"))
        .args([
            "-m",
            "maturin",
            "build",
            "--quiet",
            "--profile",
            "dev",
            "--interpreter",
        ])
        .arg(&py)
        .arg("--out")
        .arg(&wheels);
    without_cargo_test_env(&mut build);
    let o = run_bounded(build, Duration::from_secs(20 * 60));
    assert!(
        o.status.success(),
        "maturin build: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let wheel = std::fs::read_dir(&wheels)
        .expect("wheel folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .expect("maturin wrote a wheel");
    let mut install = Command::new(&py);
    install
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--force-reinstall",
            "--no-deps",
        ])
        .arg(&wheel);
    let o = run_bounded(install, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "pip install {}: {}",
        wheel.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    let mut run = Command::new(&py);
    run.current_dir(root())
        .arg(root().join("tests/python/starling_env.py"))
        .arg(&trainer)
        .arg(dir.join("out"));
    let o = run_bounded(run, Duration::from_secs(10 * 60));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "starling_env.py failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // Every check ran (a script that stopped early would not print its verdict).
    let verdict = stdout.lines().last().unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(verdict).expect("verdict JSON");
    assert_eq!(v["failed"], 0, "{stdout}");
    assert!(v["checks"].as_u64().is_some_and(|n| n >= 9), "{stdout}");
    assert!(
        stdout.matches("Passed Parallel API test").count() == 2,
        "PettingZoo's parallel_api_test did not pass twice:\n{stdout}"
    );
}
