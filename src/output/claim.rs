//! Claim: one process's hold on an output folder OUT, from the pre-flight
//! before the first realization to the final rename.
//!
//! A claim touches only OUT and its siblings named `.NAME.*` (NAME = OUT's
//! last component): the lock `.NAME.lock`, the temporary `.NAME.tmp-PID-…`
//! the result is written into, `.NAME.old-PID-…` while a replaced result is
//! being removed, and the checkpoint `.NAME.partial` (see
//! [`crate::study::checkpoint`]). Acquiring it checks, before any work:
//!
//! - OUT is absent, an empty folder, or a shearzone output folder (it holds
//!   the [`MARKER`] file the program writes); a shearzone folder is replaced
//!   only with `force`, anything else never. A symlinked OUT is followed: the
//!   result goes into the link's target, the link itself is never replaced.
//! - No other shearzone process holds OUT (an exclusive lock on `.NAME.lock`;
//!   a second run stops at once and names the holder).
//! - The parent folder is writable (the temporary is created now) and its
//!   file system has room for the estimated output.
//! - Temporaries left by processes that no longer run are removed, with a
//!   notice.
//!
//! Dropping a claim removes its temporary and its lock, so a failed run
//! leaves nothing behind; [`remove_temporaries`] does the same for a process
//! that must exit at once (a second Ctrl-C).

use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::observer::{Notice, Observer};

/// The file that marks a folder as a shearzone output (run, sweep, figure or
/// Slurm study).
pub const MARKER: &str = ".shearzone-output";

/// What an output folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputKind {
    /// `shearzone run`.
    Run,
    /// `shearzone sweep`.
    Sweep,
    /// `shearzone figure`.
    Figure,
    /// `shearzone slurm`: a study folder (scripts, the shards, the merged result).
    Study,
}

/// Temporaries and locks of live claims, for [`remove_temporaries`].
static LIVE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn register(p: &Path) {
    if let Ok(mut l) = LIVE.lock() {
        l.push(p.to_path_buf());
    }
}

fn unregister(p: &Path) {
    if let Ok(mut l) = LIVE.lock() {
        l.retain(|q| q != p);
    }
}

/// Removes the temporaries and lock files of every live claim of this
/// process, for a process about to exit without unwinding (a second
/// interrupt). Checkpoints are kept: they are what `resume` continues from.
pub fn remove_temporaries() {
    let paths = LIVE.lock().map(|l| l.clone()).unwrap_or_default();
    for p in paths {
        if p.is_dir() {
            let _ = fs::remove_dir_all(&p);
        } else {
            let _ = fs::remove_file(&p);
        }
    }
}

/// A held output folder. See the module documentation.
#[derive(Debug)]
pub struct Claim {
    out: PathBuf,
    parent: PathBuf,
    name: String,
    force: bool,
    kind: OutputKind,
    lock: Option<(File, PathBuf)>,
    tmp: PathBuf,
}

fn usage(out: &Path, why: impl std::fmt::Display) -> Error {
    Error::Usage(format!("--out {}: {why}", out.display()))
}

/// Whether a process with this id runs (on this machine).
fn alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

impl Claim {
    /// Runs the pre-flight checks of the module documentation and holds OUT.
    /// `need_bytes` is the estimated size of everything the run will write.
    pub fn acquire(
        out: &Path,
        force: bool,
        kind: OutputKind,
        need_bytes: u64,
        obs: &dyn Observer,
    ) -> Result<Claim> {
        let out = resolve(out)?;
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| usage(&out, "names no folder"))?;
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        check_existing(&out, force)?;
        fs::create_dir_all(&parent)
            .map_err(|e| usage(&out, format!("cannot create {}: {e}", parent.display())))?;
        let lock = lock(&out, &parent, &name)?;
        let mut claim = Claim {
            out,
            parent,
            name,
            force,
            kind,
            lock: Some(lock),
            tmp: PathBuf::new(),
        };
        claim.remove_stale(obs);
        let stamp = format!(
            "{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0)
        );
        let tmp = claim.sibling(&format!("tmp-{stamp}"));
        fs::create_dir(&tmp).map_err(|e| {
            usage(
                &claim.out,
                format!("cannot write into {}: {e}", claim.parent.display()),
            )
        })?;
        register(&tmp);
        claim.tmp = tmp;
        claim.require_space(need_bytes)?;
        Ok(claim)
    }

    /// Refuses (exit 2) when OUT's file system has less than `need_bytes`
    /// free, or when its free space cannot be read (an unreadable file
    /// system is no place for hours of work). `resume` calls it again once
    /// it knows the scenario.
    pub fn require_space(&self, need_bytes: u64) -> Result<()> {
        let free = fs4::available_space(&self.parent).map_err(|e| {
            usage(
                &self.out,
                format!(
                    "cannot read the free space of {}'s file system: {e}",
                    self.parent.display()
                ),
            )
        })?;
        if free < need_bytes {
            return Err(usage(
                &self.out,
                format!(
                    "{:.1} MiB free on its file system, the run needs about {:.1} MiB",
                    free as f64 / 1048576.0,
                    need_bytes as f64 / 1048576.0
                ),
            ));
        }
        Ok(())
    }

    /// The folder the result goes to (a symlink's target when OUT is one).
    pub fn out(&self) -> &Path {
        &self.out
    }

    /// The sibling `.NAME.SUFFIX` of OUT.
    pub fn sibling(&self, suffix: &str) -> PathBuf {
        self.parent.join(format!(".{}.{suffix}", self.name))
    }

    /// Fills the temporary folder, marks it as a shearzone output and renames
    /// it to OUT (replacing a shearzone output there when `force`). On error
    /// nothing at OUT changes and the temporary is removed.
    pub fn commit(
        mut self,
        obs: &dyn Observer,
        fill: impl FnOnce(&Path) -> Result<()>,
    ) -> Result<PathBuf> {
        let tmp = self.tmp.clone();
        fill(&tmp)?;
        let marker = tmp.join(MARKER);
        let body = serde_json::json!({
            "kind": self.kind,
            "version": env!("CARGO_PKG_VERSION"),
        });
        fs::write(&marker, body.to_string() + "\n").map_err(|e| Error::io(&marker, e))?;
        check_existing(&self.out, self.force)?;
        if is_nonempty_dir(&self.out)? {
            let old = self.sibling(&format!("old-{}", std::process::id()));
            register(&old);
            fs::rename(&self.out, &old).map_err(|e| Error::io(&self.out, e))?;
            let moved = fs::rename(&tmp, &self.out).map_err(|e| Error::io(&self.out, e));
            if moved.is_err() {
                // Put the old result back; the temporary goes with the claim.
                let _ = fs::rename(&old, &self.out);
                unregister(&old);
                return moved.map(|()| PathBuf::new());
            }
            // The new result is in place; failing to delete the old one must
            // not report the run as failed.
            if let Err(e) = fs::remove_dir_all(&old) {
                obs.notice(Notice::Warning(format!(
                    "could not remove the replaced {}: {e}",
                    old.display()
                )));
            }
            unregister(&old);
        } else {
            fs::rename(&tmp, &self.out).map_err(|e| Error::io(&self.out, e))?;
        }
        unregister(&tmp);
        self.tmp = PathBuf::new();
        if let Ok(d) = File::open(&self.parent) {
            let _ = d.sync_all();
        }
        Ok(self.out.clone())
    }

    /// Removes `.NAME.tmp-PID-…` and `.NAME.old-PID-…` of processes that no
    /// longer run (with the lock held, no live shearzone writes them).
    fn remove_stale(&self, obs: &dyn Observer) {
        let Ok(entries) = fs::read_dir(&self.parent) else {
            return;
        };
        for e in entries.flatten() {
            let file = e.file_name().to_string_lossy().into_owned();
            let Some(rest) = file.strip_prefix(&format!(".{}.", self.name)) else {
                continue;
            };
            let Some(pid) = rest
                .strip_prefix("tmp-")
                .or_else(|| rest.strip_prefix("old-"))
                .and_then(|r| r.split('-').next())
                .and_then(|p| p.parse::<u32>().ok())
            else {
                continue;
            };
            if pid == std::process::id() || alive(pid) {
                continue;
            }
            if fs::remove_dir_all(e.path()).is_ok() {
                obs.notice(Notice::Info(format!(
                    "removed {}, a temporary left by process {pid}, which no longer runs",
                    e.path().display()
                )));
            }
        }
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            let _ = fs::remove_dir_all(&self.tmp);
            unregister(&self.tmp);
        }
        if let Some((file, path)) = self.lock.take() {
            // Remove the lock file while still holding the lock, so that a
            // process that opened it meanwhile sees a stale inode (`lock`
            // checks for that) instead of a lock that nobody holds.
            let _ = fs::remove_file(&path);
            unregister(&path);
            drop(file);
        }
    }
}

/// The sibling `.NAME.SUFFIX` of `out` (a symlinked `out` followed), where
/// a claim on `out` keeps its lock, temporaries and checkpoint.
pub fn sibling_of(out: &Path, suffix: &str) -> PathBuf {
    let out = resolve(out).unwrap_or_else(|_| out.to_path_buf());
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    parent.join(format!(".{name}.{suffix}"))
}

/// OUT with a symlink followed (to an existing target folder).
fn resolve(out: &Path) -> Result<PathBuf> {
    if out.as_os_str().is_empty() {
        return Err(Error::Usage("--out: an empty path".into()));
    }
    // `DIR/.` is `DIR`: a path whose last component is `.` cannot be
    // renamed into place. `components()` drops non-leading `.`s.
    let out: PathBuf = out.components().collect();
    let out = out.as_path();
    match fs::symlink_metadata(out) {
        Ok(m) if m.file_type().is_symlink() => fs::canonicalize(out)
            .map_err(|e| usage(out, format!("a symlink whose target cannot be used: {e}"))),
        _ => Ok(out.to_path_buf()),
    }
}

fn is_nonempty_dir(dir: &Path) -> Result<bool> {
    match fs::read_dir(dir) {
        Ok(mut it) => Ok(it.next().is_some()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(Error::io(dir, e)),
    }
}

/// Whether a folder is a shearzone output (holds the [`MARKER`]).
/// Whether a folder is a shearzone output: it holds the [`MARKER`] file,
/// and that file is the JSON shearzone writes (`kind` and `version`), so an
/// empty file of that name does not make a folder replaceable.
pub fn is_output(dir: &Path) -> bool {
    std::fs::read(dir.join(MARKER))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v["kind"].is_string() && v["version"].is_string())
}

/// Whether `dir` holds a result that a partial one must not replace: any
/// non-empty folder except a run's partial result (its `summary.json` says
/// `"complete": false`). `--force` replaces such a result only with a
/// complete one; a run stopped early keeps its state in the checkpoint
/// beside it instead.
pub fn holds_complete_result(dir: &Path) -> bool {
    let partial = std::fs::read(dir.join("summary.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v["complete"] == false);
    !partial && is_nonempty_dir(dir).unwrap_or(true)
}

/// OUT may be written: absent, an empty folder, or (with `force`) a
/// shearzone output that does not contain the working directory.
fn check_existing(dir: &Path, force: bool) -> Result<()> {
    let meta = match fs::metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(usage(dir, e)),
    };
    if !meta.is_dir() {
        return Err(usage(dir, "exists and is not a directory"));
    }
    if !is_nonempty_dir(dir)? {
        return Ok(());
    }
    if !force {
        return Err(Error::OutputExists(dir.to_path_buf()));
    }
    if !is_output(dir) {
        return Err(usage(
            dir,
            format!(
                "is not a shearzone output folder (it has no {MARKER} file); \
                 refusing to replace it, even with --force"
            ),
        ));
    }
    let cwd = std::env::current_dir().map_err(|e| Error::io(".", e))?;
    let target = fs::canonicalize(dir).map_err(|e| Error::io(dir, e))?;
    if cwd.starts_with(&target) {
        return Err(usage(
            dir,
            "cannot replace the current directory or one that contains it",
        ));
    }
    Ok(())
}

/// Takes the exclusive lock `.NAME.lock` and writes who holds it.
fn lock(out: &Path, parent: &Path, name: &str) -> Result<(File, PathBuf)> {
    let path = parent.join(format!(".{name}.lock"));
    for _ in 0..20 {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| usage(out, format!("cannot create {}: {e}", path.display())))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                return Err(usage(
                    out,
                    format!(
                        "another shearzone process is writing it ({}); wait for it to end \
                         or choose another --out",
                        if holder.is_empty() {
                            "holder unknown"
                        } else {
                            holder
                        }
                    ),
                ));
            }
            Err(fs::TryLockError::Error(e)) => {
                return Err(usage(out, format!("cannot lock {}: {e}", path.display())));
            }
        }
        // The holder before us may have removed the file after we opened it:
        // then our lock is on a deleted inode; open the new file again.
        if !same_file(&file, &path) {
            continue;
        }
        let holder = format!(
            "pid {} since {} s after the epoch: {}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            std::env::args().collect::<Vec<_>>().join(" ")
        );
        let _ = file.set_len(0);
        let _ = file.rewind();
        let _ = file.write_all(holder.as_bytes());
        register(&path);
        return Ok((file, path));
    }
    Err(usage(out, "the lock file keeps changing; try again"))
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_: &File, path: &Path) -> bool {
    path.exists()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observer::Silent;

    #[test]
    fn a_second_claim_is_refused_and_names_the_holder() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("r");
        let a = Claim::acquire(&out, false, OutputKind::Run, 0, &Silent).unwrap();
        let e = Claim::acquire(&out, false, OutputKind::Run, 0, &Silent).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("another shearzone process"), "{msg}");
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert!(e.is_input_error());
        drop(a);
        // Released: the lock and the temporary are gone, a new claim works.
        let names: Vec<_> = fs::read_dir(d.path()).unwrap().flatten().collect();
        assert!(names.is_empty(), "{names:?}");
        Claim::acquire(&out, false, OutputKind::Run, 0, &Silent).unwrap();
    }

    #[test]
    fn force_replaces_only_shearzone_outputs() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("r");
        fs::create_dir(&out).unwrap();
        fs::write(out.join("precious.txt"), "x").unwrap();
        let e = Claim::acquire(&out, true, OutputKind::Run, 0, &Silent).unwrap_err();
        assert!(e.to_string().contains("not a shearzone output"), "{e}");
        assert!(out.join("precious.txt").exists());
        // An empty file of the marker's name is not the marker.
        fs::write(out.join(MARKER), "").unwrap();
        assert!(Claim::acquire(&out, true, OutputKind::Run, 0, &Silent).is_err());
        fs::remove_file(out.join(MARKER)).unwrap();
        fs::remove_file(out.join("precious.txt")).unwrap();
        // An empty folder is taken without force, and marked.
        let c = Claim::acquire(&out, false, OutputKind::Run, 0, &Silent).unwrap();
        c.commit(&Silent, |t| {
            fs::write(t.join("a"), "1").map_err(|e| Error::io(t, e))
        })
        .unwrap();
        assert!(is_output(&out));
        // Non-empty now: refused without force, replaced with it.
        let e = Claim::acquire(&out, false, OutputKind::Run, 0, &Silent).unwrap_err();
        assert!(matches!(e, Error::OutputExists(_)), "{e}");
        let c = Claim::acquire(&out, true, OutputKind::Run, 0, &Silent).unwrap();
        c.commit(&Silent, |t| {
            fs::write(t.join("b"), "2").map_err(|e| Error::io(t, e))
        })
        .unwrap();
        assert!(out.join("b").exists() && !out.join("a").exists());
        let left: Vec<_> = fs::read_dir(d.path()).unwrap().flatten().collect();
        assert_eq!(left.len(), 1, "{left:?}");
    }

    #[test]
    fn a_symlinked_out_is_written_through_and_kept() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("target");
        fs::create_dir(&target).unwrap();
        let link = d.path().join("link");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let c = Claim::acquire(&link, false, OutputKind::Run, 0, &Silent).unwrap();
        c.commit(&Silent, |t| {
            fs::write(t.join("f"), "1").map_err(|e| Error::io(t, e))
        })
        .unwrap();
        assert!(
            fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert!(target.join("f").exists());
    }

    #[test]
    fn stale_temporaries_are_removed_and_space_is_checked() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("r");
        // A pid far above any real one (pid_max is at most 2^22).
        let stale = d.path().join(".r.tmp-99999999-1");
        fs::create_dir(&stale).unwrap();
        let c = Claim::acquire(&out, false, OutputKind::Run, 0, &Silent).unwrap();
        assert!(!stale.exists());
        drop(c);
        let e = Claim::acquire(&out, false, OutputKind::Run, u64::MAX / 2, &Silent).unwrap_err();
        assert!(e.to_string().contains("MiB free"), "{e}");
        let left: Vec<_> = fs::read_dir(d.path()).unwrap().flatten().collect();
        assert!(left.is_empty(), "{left:?}");
    }

    #[test]
    fn a_trailing_dot_names_the_folder_itself() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("r");
        fs::create_dir(&out).unwrap();
        let c = Claim::acquire(&out.join("."), false, OutputKind::Run, 0, &Silent).unwrap();
        assert_eq!(c.out(), out.as_path());
        c.commit(&Silent, |t| {
            fs::write(t.join("f"), "1").map_err(|e| Error::io(t, e))
        })
        .unwrap();
        assert!(out.join("f").is_file());
    }

    #[test]
    fn a_failed_fill_leaves_nothing() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("r");
        let c = Claim::acquire(&out, false, OutputKind::Run, 0, &Silent).unwrap();
        let e = c.commit(&Silent, |_| Err(Error::Runtime("boom".into())));
        assert!(e.is_err());
        let left: Vec<_> = fs::read_dir(d.path()).unwrap().flatten().collect();
        assert!(left.is_empty(), "{left:?}");
    }
}
