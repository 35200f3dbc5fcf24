//! Output folders that d3g shares with the user's files. A run's files are staged in a
//! hidden folder beside the target and then renamed in one by one (each rename atomic);
//! a manifest in the folder (`.d3g-manifest`, or `.d3g-manifest-<kind>` for a second set
//! such as `d3g solve`'s) names the files of the last run, and only those are ever
//! replaced or removed. Before any work, [`OutFolder::begin`] refuses a folder that holds
//! an input of the command, that is the working directory or one of its parents, or that
//! holds files d3g did not write (unless forced, which only allows writing alongside
//! them). Shared by the command-line tool and the Python package.

use std::collections::{BTreeSet, HashMap};
use std::fs::{self, File};
use std::path::{Component, Path, PathBuf};

/// Why an output folder was refused or could not be written; the message names the
/// folder (and the file) and the reason.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct OutDirError {
    /// What went wrong.
    pub kind: OutDirErrorKind,
    /// The whole message.
    pub message: String,
}

/// The kinds of [`OutDirError`], for callers that map them to their own error types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutDirErrorKind {
    /// The folder breaks one of the rules (inputs, working directory, foreign files, a
    /// file or folder in the way).
    Refused,
    /// Another d3g run is writing the folder.
    Locked,
    /// The operating system refused a read, write or rename.
    Io,
}

fn refused(message: String) -> OutDirError {
    OutDirError {
        kind: OutDirErrorKind::Refused,
        message,
    }
}

fn io(what: String, e: std::io::Error) -> OutDirError {
    OutDirError {
        kind: OutDirErrorKind::Io,
        message: format!("{what}: {e}"),
    }
}

/// The prefix of every manifest file name.
pub const MANIFEST: &str = ".d3g-manifest";
/// Written first into a staging folder: a leftover folder with it is d3g's to remove.
const STAGING_MARK: &str = ".d3g-staging";
/// The first line of a manifest.
const MANIFEST_HEADER: &str =
    "# d3g: the files the last run wrote into this folder (d3g replaces or removes only these)";

/// One input file of a command, for the "the output folder holds an input" check.
#[derive(Debug, Clone, Copy)]
pub struct Input<'a> {
    /// The file as given.
    pub path: &'a Path,
    /// What it is, for the message (e.g. "demonstration file").
    pub what: &'a str,
}

/// How an output folder is opened.
#[derive(Debug, Clone, Copy)]
pub struct Rules<'a> {
    /// The set's kind: "" for the main set of a folder, else a name (`solve`) whose
    /// manifest is `.d3g-manifest-<kind>`: sets of different kinds share a folder and
    /// leave each other's files alone.
    pub kind: &'a str,
    /// Allow a folder holding files d3g did not write (they are still never touched).
    pub force: bool,
    /// How the user forces, for the message (`--force`, `force=True`).
    pub force_hint: &'a str,
}

/// An output folder being written: files go into [`OutFolder::path`] (a staging folder
/// beside the target); [`OutFolder::commit`] puts them in place. Dropped without commit,
/// the staging folder is removed and the target is untouched.
pub struct OutFolder {
    target: PathBuf,
    dir: PathBuf,
    staging: PathBuf,
    manifest: String,
    _lock: File,
    committed: bool,
}

/// The manifest file name of a set kind.
fn manifest_name(kind: &str) -> String {
    if kind.is_empty() {
        MANIFEST.to_string()
    } else {
        format!("{MANIFEST}-{kind}")
    }
}

/// `path` made absolute with symbolic links resolved as far as it exists; the missing
/// rest appended lexically (`.` dropped, `..` taken off).
pub fn resolve(path: &Path) -> std::io::Result<PathBuf> {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()?.join(path)
    };
    let comps: Vec<Component> = abs.components().collect();
    // The longest prefix that exists, canonicalized.
    for k in (1..=comps.len()).rev() {
        let prefix: PathBuf = comps[..k].iter().collect();
        if let Ok(mut p) = fs::canonicalize(&prefix) {
            for c in &comps[k..] {
                match c {
                    Component::ParentDir => {
                        p.pop();
                    }
                    Component::Normal(n) => p.push(n),
                    _ => {}
                }
            }
            return Ok(p);
        }
    }
    Ok(abs)
}

/// Fails if `dir` cannot be an output folder because it, or a path component above it,
/// is a file.
pub fn check_dir_path(dir: &Path) -> Result<(), OutDirError> {
    let mut p = Some(dir);
    while let Some(q) = p {
        if q.exists() && !q.is_dir() {
            return Err(refused(format!(
                "output folder `{}`: `{}` is a file, not a folder",
                dir.display(),
                q.display()
            )));
        }
        p = q.parent();
    }
    Ok(())
}

/// The path rules, checked without touching anything: `target` is not a file, holds no
/// input, and is neither the working directory nor one of its parents.
pub fn check_paths(target: &Path, inputs: &[Input]) -> Result<PathBuf, OutDirError> {
    check_dir_path(target)?;
    let shown = target.display();
    let resolved =
        resolve(target).map_err(|e| io(format!("output folder `{shown}`: cannot resolve"), e))?;
    if let Ok(cwd) = std::env::current_dir().and_then(fs::canonicalize) {
        if cwd.starts_with(&resolved) {
            let which = if cwd == resolved {
                "the working directory".to_string()
            } else {
                format!("a parent of the working directory `{}`", cwd.display())
            };
            return Err(refused(format!(
                "output folder `{shown}` is {which}: d3g does not write its files among \
                 the ones you work in; choose a folder of its own (e.g. `-o out/run1`)"
            )));
        }
    }
    for input in inputs {
        // The file itself (a link to a file elsewhere still lies where it is named).
        let mut places = Vec::new();
        if let Ok(p) = fs::canonicalize(input.path) {
            places.push(p);
        }
        if let Ok(p) = resolve(input.path) {
            places.push(p);
        }
        if places.iter().any(|p| p.starts_with(&resolved)) {
            return Err(refused(format!(
                "output folder `{shown}` holds the {} `{}` of this command: d3g does not \
                 write into the folder of its inputs; choose another folder (one beside \
                 them, such as `{}`, is fine)",
                input.what,
                input.path.display(),
                suggestion(target)
            )));
        }
    }
    Ok(resolved)
}

fn suggestion(target: &Path) -> String {
    let base = if target.as_os_str().is_empty() || target == Path::new(".") {
        PathBuf::from("d3g-out")
    } else {
        target.join("d3g-out")
    };
    base.display().to_string()
}

/// Whether `name` is one of d3g's own bookkeeping entries (manifests, staging folders,
/// lock files), which the foreign-file check does not count.
fn internal(name: &str) -> bool {
    name.starts_with(MANIFEST)
        || name == STAGING_MARK
        || (name.starts_with('.') && (name.ends_with(".lock") || name.contains(".partial-")))
}

/// A manifest's paths (relative, plain components only: a bad line cannot reach
/// elsewhere).
fn read_manifest(file: &Path) -> Vec<PathBuf> {
    let Ok(text) = fs::read_to_string(file) else {
        return Vec::new();
    };
    text.lines()
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(PathBuf::from)
        .filter(|p| plain(p))
        .collect()
}

fn plain(p: &Path) -> bool {
    p.components().count() > 0 && p.components().all(|c| matches!(c, Component::Normal(_)))
}

/// The files the manifests in `dir` name (all kinds, or all but `except`).
fn owned(dir: &Path, except: Option<&str>) -> BTreeSet<PathBuf> {
    let mut set = BTreeSet::new();
    if let Ok(entries) = fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(MANIFEST) && Some(name.as_str()) != except {
                set.extend(read_manifest(&e.path()));
            }
        }
    }
    set
}

/// Up to `limit` entries under `root` that d3g did not write: files no manifest (of
/// `root` or of a folder between) names, and empty folders. Links are not followed.
pub fn foreign_files(root: &Path, limit: usize) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut manifests: HashMap<PathBuf, BTreeSet<PathBuf>> = HashMap::new();
    walk(root, Path::new(""), &mut manifests, &mut found, limit);
    found
}

/// Walks `root/rel`; returns whether it found anything (a file or a non-empty folder).
fn walk(
    root: &Path,
    rel: &Path,
    manifests: &mut HashMap<PathBuf, BTreeSet<PathBuf>>,
    found: &mut Vec<PathBuf>,
    limit: usize,
) -> bool {
    let Ok(entries) = fs::read_dir(root.join(rel)) else {
        return false;
    };
    let mut any = false;
    for e in entries.flatten() {
        if found.len() >= limit {
            return true;
        }
        any = true;
        let name = e.file_name();
        let r = rel.join(&name);
        if internal(&name.to_string_lossy()) {
            continue;
        }
        let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if is_dir {
            if !walk(root, &r, manifests, found, limit) {
                found.push(r);
            }
            continue;
        }
        // Owned if a manifest of a folder on the way names it.
        let mut mine = false;
        let mut a = Some(r.as_path());
        while let Some(anc) = a.and_then(Path::parent) {
            let list = manifests
                .entry(anc.to_path_buf())
                .or_insert_with(|| owned(&root.join(anc), None));
            if r.strip_prefix(anc).is_ok_and(|tail| list.contains(tail)) {
                mine = true;
                break;
            }
            a = Some(anc);
        }
        if !mine {
            found.push(r);
        }
    }
    any
}

impl OutFolder {
    /// Checks `target` against the rules (see the module), takes the lock `.<name>.lock`
    /// beside it, finishes or removes what killed runs left, and opens a fresh staging
    /// folder. Nothing is written when a rule refuses (except the lock file, when the
    /// folder exists and holds foreign files).
    pub fn begin(target: &Path, inputs: &[Input], rules: Rules) -> Result<OutFolder, OutDirError> {
        let dir = check_paths(target, inputs)?;
        let shown = target.display();
        let (Some(parent), Some(name)) = (dir.parent(), dir.file_name()) else {
            return Err(refused(format!(
                "output folder `{shown}`: not a folder d3g can write"
            )));
        };
        let name = name.to_string_lossy().into_owned();
        fs::create_dir_all(parent)
            .map_err(|e| io(format!("cannot create folder `{}`", parent.display()), e))?;
        let lock_path = parent.join(format!(".{name}.lock"));
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .map_err(|e| {
                io(
                    format!("cannot create lock file `{}`", lock_path.display()),
                    e,
                )
            })?;
        lock.try_lock().map_err(|_| OutDirError {
            kind: OutDirErrorKind::Locked,
            message: format!(
                "output folder `{shown}` is being written by another d3g run (lock `{}`); \
                 wait for it or choose another -o",
                lock_path.display()
            ),
        })?;
        finish_leftovers(parent, &name, &dir)?;
        if !rules.force && dir.is_dir() {
            let foreign = foreign_files(&dir, 4);
            if !foreign.is_empty() {
                let mut names: Vec<String> = foreign
                    .iter()
                    .take(3)
                    .map(|p| format!("`{}`", p.display()))
                    .collect();
                if foreign.len() > 3 {
                    names.push("…".into());
                }
                return Err(refused(format!(
                    "output folder `{shown}` holds files d3g did not write ({}): d3g writes \
                     into a new folder, an empty one or one it wrote before; choose another \
                     folder, or pass {} to write beside them (d3g never removes or replaces \
                     them)",
                    names.join(", "),
                    rules.force_hint
                )));
            }
        }
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        fs::create_dir_all(&staging)
            .map_err(|e| io(format!("cannot create folder `{}`", staging.display()), e))?;
        let mark = staging.join(STAGING_MARK);
        if let Err(e) = File::create(&mark) {
            let _ = fs::remove_dir_all(&staging);
            return Err(io(format!("cannot write `{}`", mark.display()), e));
        }
        Ok(OutFolder {
            target: target.to_path_buf(),
            dir,
            staging,
            manifest: manifest_name(rules.kind),
            _lock: lock,
            committed: false,
        })
    }

    /// Where the files are written until [`OutFolder::commit`].
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The folder the files end up in, as given.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Puts the staged files in place, each by one rename, and removes the files of the
    /// same kind's previous set that this one does not have; returns the files' paths
    /// relative to the folder. A file or folder in the way that d3g did not write refuses
    /// the commit before anything moves. `between` runs around the renames (the command
    /// line holds back Ctrl-C there).
    pub fn commit_with(
        mut self,
        between: impl FnOnce(&mut dyn FnMut() -> Result<(), OutDirError>) -> Result<(), OutDirError>,
    ) -> Result<Vec<PathBuf>, OutDirError> {
        let files = staged_files(&self.staging)?;
        self.check_way(&files)?;
        let mut text = format!("{MANIFEST_HEADER}\n");
        for f in &files {
            text.push_str(&portable(f));
            text.push('\n');
        }
        let manifest = self.staging.join(&self.manifest);
        crate::write_atomic(&manifest, text.as_bytes()).map_err(|e| OutDirError {
            kind: OutDirErrorKind::Io,
            message: e.to_string(),
        })?;
        let (staging, dir) = (self.staging.clone(), self.dir.clone());
        between(&mut || move_in(&staging, &dir))?;
        self.committed = true;
        Ok(files)
    }

    /// [`OutFolder::commit_with`] with nothing around the renames.
    pub fn commit(self) -> Result<Vec<PathBuf>, OutDirError> {
        self.commit_with(|f| f())
    }

    /// Refuses files whose place in the target holds something d3g did not write (a
    /// folder, a link, another file), before anything moves.
    fn check_way(&self, files: &[PathBuf]) -> Result<(), OutDirError> {
        let shown = self.target.display();
        let mine = owned(&self.dir, None);
        for f in files {
            // Every folder on the way must be a real folder, not a file or a link.
            let mut p = self.dir.clone();
            let n = f.components().count();
            for (k, c) in f.components().enumerate() {
                p.push(c);
                let Ok(meta) = fs::symlink_metadata(&p) else {
                    break;
                };
                let last = k + 1 == n;
                let what = if meta.file_type().is_symlink() {
                    Some("a link")
                } else if meta.is_dir() && last {
                    Some("a folder")
                } else if !meta.is_dir() && !last {
                    Some("a file")
                } else if last && !mine.contains(f) {
                    Some("a file d3g did not write")
                } else {
                    None
                };
                if let Some(what) = what {
                    return Err(refused(format!(
                        "cannot put `{}` into `{shown}`: `{}` is {what}; nothing in `{shown}` \
                         was changed (move it away or choose another folder)",
                        f.display(),
                        self.target
                            .join(p.strip_prefix(&self.dir).unwrap_or(&p))
                            .display()
                    )));
                }
            }
        }
        Ok(())
    }
}

impl Drop for OutFolder {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// A path with `/` between its components, as manifests hold them.
fn portable(p: &Path) -> String {
    p.components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// The files written into a staging folder, relative, sorted (d3g's marks left out).
fn staged_files(staging: &Path) -> Result<Vec<PathBuf>, OutDirError> {
    fn visit(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> Result<(), OutDirError> {
        let dir = root.join(rel);
        let entries =
            fs::read_dir(&dir).map_err(|e| io(format!("cannot read `{}`", dir.display()), e))?;
        for e in entries.flatten() {
            let name = e.file_name();
            if rel.as_os_str().is_empty() && name.to_string_lossy().starts_with(".d3g-") {
                continue;
            }
            let r = rel.join(&name);
            if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                visit(root, &r, out)?;
            } else {
                out.push(r);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    visit(staging, Path::new(""), &mut out)?;
    out.sort();
    Ok(out)
}

/// Renames the files a complete staging folder's manifest names into `dir` (those still
/// staged: this can be repeated after a crash), removes the files of the previous set of
/// the same kind that the new one lacks, puts the manifest in place and removes the
/// staging folder.
fn move_in(staging: &Path, dir: &Path) -> Result<(), OutDirError> {
    let Some(manifest) = fs::read_dir(staging)
        .map_err(|e| io(format!("cannot read `{}`", staging.display()), e))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .find(|n| n.starts_with(MANIFEST))
    else {
        return Err(refused(format!("`{}` has no manifest", staging.display())));
    };
    let new = read_manifest(&staging.join(&manifest));
    fs::create_dir_all(dir)
        .map_err(|e| io(format!("cannot create folder `{}`", dir.display()), e))?;
    for f in &new {
        let src = staging.join(f);
        if fs::symlink_metadata(&src).is_err() {
            continue;
        }
        let dst = dir.join(f);
        if let Some(p) = dst.parent() {
            fs::create_dir_all(p)
                .map_err(|e| io(format!("cannot create folder `{}`", p.display()), e))?;
        }
        fs::rename(&src, &dst).map_err(|e| {
            io(
                format!("cannot move `{}` into `{}`", src.display(), dir.display()),
                e,
            )
        })?;
    }
    let old = read_manifest(&dir.join(&manifest));
    let others = owned(dir, Some(&manifest));
    let keep: BTreeSet<&PathBuf> = new.iter().collect();
    for f in old
        .iter()
        .filter(|f| !keep.contains(f) && !others.contains(*f))
    {
        let p = dir.join(f);
        if fs::symlink_metadata(&p).is_ok_and(|m| !m.is_dir()) {
            let _ = fs::remove_file(&p);
        }
        // Folders d3g made for the file go with it when nothing else is in them.
        let mut q = p.parent();
        while let Some(d) = q.filter(|d| d.starts_with(dir) && *d != dir) {
            if fs::remove_dir(d).is_err() {
                break;
            }
            q = d.parent();
        }
    }
    fs::rename(staging.join(&manifest), dir.join(&manifest)).map_err(|e| {
        io(
            format!("cannot put the manifest into `{}`", dir.display()),
            e,
        )
    })?;
    fs::remove_dir_all(staging).map_err(|e| io(format!("cannot remove `{}`", staging.display()), e))
}

/// The staging folders of runs that were killed (we hold the lock: nobody else is
/// writing them): one with a manifest was complete and is finished; one without is
/// removed if it is d3g's (marked, or empty).
fn finish_leftovers(parent: &Path, name: &str, dir: &Path) -> Result<(), OutDirError> {
    let prefix = format!(".{name}.partial-");
    let Ok(entries) = fs::read_dir(parent) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let file_name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = file_name.strip_prefix(&prefix) else {
            continue;
        };
        if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        let path = e.path();
        let complete = fs::read_dir(&path).is_ok_and(|mut it| {
            it.any(|e| e.is_ok_and(|e| e.file_name().to_string_lossy().starts_with(MANIFEST)))
        });
        if complete {
            move_in(&path, dir)?;
        } else if path.join(STAGING_MARK).is_file() {
            let _ = fs::remove_dir_all(&path);
        } else {
            // Killed between creating the folder and marking it: empty.
            let _ = fs::remove_dir(&path);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    const RULES: Rules = Rules {
        kind: "",
        force: false,
        force_hint: "--force",
    };

    fn commit(target: &Path, files: &[(&str, &str)], rules: Rules) -> Result<(), OutDirError> {
        let out = OutFolder::begin(target, &[], rules)?;
        for (n, text) in files {
            let p = out.path().join(n);
            fs::create_dir_all(p.parent().unwrap()).unwrap();
            fs::write(p, text).unwrap();
        }
        out.commit().map(|_| ())
    }

    #[test]
    fn a_set_replaces_its_own_files_and_a_dead_commit_is_finished() {
        let root = std::env::temp_dir().join(format!("d3g-outfolder-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let target = root.join("run");
        commit(&target, &[("a", "1"), ("g/b", "1")], RULES).unwrap();
        assert_eq!(names(&target), [MANIFEST, "a", "g"]);
        // The next set lacks g/b: it goes, and so does the folder d3g made for it.
        commit(&target, &[("a", "2"), ("c", "2")], RULES).unwrap();
        assert_eq!(names(&target), [MANIFEST, "a", "c"]);
        // A second kind shares the folder and leaves the first kind's files alone.
        let solve = Rules {
            kind: "solve",
            ..RULES
        };
        commit(&target, &[("s", "3")], solve).unwrap();
        commit(&target, &[("a", "4")], RULES).unwrap();
        assert_eq!(names(&target), [MANIFEST, ".d3g-manifest-solve", "a", "s"]);
        // A user's file: refused, unless forced; forced, never replaced.
        fs::write(target.join("notes.md"), "mine").unwrap();
        let err = commit(&target, &[("a", "5")], RULES).unwrap_err();
        assert!(
            err.message.contains("`notes.md`") && err.message.contains("--force"),
            "{err}"
        );
        let force = Rules {
            force: true,
            ..RULES
        };
        commit(&target, &[("a", "5")], force).unwrap();
        fs::write(target.join("mine.csv"), "mine").unwrap();
        let err = commit(&target, &[("a", "6"), ("mine.csv", "d3g")], force).unwrap_err();
        assert!(err.message.contains("a file d3g did not write"), "{err}");
        assert_eq!(fs::read_to_string(target.join("mine.csv")).unwrap(), "mine");
        assert_eq!(fs::read_to_string(target.join("a")).unwrap(), "5");
        // A process that died after its manifest, with `a` moved in and `d` not: the next
        // writer finishes the set; one that died before its manifest is removed.
        let dead = root.join(".run.partial-999999");
        fs::create_dir_all(&dead).unwrap();
        fs::write(dead.join(MANIFEST), "a\nd\n").unwrap();
        fs::write(dead.join("d"), "7").unwrap();
        fs::write(target.join("a"), "7").unwrap();
        let unfinished = root.join(".run.partial-999998");
        fs::create_dir_all(&unfinished).unwrap();
        fs::write(unfinished.join(STAGING_MARK), "").unwrap();
        fs::write(unfinished.join("a"), "8").unwrap();
        let out = OutFolder::begin(&target, &[], force).unwrap();
        // Locked against a second writer.
        let again = OutFolder::begin(&target, &[], force).err().unwrap();
        assert_eq!(again.kind, OutDirErrorKind::Locked);
        drop(out);
        assert_eq!(fs::read_to_string(target.join("d")).unwrap(), "7");
        assert_eq!(
            names(&target),
            [
                MANIFEST,
                ".d3g-manifest-solve",
                "a",
                "d",
                "mine.csv",
                "notes.md",
                "s"
            ]
        );
        assert!(names(&root).iter().all(|n| !n.contains("partial")));
        // A bad manifest cannot reach outside the folder.
        fs::write(target.join(MANIFEST), "../outside\n/etc/passwd\na\n").unwrap();
        fs::write(root.join("outside"), "x").unwrap();
        commit(&target, &[("a", "9")], force).unwrap();
        assert!(root.join("outside").exists());
        fs::remove_dir_all(&root).unwrap();
    }
}
