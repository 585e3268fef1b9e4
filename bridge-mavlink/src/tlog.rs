//! `--record FILE.tlog`: one vehicle's raw MAVLink traffic, both directions, as a
//! telemetry log — the format MAVProxy writes and QGroundControl, MAVExplorer and
//! pymavlink's `mavlogfile` read. Every frame is one record: the time it was received or
//! sent, as a big-endian u64 of microseconds since the Unix epoch, then the frame's bytes
//! exactly as they were on the wire (its signature too, when signed).
//!
//! Received frames are logged as the reader returns them (after the signature check:
//! frames the bridge drops are not in the log); sent frames are logged with the bytes
//! the bridge framed and wrote ([`crate::link::Framer`]), only when the write went out.
//!
//! The log is written to `FILE.partial`, flushed once a second (a crash loses at most
//! the last second, and the file up to there reads as a tlog), and renamed to `FILE`
//! when the bridge stops.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

/// An open telemetry log.
pub struct Tlog {
    path: PathBuf,
    partial: PathBuf,
    inner: Mutex<Inner>,
}

struct Inner {
    w: Option<BufWriter<File>>,
    frames: u64,
    error: Option<String>,
}

/// Microseconds since the Unix epoch, now.
fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// `path` with `.partial` appended.
fn partial_of(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".partial");
    PathBuf::from(s)
}

impl Tlog {
    /// Creates `path.partial` (its folder must exist).
    pub fn create(path: &Path) -> io::Result<Tlog> {
        let partial = partial_of(path);
        let f = File::create(&partial).map_err(|e| {
            io::Error::new(e.kind(), format!("creating {}: {e}", partial.display()))
        })?;
        Ok(Tlog {
            path: path.to_owned(),
            partial,
            inner: Mutex::new(Inner {
                w: Some(BufWriter::with_capacity(64 * 1024, f)),
                frames: 0,
                error: None,
            }),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Appends one frame, stamped now. A write error stops the log and is kept for
    /// [`Tlog::finish`] (the frames before it stay in the file).
    pub fn frame(&self, bytes: &[u8]) {
        let mut g = self.lock();
        let Some(w) = g.w.as_mut() else { return };
        let r = w
            .write_all(&unix_us().to_be_bytes())
            .and_then(|()| w.write_all(bytes));
        match r {
            Ok(()) => g.frames += 1,
            Err(e) => {
                g.error = Some(format!("writing {}: {e}", self.partial.display()));
                g.w = None;
            }
        }
    }

    /// Writes what is buffered to the file.
    pub fn flush(&self) {
        let mut g = self.lock();
        if let Some(w) = g.w.as_mut() {
            if let Err(e) = w.flush() {
                g.error = Some(format!("writing {}: {e}", self.partial.display()));
                g.w = None;
            }
        }
    }

    /// Frames logged so far.
    pub fn frames(&self) -> u64 {
        self.lock().frames
    }

    /// Flushes, syncs and renames `FILE.partial` to `FILE`; returns the frame count, or
    /// the first error (the `.partial` file then keeps what was written).
    pub fn finish(&self) -> Result<u64, String> {
        let mut g = self.lock();
        if let Some(e) = &g.error {
            return Err(e.clone());
        }
        let Some(w) = g.w.take() else {
            return Err(format!("{} was already finished", self.path.display()));
        };
        let f = w
            .into_inner()
            .map_err(|e| format!("writing {}: {}", self.partial.display(), e.error()))?;
        f.sync_all()
            .map_err(|e| format!("syncing {}: {e}", self.partial.display()))?;
        std::fs::rename(&self.partial, &self.path).map_err(|e| {
            format!(
                "renaming {} to {}: {e}",
                self.partial.display(),
                self.path.display()
            )
        })?;
        Ok(g.frames)
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn records_are_a_big_endian_microsecond_stamp_then_the_frame() {
        let dir = std::env::temp_dir().join(format!("tlog-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.tlog");
        let before = unix_us();
        let t = Tlog::create(&path).unwrap();
        t.frame(&[0xFD, 1, 2]);
        t.frame(&[0xFD, 9]);
        assert!(partial_of(&path).exists() && !path.exists());
        assert_eq!(t.finish().unwrap(), 2);
        let after = unix_us();
        let b = std::fs::read(&path).unwrap();
        assert_eq!(b.len(), 8 + 3 + 8 + 2);
        let stamp = u64::from_be_bytes(b[0..8].try_into().unwrap());
        assert!(
            before <= stamp && stamp <= after,
            "{before} {stamp} {after}"
        );
        assert_eq!(&b[8..11], &[0xFD, 1, 2]);
        let stamp2 = u64::from_be_bytes(b[11..19].try_into().unwrap());
        assert!(stamp <= stamp2 && stamp2 <= after);
        assert_eq!(&b[19..], &[0xFD, 9]);
        assert!(!partial_of(&path).exists());
        assert!(t.finish().is_err(), "finishing twice is an error");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
