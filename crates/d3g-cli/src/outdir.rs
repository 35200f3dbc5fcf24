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
        let (lock, parent, name) = lock(target)?;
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
        if self.target.is_dir() {
            self.keep_solve_files()?;
        }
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

impl OutputDir {
    /// `d3g solve`'s files in the target folder (another command's results, written by a
    /// [`FileSet`]) go into the new set too when they are a whole set and the new set has
    /// none of them: a `run` after a `solve` of the same scenario keeps the solve's files. Hard links where possible (we hold
    /// the lock, so no solve is writing them).
    fn keep_solve_files(&self) -> Result<()> {
        finish_staged_sets(&self.target)?;
        // Only a whole solve set, and only into a set that has none of its files.
        let whole = SOLVE_FILES.iter().all(|n| self.target.join(n).is_file());
        if !whole || SOLVE_FILES.iter().any(|n| self.staging.join(n).exists()) {
            return Ok(());
        }
        for name in SOLVE_FILES {
            let (old, new) = (self.target.join(name), self.staging.join(name));
            if fs::hard_link(&old, &new).is_err() {
                fs::copy(&old, &new)
                    .with_context(|| format!("cannot keep `{}` in the new set", old.display()))?;
            }
        }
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

/// The files of one command written as a set into a folder that may hold other files
/// (`d3g solve` into `out/<name>`, which `learn` and `run` also use): the files are staged
/// in a hidden sub-folder, a manifest naming them is written last, and each is then renamed
/// over its target. The folder's other files are never touched. A staged set with a
/// manifest is complete: if the process dies while renaming, the next writer of the folder
/// finishes the renames; one without a manifest is removed.
pub struct FileSet {
    dir: PathBuf,
    staging: Option<PathBuf>,
    _lock: File,
}

/// The files `d3g solve` writes, as one [`FileSet`].
pub const SOLVE_FILES: [&str; 4] = [
    "trajectory.csv",
    "solution.json",
    "trajectories.png",
    "trajectories.svg",
];

/// The manifest of a staged set: the names of its files, one a line.
const MANIFEST: &str = "MANIFEST";
/// How a staged set's folder inside the target folder begins.
const SET_PREFIX: &str = ".set.partial-";

impl FileSet {
    /// Locks `dir` against other d3g writers (the lock [`OutputDir`] takes too); creates
    /// nothing else, so a command that fails before [`FileSet::stage`] leaves no folder.
    pub fn begin(dir: &Path) -> Result<FileSet> {
        let (lock, _, _) = lock(dir)?;
        Ok(FileSet {
            dir: dir.to_path_buf(),
            staging: None,
            _lock: lock,
        })
    }

    /// Creates the folder and a fresh staging folder inside it (after finishing or removing
    /// the staged sets of processes that died); returns where to write the files.
    pub fn stage(&mut self) -> Result<PathBuf> {
        fs::create_dir_all(&self.dir)
            .with_context(|| format!("cannot create folder `{}`", self.dir.display()))?;
        finish_staged_sets(&self.dir)?;
        let staging = self.dir.join(format!("{SET_PREFIX}{}", std::process::id()));
        fs::create_dir_all(&staging)
            .with_context(|| format!("cannot create folder `{}`", staging.display()))?;
        self.staging = Some(staging.clone());
        Ok(staging)
    }

    /// Puts the staged files `names` in place. Anything that would stop a rename (a folder
    /// where a file goes, a file missing from the set) is refused before any file moves.
    pub fn commit(mut self, names: &[&str]) -> Result<()> {
        let staging = self
            .staging
            .take()
            .ok_or_else(|| anyhow!("nothing staged for `{}`", self.dir.display()))?;
        let result = commit_set(&staging, &self.dir, names);
        if result.is_err() && !staging.join(MANIFEST).exists() {
            let _ = fs::remove_dir_all(&staging);
        }
        result
    }
}

impl Drop for FileSet {
    fn drop(&mut self) {
        if let Some(s) = &self.staging {
            let _ = fs::remove_dir_all(s);
        }
    }
}

fn commit_set(staging: &Path, dir: &Path, names: &[&str]) -> Result<()> {
    for n in names {
        let target = dir.join(n);
        if target.is_dir() {
            bail!(
                "cannot replace `{}`: it is a folder (nothing in `{}` was changed)",
                target.display(),
                dir.display()
            );
        }
        if !staging.join(n).is_file() {
            bail!(
                "internal: `{n}` was not written (nothing in `{}` was changed)",
                dir.display()
            );
        }
    }
    let manifest = names.join("\n") + "\n";
    crate::io::write_atomic(&staging.join(MANIFEST), manifest.as_bytes())?;
    // Ctrl-C or a hang-up between two renames would leave a mix until the next writer:
    // such signals wait until the set is in place.
    with_signals_deferred(|| move_in(staging, dir))
}

/// Renames the files a staged set's manifest names into `dir` (those still in the staging
/// folder: a rename moves a file out of it, so this can be repeated), then removes it.
fn move_in(staging: &Path, dir: &Path) -> Result<()> {
    let manifest = fs::read_to_string(staging.join(MANIFEST))
        .with_context(|| format!("cannot read `{}`", staging.join(MANIFEST).display()))?;
    for name in manifest.lines().filter(|n| !n.is_empty()) {
        // Only plain file names: a manifest cannot move files elsewhere.
        if name.contains('/') || name.contains('\\') || name == ".." || name == "." {
            bail!(
                "`{}`: bad file name `{name}`",
                staging.join(MANIFEST).display()
            );
        }
        let src = staging.join(name);
        if src.exists() {
            fs::rename(&src, dir.join(name)).with_context(|| {
                format!("cannot move `{}` into `{}`", src.display(), dir.display())
            })?;
        }
    }
    fs::remove_dir_all(staging).with_context(|| format!("cannot remove `{}`", staging.display()))
}

/// Finishes the complete staged sets in `dir` of processes that died while renaming, and
/// removes the incomplete ones (we hold the lock: nobody else is writing them).
fn finish_staged_sets(dir: &Path) -> Result<()> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(());
    };
    for e in entries.flatten() {
        if !e.file_name().to_string_lossy().starts_with(SET_PREFIX) {
            continue;
        }
        let path = e.path();
        if path.join(MANIFEST).is_file() {
            move_in(&path, dir)?;
        } else {
            let _ = fs::remove_dir_all(&path);
        }
    }
    Ok(())
}

/// Runs `f` with SIGINT, SIGTERM and SIGHUP held back: one that arrives meanwhile is
/// raised again (with the handler that was in place) once `f` has returned.
fn with_signals_deferred<T>(f: impl FnOnce() -> T) -> T {
    #[cfg(unix)]
    {
        static DEFERRED: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);
        extern "C" fn hold(sig: libc::c_int) {
            DEFERRED.store(sig, Ordering::SeqCst);
        }
        const SIGNALS: [libc::c_int; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP];
        DEFERRED.store(0, Ordering::SeqCst);
        // SAFETY: the handler only stores to an atomic; the earlier handlers are restored
        // below before the held signal is raised again.
        let old: Vec<libc::sighandler_t> = SIGNALS
            .iter()
            .map(|&s| unsafe { libc::signal(s, hold as *const () as libc::sighandler_t) })
            .collect();
        let v = f();
        for (&s, &h) in SIGNALS.iter().zip(&old) {
            // SAFETY: `h` is the handler `signal` returned for `s`.
            unsafe { libc::signal(s, h) };
        }
        let sig = DEFERRED.swap(0, Ordering::SeqCst);
        if sig != 0 {
            // SAFETY: raising a signal with its original disposition restored.
            unsafe { libc::raise(sig) };
        }
        v
    }
    #[cfg(not(unix))]
    {
        f()
    }
}

/// Checks `target` and takes the advisory lock `.<name>.lock` beside it: one d3g writer per
/// output folder (the lock is released when the process ends, however it ends). Returns
/// the lock, the parent folder (created) and the folder's name.
fn lock(target: &Path) -> Result<(File, PathBuf, String)> {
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
    Ok((lock, parent, name))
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

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_file_set_replaces_only_its_files_and_a_dead_commit_is_finished() {
        let root = std::env::temp_dir().join(format!("d3g-fileset-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let dir = root.join("scene");
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join("learned.toml"), "run").unwrap();
        let write = |k: u32, keep: bool| {
            let mut set = FileSet::begin(&dir).unwrap();
            let staging = set.stage().unwrap();
            for n in ["a", "b"] {
                fs::write(staging.join(n), format!("{n}{k}")).unwrap();
            }
            if keep {
                set.commit(&["a", "b"]).unwrap();
            }
        };
        write(1, true);
        write(2, false);
        assert_eq!(fs::read_to_string(dir.join("a")).unwrap(), "a1");
        assert_eq!(names(&dir), ["a", "b", "learned.toml"]);
        // A folder in a file's place: refused before anything moves.
        fs::remove_file(dir.join("b")).unwrap();
        fs::create_dir(dir.join("b")).unwrap();
        let mut set = FileSet::begin(&dir).unwrap();
        let staging = set.stage().unwrap();
        fs::write(staging.join("a"), "a3").unwrap();
        fs::write(staging.join("b"), "b3").unwrap();
        let err = set.commit(&["a", "b"]).unwrap_err();
        assert!(err.to_string().contains("it is a folder"), "{err}");
        assert_eq!(fs::read_to_string(dir.join("a")).unwrap(), "a1");
        assert_eq!(names(&dir), ["a", "b", "learned.toml"]);
        fs::remove_dir(dir.join("b")).unwrap();
        // A process that died after its manifest, with `a` moved in and `b` not: the next
        // writer finishes the set; one that died before its manifest is removed.
        let dead = dir.join(format!("{SET_PREFIX}999999"));
        fs::create_dir(&dead).unwrap();
        fs::write(dead.join("b"), "b4").unwrap();
        fs::write(dead.join(MANIFEST), "a\nb\n").unwrap();
        fs::write(dir.join("a"), "a4").unwrap();
        let unfinished = dir.join(format!("{SET_PREFIX}999998"));
        fs::create_dir(&unfinished).unwrap();
        fs::write(unfinished.join("a"), "a5").unwrap();
        let mut set = FileSet::begin(&dir).unwrap();
        // Locked against a second writer, a file set or a run's output folder alike.
        assert!(FileSet::begin(&dir).is_err() && OutputDir::begin(&dir).is_err());
        set.stage().unwrap();
        drop(set);
        assert_eq!(fs::read_to_string(dir.join("b")).unwrap(), "b4");
        assert_eq!(fs::read_to_string(dir.join("a")).unwrap(), "a4");
        assert_eq!(names(&dir), ["a", "b", "learned.toml"]);
        // A bad manifest cannot move files out of the folder.
        fs::create_dir(&dead).unwrap();
        fs::write(dead.join(MANIFEST), "../x\n").unwrap();
        assert!(FileSet::begin(&dir).unwrap().stage().is_err());
        assert!(!root.join("x").exists());
        fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_run_after_a_solve_keeps_the_solves_files() {
        let root = std::env::temp_dir().join(format!("d3g-keep-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let target = root.join("swap");
        let mut set = FileSet::begin(&target).unwrap();
        let staging = set.stage().unwrap();
        for n in SOLVE_FILES {
            fs::write(staging.join(n), n).unwrap();
        }
        set.commit(&SOLVE_FILES).unwrap();
        for k in 0..2 {
            let out = OutputDir::begin(&target).unwrap();
            fs::write(out.path().join("learned.toml"), format!("{k}")).unwrap();
            out.commit().unwrap();
        }
        let mut expect: Vec<&str> = SOLVE_FILES.to_vec();
        expect.push("learned.toml");
        expect.sort();
        assert_eq!(names(&target), expect);
        assert_eq!(
            fs::read_to_string(target.join("solution.json")).unwrap(),
            "solution.json"
        );
        // Not a whole solve set (a stray trajectory.csv): not carried over.
        fs::remove_file(target.join("solution.json")).unwrap();
        OutputDir::begin(&target).unwrap().commit().unwrap();
        assert!(names(&target).is_empty());
        fs::remove_dir_all(&root).unwrap();
    }
}
