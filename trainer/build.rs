//! Records the commit the trainer is built from (`STARLING_BUILD_COMMIT`, written into
//! every checkpoint's `git_commit`): `git rev-parse HEAD` of the workspace, with
//! `-dirty` when tracked files differ from it, or `unknown` outside a git checkout.
//! Re-run when HEAD, the index or any workspace crate's sources change, so a rebuild
//! after an edit or a commit records the tree it was built from.

use std::path::Path;
use std::process::Command;

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(args)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let root = Path::new(&manifest).parent().unwrap_or(Path::new("."));
    for f in ["Cargo.toml", "Cargo.lock"] {
        println!("cargo:rerun-if-changed={}", root.join(f).display());
    }
    if let Ok(entries) = std::fs::read_dir(root) {
        for e in entries.flatten() {
            let p = e.path();
            if p.join("Cargo.toml").is_file() {
                println!("cargo:rerun-if-changed={}", p.join("Cargo.toml").display());
                println!("cargo:rerun-if-changed={}", p.join("src").display());
            }
        }
    }
    let commit = match git(root, &["rev-parse", "--absolute-git-dir"]) {
        Some(dir) => {
            let dir = Path::new(&dir);
            for f in ["HEAD", "index", "packed-refs"] {
                println!("cargo:rerun-if-changed={}", dir.join(f).display());
            }
            if let Some(r) = git(root, &["symbolic-ref", "-q", "HEAD"]) {
                println!("cargo:rerun-if-changed={}", dir.join(r).display());
            }
            match git(root, &["rev-parse", "HEAD"]) {
                Some(head) => {
                    let dirty = git(root, &["status", "--porcelain", "--untracked-files=no"])
                        .is_some_and(|s| !s.is_empty());
                    if dirty {
                        format!("{head}-dirty")
                    } else {
                        head
                    }
                }
                None => "unknown".into(),
            }
        }
        None => "unknown".into(),
    };
    println!("cargo:rustc-env=STARLING_BUILD_COMMIT={commit}");
}
