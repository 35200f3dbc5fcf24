//! The output-folder guarantee as a property: for random folder contents and random `-o`
//! choices (inside, equal to and parents of the inputs and of the working directory, new
//! folders, relative and absolute spellings, forced or not, committed or abandoned), no
//! file or folder that d3g did not write is ever removed or changed, and a run changes only
//! its own set. One test (it sets the working directory, which is per process).

use d3g_formats::outdir::{resolve, Input, OutFolder, Rules};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

/// The tree's folders; the working directory is `a/b/w`.
const DIRS: [&str; 6] = ["", "a", "a/b", "a/b/w", "a/b/w/x", "c"];
const CWD: &str = "a/b/w";
/// Names of the user's files (some the same as d3g's).
const USER_NAMES: [&str; 8] = [
    "notes.md",
    "lq.csv",
    "learned.toml",
    "history.csv",
    ".hidden",
    "model.toml",
    "report.json",
    ".d3g-lookalike",
];
/// Files a run may write (nested ones as `learn-joint` does).
const D3G_FILES: [&str; 6] = [
    "learned.toml",
    "history.csv",
    "report.json",
    "g/learned.toml",
    "g/h/x.csv",
    "summary.md",
];

fn rules(force: bool) -> Rules<'static> {
    Rules {
        kind: "",
        force,
        force_hint: "--force",
    }
}

/// All regular files under `root` (relative), with their contents.
fn files_under(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn visit(root: &Path, rel: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in fs::read_dir(root.join(rel)).unwrap().flatten() {
            let r = rel.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                visit(root, &r, out);
            } else {
                out.insert(r.clone(), fs::read(root.join(&r)).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    visit(root, Path::new(""), &mut out);
    out
}

struct World {
    root: PathBuf,
    /// The user's files (relative to root) and contents.
    user: BTreeMap<PathBuf, Vec<u8>>,
    /// Folders the user made (must stay).
    user_dirs: Vec<PathBuf>,
    /// Per resolved target: the files of its last committed set, with contents.
    sets: BTreeMap<PathBuf, BTreeMap<PathBuf, Vec<u8>>>,
}

impl World {
    fn d3g_owns(&self, abs: &Path) -> bool {
        self.sets
            .iter()
            .any(|(t, files)| abs.strip_prefix(t).is_ok_and(|r| files.contains_key(r)))
    }

    /// A user file at `rel` (relative to root), unless d3g owns that path or a folder is
    /// there.
    fn add_user_file(&mut self, rng: &mut StdRng, rel: PathBuf) {
        let abs = self.root.join(&rel);
        if abs.exists() || self.d3g_owns(&abs) {
            return;
        }
        let bytes: Vec<u8> = format!("user {} {}", rel.display(), rng.gen::<u32>()).into_bytes();
        fs::create_dir_all(abs.parent().unwrap()).unwrap();
        fs::write(&abs, &bytes).unwrap();
        self.user.insert(rel, bytes);
    }

    fn check_user(&self, what: &str) {
        for (rel, bytes) in &self.user {
            let got = fs::read(self.root.join(rel))
                .unwrap_or_else(|e| panic!("{what}: the user's `{}` is gone: {e}", rel.display()));
            assert_eq!(
                &got,
                bytes,
                "{what}: the user's `{}` changed",
                rel.display()
            );
        }
        for d in &self.user_dirs {
            assert!(
                self.root.join(d).is_dir(),
                "{what}: the user's folder {d:?} is gone"
            );
        }
        for (t, files) in &self.sets {
            for (rel, bytes) in files {
                let got = fs::read(t.join(rel)).unwrap_or_else(|e| {
                    panic!(
                        "{what}: d3g's `{}` of another set is gone: {e}",
                        t.join(rel).display()
                    )
                });
                assert_eq!(&got, bytes, "{what}: `{}` changed", t.join(rel).display());
            }
        }
        let leftovers: Vec<PathBuf> = files_under(&self.root)
            .into_keys()
            .filter(|p| p.to_string_lossy().contains(".partial-"))
            .collect();
        assert!(leftovers.is_empty(), "{what}: staging left: {leftovers:?}");
    }
}

/// `-o` choices around the tree: existing folders, new ones, inputs' folders, the working
/// directory and its parents, spelled absolute or relative to the working directory.
fn choose_target(rng: &mut StdRng, root: &Path, inputs: &[PathBuf]) -> PathBuf {
    let rel_to_cwd = |d: &str| -> PathBuf {
        // cwd is 3 levels below root.
        let mut p = PathBuf::from("../../..");
        if !d.is_empty() {
            p.push(d);
        }
        p
    };
    let pick = rng.gen_range(0..8);
    let d = DIRS.choose(rng).unwrap().to_string();
    match pick {
        0 => root.join(&d),
        1 => rel_to_cwd(&d),
        2 => root.join(&d).join(format!("out{}", rng.gen_range(0..3))),
        3 => rel_to_cwd(&d).join(format!("out{}", rng.gen_range(0..3))),
        4 => match inputs.choose(rng) {
            Some(i) => i.parent().unwrap().to_path_buf(),
            None => PathBuf::from("."),
        },
        5 => [".", "..", "./", "../..", "x/..", "x/../.."][rng.gen_range(0..6)].into(),
        6 => PathBuf::from(format!("sub{}", rng.gen_range(0..2))),
        _ => root.join(&d).join("out0").join("g"),
    }
}

#[test]
fn no_file_d3g_did_not_write_is_ever_removed_or_changed() {
    let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("d3g-outdir-property");
    let _ = fs::remove_dir_all(&base);
    let mut refusals = [0usize; 3];
    let mut commits = 0;
    for case in 0..250u64 {
        let mut rng = StdRng::seed_from_u64(case);
        let root = base.join(format!("case{case}"));
        for d in DIRS {
            fs::create_dir_all(root.join(d)).unwrap();
        }
        let root = fs::canonicalize(&root).unwrap();
        std::env::set_current_dir(root.join(CWD)).unwrap();
        let mut w = World {
            root: root.clone(),
            user: BTreeMap::new(),
            user_dirs: DIRS.iter().map(PathBuf::from).collect(),
            sets: BTreeMap::new(),
        };
        for d in DIRS {
            for _ in 0..rng.gen_range(0..3) {
                let name = USER_NAMES.choose(&mut rng).unwrap();
                w.add_user_file(&mut rng, Path::new(d).join(name));
            }
        }
        if rng.gen_bool(0.3) {
            fs::create_dir_all(root.join("c/empty")).unwrap();
            w.user_dirs.push("c/empty".into());
        }
        let user_files: Vec<PathBuf> = w.user.keys().cloned().collect();
        let n_inputs = rng.gen_range(0..3).min(user_files.len());
        let inputs: Vec<PathBuf> = user_files
            .choose_multiple(&mut rng, n_inputs)
            .map(|r| root.join(r))
            .collect();
        for run in 0..rng.gen_range(1..5) {
            let what = format!("case {case} run {run}");
            let target = choose_target(&mut rng, &root, &inputs);
            let force = rng.gen_bool(0.4);
            let resolved = resolve(&target).unwrap();
            let cwd = root.join(CWD);
            let holds_input = inputs.iter().any(|i| i.starts_with(&resolved));
            let is_cwd_or_parent = cwd.starts_with(&resolved);
            let has_user = w.user.keys().any(|r| root.join(r).starts_with(&resolved))
                || w.user_dirs
                    .iter()
                    .any(|d| root.join(d).starts_with(&resolved) && root.join(d) != resolved);
            let ins: Vec<Input> = inputs
                .iter()
                .map(|p| Input {
                    path: p,
                    what: "input file",
                })
                .collect();
            let began = OutFolder::begin(&target, &ins, rules(force));
            if holds_input || is_cwd_or_parent || (has_user && !force) {
                let e = began.err().unwrap_or_else(|| {
                    panic!("{what}: -o {target:?} should be refused (input {holds_input}, cwd {is_cwd_or_parent}, user files {has_user}, force {force})")
                });
                let k = if holds_input || is_cwd_or_parent {
                    if is_cwd_or_parent {
                        1
                    } else {
                        0
                    }
                } else {
                    2
                };
                refusals[k] += 1;
                assert!(
                    e.message.contains(&format!("`{}`", target.display())),
                    "{e}"
                );
                w.check_user(&what);
                continue;
            }
            let out = match began {
                Ok(o) => o,
                // Refusing more than the rules ask is allowed (never less).
                Err(_) => {
                    w.check_user(&what);
                    continue;
                }
            };
            let mut written = BTreeMap::new();
            for f in D3G_FILES {
                if rng.gen_bool(0.5) {
                    let bytes = format!("d3g {what} {f} {}", rng.gen::<u32>()).into_bytes();
                    let p = out.path().join(f);
                    fs::create_dir_all(p.parent().unwrap()).unwrap();
                    fs::write(&p, &bytes).unwrap();
                    written.insert(PathBuf::from(f), bytes);
                }
            }
            if rng.gen_bool(0.2) {
                drop(out);
                w.check_user(&format!("{what} (abandoned)"));
                continue;
            }
            match out.commit() {
                Ok(files) => {
                    commits += 1;
                    assert_eq!(files, written.keys().cloned().collect::<Vec<_>>());
                    let old = w
                        .sets
                        .insert(resolved.clone(), written.clone())
                        .unwrap_or_default();
                    for (rel, bytes) in &written {
                        assert_eq!(&fs::read(resolved.join(rel)).unwrap(), bytes, "{what}");
                    }
                    for rel in old.keys().filter(|r| !written.contains_key(*r)) {
                        assert!(
                            !resolved.join(rel).exists(),
                            "{what}: the previous set's {rel:?} was not removed"
                        );
                    }
                }
                Err(e) => assert!(e.message.contains("nothing in"), "{what}: {e}"),
            }
            w.check_user(&what);
            // The user adds a file into the folder between runs.
            if rng.gen_bool(0.3) && resolved.starts_with(&root) && resolved.is_dir() {
                let rel = resolved
                    .strip_prefix(&root)
                    .unwrap()
                    .join(USER_NAMES.choose(&mut rng).unwrap());
                w.add_user_file(&mut rng, rel);
            }
        }
    }
    std::env::set_current_dir(&base).unwrap();
    // The generator reaches every rule and real commits.
    assert!(
        refusals.iter().all(|&n| n > 10),
        "refusals by rule: {refusals:?}"
    );
    assert!(commits > 50, "commits: {commits}");
    let _ = fs::remove_dir_all(&base);
}
