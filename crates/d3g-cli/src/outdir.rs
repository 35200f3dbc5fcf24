//! Output folders written as a set: a run writes into a staging folder beside the target
//! and swaps it in at the end, under a lock, so that a folder holds one complete run — the
//! earlier one or the new one — whatever happens (a crash, SIGKILL, two runs into one
//! `-o`). Also: safe default folder names and the Ctrl-C flag.

use anyhow::{anyhow, bail, Context, Result};
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// A file-name-safe form of a scenario name for default output paths: letters, digits,
/// `-`, `_` and inner `.` are kept, anything else (`/`, `..`, newlines, spaces) becomes `_`,
/// so a shared scenario file cannot make d3g write outside `out/`.
pub fn safe_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    let s = s.trim_start_matches('.').to_string();
    if s.is_empty() {
        "scenario".to_string()
    } else {
        s
    }
}

/// Fails early (before any work) if `dir` cannot be an output folder: it is a file, or a
/// path component above it is a file.
pub fn check_dir_path(dir: &Path) -> Result<()> {
    let mut p = Some(dir);
    while let Some(q) = p {
        if q.exists() && !q.is_dir() {
            bail!(
                "output folder `{}`: `{}` is a file, not a folder",
                dir.display(),
                q.display()
            );
        }
        p = q.parent();
    }
    Ok(())
}

/// An output folder being written: files go into [`OutputDir::path`] (a staging folder);
/// [`OutputDir::commit`] puts them in place at once. Dropped without commit, the staging
/// folder is removed and the target is untouched.
pub struct OutputDir {
    target: PathBuf,
    staging: PathBuf,
    _lock: File,
    committed: bool,
}

impl OutputDir {
    /// Locks `target` against other d3g runs and opens a fresh staging folder for it;
    /// leftovers of killed runs are removed.
    pub fn begin(target: &Path) -> Result<OutputDir> {
        check_dir_path(target)?;
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_else(|| "out".into());
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        fs::create_dir_all(&parent)
            .with_context(|| format!("cannot create folder `{}`", parent.display()))?;
        let lock_path = parent.join(format!(".{name}.lock"));
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .with_context(|| format!("cannot create lock file `{}`", lock_path.display()))?;
        lock.try_lock().map_err(|_| {
            anyhow!(
                "output folder `{}` is being written by another d3g run (lock `{}`); wait for it or choose another -o",
                target.display(),
                lock_path.display()
            )
        })?;
        remove_leftovers(&parent, &name);
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        fs::create_dir_all(&staging)
            .with_context(|| format!("cannot create folder `{}`", staging.display()))?;
        Ok(OutputDir {
            target: target.to_path_buf(),
            staging,
            _lock: lock,
            committed: false,
        })
    }

    /// Where the files are written until [`OutputDir::commit`].
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The folder the files end up in.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Puts the written set in place of the target folder (an atomic exchange where the
    /// system has one), then removes the earlier set.
    pub fn commit(mut self) -> Result<()> {
        if self.target.exists() {
            exchange(&self.staging, &self.target).with_context(|| {
                format!("cannot put the new files into `{}`", self.target.display())
            })?;
            // The staging path now holds the earlier run.
            let _ = fs::remove_dir_all(&self.staging);
        } else {
            fs::rename(&self.staging, &self.target).with_context(|| {
                format!("cannot put the new files into `{}`", self.target.display())
            })?;
        }
        self.committed = true;
        Ok(())
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// Removes staging folders of runs that were killed (we hold the lock: nobody else is
/// writing them).
fn remove_leftovers(parent: &Path, name: &str) {
    let prefix = format!(".{name}.partial-");
    if let Ok(entries) = fs::read_dir(parent) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = fs::remove_dir_all(e.path());
            }
        }
    }
}

/// Swaps two folders atomically (Linux `renameat2(RENAME_EXCHANGE)`); elsewhere, or if the
/// file system refuses, by two renames.
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use std::ffi::CString;
        use std::os::unix::ffi::OsStrExt;
        let ca = CString::new(a.as_os_str().as_bytes())?;
        let cb = CString::new(b.as_os_str().as_bytes())?;
        // SAFETY: both paths are valid NUL-terminated strings; AT_FDCWD resolves them
        // relative to the working directory like `rename`.
        let r = unsafe {
            libc::renameat2(
                libc::AT_FDCWD,
                ca.as_ptr(),
                libc::AT_FDCWD,
                cb.as_ptr(),
                libc::RENAME_EXCHANGE,
            )
        };
        if r == 0 {
            return Ok(());
        }
    }
    let old = a.with_extension("old");
    fs::rename(b, &old)?;
    fs::rename(a, b)?;
    fs::rename(&old, a)
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Whether Ctrl-C (SIGINT) was pressed: learning then stops after the current iteration.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::Relaxed)
}

/// Installs the SIGINT handler: the first Ctrl-C sets [`interrupted`]; a second one exits
/// at once with 130 (the staging folder is left for the next run to remove; the target
/// folder is untouched).
pub fn catch_ctrl_c() {
    #[cfg(unix)]
    {
        extern "C" fn on_sigint(_: libc::c_int) {
            if INTERRUPTED.swap(true, Ordering::SeqCst) {
                // SAFETY: _exit is async-signal-safe.
                unsafe { libc::_exit(130) };
            }
        }
        // SAFETY: the handler only touches an atomic and calls _exit.
        unsafe {
            libc::signal(libc::SIGINT, on_sigint as *const () as libc::sighandler_t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_cannot_leave_the_output_folder() {
        assert_eq!(safe_name("swap"), "swap");
        assert_eq!(safe_name("../../x"), "_.._x");
        assert_eq!(safe_name("/abs/path"), "_abs_path");
        assert_eq!(safe_name("a\nb"), "a_b");
        assert_eq!(safe_name(".."), "scenario");
        assert_eq!(safe_name(""), "scenario");
        assert!(!safe_name("a/b").contains('/'));
    }

    #[test]
    fn a_committed_set_replaces_the_earlier_one_and_an_abandoned_one_leaves_it() {
        let root = std::env::temp_dir().join(format!("d3g-outdir-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let target = root.join("run");
        for (k, keep) in [(1, true), (2, false), (3, true)] {
            let out = OutputDir::begin(&target).unwrap();
            fs::write(out.path().join("a.txt"), format!("{k}")).unwrap();
            fs::write(out.path().join(format!("only{k}.txt")), "x").unwrap();
            if keep {
                out.commit().unwrap();
            }
        }
        assert_eq!(fs::read_to_string(target.join("a.txt")).unwrap(), "3");
        assert!(!target.join("only1.txt").exists() && !target.join("only2.txt").exists());
        let names: Vec<String> = fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        assert!(names.iter().all(|n| !n.contains("partial")), "{names:?}");
        // A second writer is refused while the first holds the lock.
        let first = OutputDir::begin(&target).unwrap();
        let err = OutputDir::begin(&target).err().expect("locked");
        assert!(err.to_string().contains("another d3g run"), "{err}");
        drop(first);
        assert!(check_dir_path(&target.join("a.txt").join("sub")).is_err());
        fs::remove_dir_all(&root).unwrap();
    }
}
