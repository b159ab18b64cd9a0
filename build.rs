//! Build script: records the git commit the program was built from as
//! `SHEARZONE_GIT_COMMIT` (`shearzone::GIT_COMMIT`, `shearzone --version`).
//! Outside a git checkout (a crates.io tarball, no `git` installed) the commit
//! is `unknown`; the build never fails for it.

use std::path::Path;
use std::process::Command;

fn main() {
    let commit = Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty() && s.chars().all(|c| c.is_ascii_hexdigit()))
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=SHEARZONE_GIT_COMMIT={commit}");
    // Rerun when HEAD moves: HEAD itself (a checkout) and the ref it names (a
    // commit on the branch). In a worktree `.git` is a file naming the real
    // git directory; `git rev-parse --git-dir` finds it either way.
    let git_dir = Command::new("git")
        .args(["rev-parse", "--git-dir"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_owned());
    println!("cargo:rerun-if-changed=build.rs");
    if let Some(dir) = git_dir {
        let dir = Path::new(&dir);
        let head = dir.join("HEAD");
        println!("cargo:rerun-if-changed={}", head.display());
        if let Ok(text) = std::fs::read_to_string(&head)
            && let Some(r) = text.strip_prefix("ref: ")
        {
            let r = r.trim();
            // A worktree's refs live in the common git directory.
            let common = Command::new("git")
                .args(["rev-parse", "--git-common-dir"])
                .output()
                .ok()
                .filter(|o| o.status.success())
                .and_then(|o| String::from_utf8(o.stdout).ok())
                .map(|s| s.trim().to_owned());
            for base in [Some(dir.to_path_buf()), common.map(Into::into)]
                .into_iter()
                .flatten()
            {
                let f = base.join(r);
                if f.exists() {
                    println!("cargo:rerun-if-changed={}", f.display());
                } else if let Some(d) = f.parent().filter(|d| d.is_dir()) {
                    // A packed ref becomes a loose file at the next commit.
                    println!("cargo:rerun-if-changed={}", d.display());
                }
                let packed = base.join("packed-refs");
                if packed.exists() {
                    println!("cargo:rerun-if-changed={}", packed.display());
                }
            }
        }
    }
}
