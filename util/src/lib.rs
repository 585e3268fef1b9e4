//! # starling-util — small helpers shared by Starling's crates
//!
//! Std only, no dependencies, so any crate of the workspace can use it:
//!
//! - [`percentile`]: the nearest-rank percentile of sorted samples, used for the latency
//!   figures of `sim-server` and `bridge-mavlink`;
//! - [`write_atomic`]: write a file through a temporary file in the same directory, fsync and
//!   rename, so a reader sees the old content or the new, never a torn file.
//!
//! ```
//! let mut samples = vec![3.0, 1.0, 2.0];
//! samples.sort_by(f64::total_cmp);
//! assert_eq!(starling_util::percentile(&samples, 0.5), Some(2.0));
//! ```

use std::ffi::OsString;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The nearest-rank percentile `q` (0 = minimum, 0.5 = median, 1 = maximum) of `sorted`.
///
/// `sorted` must be sorted ascending (e.g. with `sort_by(f64::total_cmp)`); the result is the
/// sample at index `round((len - 1) * q)`, so it is always one of the samples, never an
/// interpolation. `q` outside `[0, 1]` is clamped to it (a NaN `q` gives the minimum).
/// `None` when `sorted` is empty.
///
/// ```
/// use starling_util::percentile;
/// let s = [10.0, 20.0, 30.0, 40.0, 50.0];
/// assert_eq!(percentile(&s, 0.25), Some(20.0)); // index round(4 * 0.25) = 1
/// assert_eq!(percentile(&s, 0.99), Some(50.0)); // index round(3.96) = 4
/// assert_eq!(percentile(&[], 0.5), None);
/// ```
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    let last = sorted.len().checked_sub(1)?;
    // `clamp` keeps NaN, which would cast to index 0: say so explicitly.
    let q = if q.is_nan() { 0.0 } else { q.clamp(0.0, 1.0) };
    // In [0, last] because q is in [0, 1]; the cast cannot truncate a valid index.
    let i = ((last as f64) * q).round() as usize;
    sorted.get(i.min(last)).copied()
}

/// Writes `bytes` to `path` atomically.
///
/// The bytes go to a temporary file in the same directory, named `path`'s file name with
/// `.tmp` appended (`run.json` → `run.json.tmp`), which is written, flushed to disk
/// (`sync_all`) and then renamed over `path`. A reader therefore sees either the old file or
/// the complete new one.
///
/// # Errors
///
/// Any failure of creating, writing, syncing or renaming. The temporary file is removed, and the
/// returned error keeps the original [`io::ErrorKind`] with a message naming the step and the
/// path, e.g. `writing /x/y.json.tmp: No space left on device`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = tmp_path(path);
    let result = write_then_rename(&tmp, path, bytes);
    if result.is_err() {
        // Best effort: the temp file may not exist (create failed) or be gone already.
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `path` with `.tmp` appended to its full file name.
fn tmp_path(path: &Path) -> PathBuf {
    let mut tmp = OsString::from(path.as_os_str());
    tmp.push(".tmp");
    PathBuf::from(tmp)
}

fn write_then_rename(tmp: &Path, path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut f = File::create(tmp).map_err(context("creating", tmp))?;
    f.write_all(bytes).map_err(context("writing", tmp))?;
    f.sync_all().map_err(context("syncing", tmp))?;
    drop(f);
    std::fs::rename(tmp, path).map_err(|e| {
        io::Error::new(
            e.kind(),
            format!("renaming {} to {}: {e}", tmp.display(), path.display()),
        )
    })
}

/// Wraps an error with the step and the path, keeping its kind.
fn context<'a>(step: &'a str, path: &'a Path) -> impl FnOnce(io::Error) -> io::Error + 'a {
    move |e| io::Error::new(e.kind(), format!("{step} {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    // Hand-computed: index = round((len - 1) * q), ties away from zero.
    #[test]
    fn percentile_nearest_rank() {
        let s = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&s, 0.0), Some(1.0)); // round(0) = 0
        assert_eq!(percentile(&s, 0.5), Some(3.0)); // round(1.5) = 2
        assert_eq!(percentile(&s, 0.4), Some(2.0)); // round(1.2) = 1
        assert_eq!(percentile(&s, 0.99), Some(4.0)); // round(2.97) = 3
        assert_eq!(percentile(&s, 1.0), Some(4.0)); // round(3) = 3
        let s: Vec<f64> = (1..=101).map(f64::from).collect();
        assert_eq!(percentile(&s, 0.5), Some(51.0)); // round(50) = 50
        assert_eq!(percentile(&s, 0.99), Some(100.0)); // round(99) = 99
        assert_eq!(percentile(&s, 0.125), Some(14.0)); // round(12.5) = 13
    }

    #[test]
    fn percentile_empty_and_one_sample() {
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&[], 0.0), None);
        for q in [0.0, 0.5, 0.99, 1.0] {
            assert_eq!(percentile(&[7.5], q), Some(7.5));
        }
    }

    #[test]
    fn percentile_clamps_q() {
        let s = [1.0, 2.0, 3.0];
        assert_eq!(percentile(&s, -0.5), Some(1.0));
        assert_eq!(percentile(&s, 1.5), Some(3.0));
        assert_eq!(percentile(&s, f64::INFINITY), Some(3.0));
        assert_eq!(percentile(&s, f64::NEG_INFINITY), Some(1.0));
        assert_eq!(percentile(&s, f64::NAN), Some(1.0));
    }

    /// A fresh, empty directory under the system temp dir.
    fn tmpdir(tag: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("starling-util-test-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("create test dir");
        d
    }

    #[test]
    fn write_atomic_writes_and_replaces() {
        let d = tmpdir("replace");
        let p = d.join("out.json");
        write_atomic(&p, b"first").expect("first write");
        assert_eq!(std::fs::read(&p).expect("read"), b"first");
        write_atomic(&p, b"second, longer").expect("second write");
        assert_eq!(std::fs::read(&p).expect("read"), b"second, longer");
        write_atomic(&p, b"").expect("empty write");
        assert_eq!(std::fs::read(&p).expect("read"), b"");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn write_atomic_leaves_no_temp_file() {
        let d = tmpdir("notemp");
        let p = d.join("report.md");
        write_atomic(&p, b"# report").expect("write");
        let tmp = d.join("report.md.tmp");
        assert_eq!(tmp_path(&p), tmp);
        assert!(!tmp.exists());
        let names: Vec<_> = std::fs::read_dir(&d)
            .expect("read dir")
            .map(|e| e.expect("dir entry").file_name())
            .collect();
        assert_eq!(names, vec![OsString::from("report.md")]);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn write_atomic_missing_directory_names_the_path() {
        let d = tmpdir("missing");
        let p = d.join("no-such-dir").join("out.csv");
        let e = write_atomic(&p, b"x").expect_err("directory does not exist");
        assert_eq!(e.kind(), io::ErrorKind::NotFound);
        let msg = e.to_string();
        let tmp = d.join("no-such-dir").join("out.csv.tmp");
        assert!(msg.starts_with("creating "), "{msg}");
        assert!(msg.contains(&tmp.display().to_string()), "{msg}");
        assert!(!tmp.exists());
        assert!(!p.exists());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn write_atomic_rename_failure_removes_temp_file() {
        // The target is a non-empty directory: create and write succeed, rename fails.
        let d = tmpdir("renamefail");
        let p = d.join("target");
        std::fs::create_dir_all(p.join("inside")).expect("create target dir");
        let e = write_atomic(&p, b"x").expect_err("cannot rename over a directory");
        let msg = e.to_string();
        assert!(msg.starts_with("renaming "), "{msg}");
        assert!(msg.contains(&p.display().to_string()), "{msg}");
        assert!(!d.join("target.tmp").exists());
        let _ = std::fs::remove_dir_all(&d);
    }
}
