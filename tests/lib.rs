//! End-to-end tests of Starling's binaries: they build and start the real
//! executables and check what they print and write.
//!
//! [`bin`] builds a workspace binary (once per test process, in the profile the
//! tests run in) and returns its path; [`run_bounded`] runs it with a hard time
//! limit and kills it on expiry, so no test can hang.

pub mod netns;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

static BUILT: Mutex<Vec<String>> = Mutex::new(Vec::new());

/// Path of binary `name` of package `package`, built if needed.
///
/// The first call of a test process builds every binary of the workspace in one
/// `cargo build --workspace --bins`: one feature resolution for all of them, so the
/// heavy shared dependencies (zenoh, tokio) are compiled once, not once per package.
/// `package` is checked to be a workspace member that has that binary.
///
/// # Panics
/// If the build fails.
pub fn bin(package: &str, name: &str) -> PathBuf {
    // target/<profile>/deps/<test-exe> → target/<profile>
    let exe = std::env::current_exe().expect("current exe");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf();
    let release = profile_dir.file_name().is_some_and(|n| n == "release");
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    if built.is_empty() {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(root())
            .args(["build", "--quiet", "--workspace", "--bins"]);
        without_cargo_test_env(&mut cmd);
        if release {
            cmd.arg("--release");
        }
        let st = cmd.status().expect("run cargo build");
        assert!(st.success(), "cargo build --workspace --bins failed");
        built.push("workspace".to_string());
    }
    let path = profile_dir.join(name);
    assert!(
        path.is_file() && root().join(package).join("Cargo.toml").is_file(),
        "no binary `{name}` of package `{package}` was built ({})",
        path.display()
    );
    path
}

/// Removes from `cmd` the variables `cargo test` gives this process (the test crate's
/// CARGO_MANIFEST_DIR, CARGO_PKG_*, OUT_DIR, …), for a nested cargo build: build
/// scripts that rerun on those (ring does) would see them change between the nested
/// build and a plain `cargo build` and rebuild half the dependency tree (zenoh
/// included) each time.
pub fn without_cargo_test_env(cmd: &mut Command) {
    for (k, _) in std::env::vars_os() {
        let k = k.to_string_lossy();
        let set_by_cargo_test = k.starts_with("CARGO_PKG_")
            || k.starts_with("CARGO_BIN_EXE_")
            || matches!(
                k.as_ref(),
                "CARGO_MANIFEST_DIR"
                    | "CARGO_MANIFEST_PATH"
                    | "CARGO_MANIFEST_LINKS"
                    | "CARGO_CRATE_NAME"
                    | "CARGO_BIN_NAME"
                    | "CARGO_PRIMARY_PACKAGE"
                    | "CARGO_TARGET_TMPDIR"
                    | "CARGO_RUSTC_CURRENT_DIR"
                    | "OUT_DIR"
            );
        if set_by_cargo_test {
            cmd.env_remove(k.as_ref());
        }
    }
}

/// The rows of a CSV file the binaries write (header skipped, fields split on commas).
///
/// # Panics
/// If the file cannot be read.
pub fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

/// Runs `cmd` with a hard `limit`; kills it and panics if it runs past the limit. Its
/// output is read while it runs (a child writing more than a pipe holds would otherwise
/// block until the limit).
pub fn run_bounded(mut cmd: Command, limit: Duration) -> Output {
    use std::io::Read;
    cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("spawn");
    let drain = |r: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut r) = r {
                let _ = r.read_to_end(&mut buf);
            }
            buf
        })
    };
    let out = drain(
        child
            .stdout
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    let err = drain(
        child
            .stderr
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    let start = Instant::now();
    let status = loop {
        match child.try_wait().expect("wait") {
            Some(st) => break st,
            None if start.elapsed() > limit => {
                let _ = child.kill();
                let _ = child.wait();
                let stderr = err.join().unwrap_or_default();
                panic!(
                    "{cmd:?} ran past {limit:?}; stderr:\n{}",
                    String::from_utf8_lossy(&stderr)
                );
            }
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    Output {
        status,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
    }
}

/// A fresh, empty directory `<suite>-<name>-<pid>` under the target's temp dir.
pub fn fresh_dir(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("starling-{suite}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// A child process whose stdout/stderr go to files; killed on drop.
pub struct Proc {
    /// Name used in messages and file names.
    pub name: String,
    /// The process.
    pub child: Child,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Proc {
    /// Starts `cmd` in the repository root, stdout/stderr to `dir/<name>.stdout|stderr`.
    pub fn start(mut cmd: Command, dir: &Path, name: &str) -> Proc {
        let stdout = dir.join(format!("{name}.stdout"));
        let stderr = dir.join(format!("{name}.stderr"));
        cmd.current_dir(root())
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).expect("stdout file"))
            .stderr(std::fs::File::create(&stderr).expect("stderr file"));
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc {
            name: name.to_string(),
            child,
            stdout,
            stderr,
        }
    }

    /// Everything written to stdout so far.
    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    /// Everything written to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Whether it has not exited yet.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Waits for the process to exit; kills it and panics past `limit`.
    pub fn wait(&mut self, limit: Duration) -> ExitStatus {
        let t = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().expect("try_wait") {
                return st;
            }
            if t.elapsed() > limit {
                self.kill();
                panic!(
                    "{} ran past {limit:?}; stderr:\n{}",
                    self.name,
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for a successful exit.
    pub fn wait_ok(&mut self, limit: Duration) {
        let st = self.wait(limit);
        assert!(
            st.success(),
            "{} exited with {st}; stderr:\n{}",
            self.name,
            self.stderr()
        );
    }

    /// SIGKILL (no goodbye on the wire) and reap.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The Python interpreter with the test peers (eclipse-zenoh, pymavlink, mavsdk), or a
/// failure that says how to get one: `$STARLING_PYTHON` if set, else `.venv/bin/python`
/// in the repository root. `modules` are the imports the caller needs.
///
/// # Panics
/// If the interpreter cannot import every module in `modules`.
pub fn python(modules: &[&str]) -> PathBuf {
    let (py, from) = match std::env::var_os("STARLING_PYTHON") {
        Some(p) => (PathBuf::from(p), "$STARLING_PYTHON"),
        None => (root().join(".venv/bin/python"), ".venv/bin/python"),
    };
    let imports = format!("import {}", modules.join(", "));
    let ok = Command::new(&py)
        .args(["-c", &imports])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} ({from}) cannot `{imports}`: run `.ci/run`, or in the repository root \
         `python3 -m venv .venv && .venv/bin/pip install -r tests/python/requirements.txt` \
         (or point STARLING_PYTHON at an interpreter that has them)",
        py.display()
    );
    py
}

/// `trainer replay FILE --json` of a recording, checked against the JSON the run printed:
/// every field the replay prints has the run's value. The same for the recording made
/// again from it at every tick (`trainer replay FILE --record AGAIN`), which must hold
/// the same inputs and metrics, failsafes included.
///
/// # Panics
/// If a replay fails or a field differs.
pub fn assert_replay_matches(recording: &Path, run: &serde_json::Value) {
    let mut again = recording.as_os_str().to_owned();
    again.push(".every-tick.mcap");
    let again = PathBuf::from(again);
    for (file, record) in [(recording, Some(&again)), (&again, None)] {
        let mut c = Command::new(bin("trainer", "trainer"));
        c.current_dir(root()).arg("replay").arg(file).arg("--json");
        if let Some(r) = record {
            c.arg("--record").arg(r);
        }
        let out = run_bounded(c, Duration::from_secs(120));
        assert!(
            out.status.success(),
            "replay of {}: {}",
            file.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).expect("replay JSON");
        let r = r.as_object().expect("replay JSON object");
        assert!(r.len() > 10, "{r:?}");
        for (k, v) in r {
            assert_eq!(
                &run[k],
                v,
                "{k}: the run printed {} , the replay of {} {v}",
                run[k],
                file.display()
            );
        }
    }
}

/// A training run's `metrics.csv` without its timing columns (what must be the same
/// bits on every machine and in every process layout), header included.
pub fn metrics_without_timings(out: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let timing = [
        "wall_s",
        "env_s",
        "infer_s",
        "update_s",
        "agent_steps_per_s",
    ];
    let keep: Vec<usize> = (0..header.len())
        .filter(|k| !timing.contains(&header[*k]))
        .collect();
    text.lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            keep.iter().map(|k| f[*k]).collect::<Vec<_>>().join(",")
        })
        .collect()
}
