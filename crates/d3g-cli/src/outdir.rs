//! Output folders: a run's files are staged beside the target and renamed in one by one
//! at the end, under a lock, replacing only the files of d3g's previous set there (named
//! by the folder's manifest); the folder's other files are never touched, and a folder
//! that holds an input, is the working directory or a parent of it, or holds files d3g
//! did not write (without `--force`) is refused before any work. The rules live in
//! [`d3g_formats::outdir`] (the Python package shares them). Also: safe default folder
//! names and the Ctrl-C flag.

use anyhow::Result;
use d3g_formats::outdir::{Input, OutFolder, Rules};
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

/// An input file of a command, for the output-folder checks.
pub fn input<'a>(path: &'a Path, what: &'a str) -> Input<'a> {
    Input { path, what }
}

/// The scenario argument as an input, when it names a file (not a built-in).
pub fn scenario_input(spec: &str) -> Option<Input<'_>> {
    crate::load::is_path(spec).then(|| input(Path::new(spec), "scenario file"))
}

/// The help text of every command's `--force`.
pub const FORCE_HELP: &str = "Write into an output folder that holds files d3g did not write \
    (they are never removed or replaced; a file of the same name as one of d3g's stops the \
    run before anything is changed)";

/// An output folder being written: files go into [`OutputDir::path`] (a staging folder);
/// [`OutputDir::commit`] puts them in place. Dropped without commit, the staging folder
/// is removed and the target is untouched.
pub struct OutputDir(OutFolder);

/// The files `d3g solve` writes, a set of its own kind beside a learning run's.
pub const SOLVE_FILES: [&str; 4] = [
    "trajectory.csv",
    "solution.json",
    "trajectories.png",
    "trajectories.svg",
];

impl OutputDir {
    /// Checks `target` against the rules with the command's `inputs`, locks it against
    /// other d3g runs and opens a fresh staging folder (finishing or removing what killed
    /// runs left).
    pub fn begin(target: &Path, inputs: &[Input], force: bool) -> Result<OutputDir> {
        Self::begin_kind(target, inputs, "", force)
    }

    /// [`OutputDir::begin`] for a set of another kind (`solve`, `summary`) that shares
    /// folders with the main one and leaves its files alone.
    pub fn begin_kind(
        target: &Path,
        inputs: &[Input],
        kind: &str,
        force: bool,
    ) -> Result<OutputDir> {
        let rules = Rules {
            kind,
            force,
            force_hint: "--force",
        };
        Ok(OutputDir(OutFolder::begin(target, inputs, rules)?))
    }

    /// Where the files are written until [`OutputDir::commit`].
    pub fn path(&self) -> &Path {
        self.0.path()
    }

    /// The folder the files end up in.
    pub fn target(&self) -> &Path {
        self.0.target()
    }

    /// Puts the written files in place (Ctrl-C and hang-ups held back meanwhile) and
    /// removes the previous set's files this one lacks; returns the files written.
    pub fn commit(self) -> Result<Vec<PathBuf>> {
        Ok(self.0.commit_with(|f| with_signals_deferred(f))?)
    }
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

static INTERRUPTED: AtomicBool = AtomicBool::new(false);
/// The signal that set [`INTERRUPTED`] (SIGINT or SIGTERM), for the exit code.
static SIGNAL: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

/// Whether Ctrl-C (SIGINT) or SIGTERM arrived: learning then stops after the current
/// iteration.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::Relaxed)
}

/// The exit code of a run that a signal stopped: 128 + the signal, as a shell reports a
/// process the signal ended (130 Ctrl-C, 143 SIGTERM); after SIGTERM, which a terminal
/// does not show, a line on stderr says what happened.
pub fn interrupted_exit() -> std::process::ExitCode {
    let sig = SIGNAL.load(Ordering::SeqCst);
    #[cfg(unix)]
    if sig == libc::SIGTERM {
        eprintln!(
            "d3g: stopped by SIGTERM after the iteration it was in; the results reached are written"
        );
    }
    let code = if sig > 0 { 128 + sig } else { 130 };
    std::process::ExitCode::from(u8::try_from(code).unwrap_or(130))
}

/// Installs the SIGINT and SIGTERM handler: the first signal sets [`interrupted`] (a
/// SIGTERM from a service manager or `kill` then ends learning as Ctrl-C does, with the
/// results written); a second one exits at once with 128 + the signal (the staging folder
/// is left for the next run to remove; the target folder is untouched).
pub fn catch_ctrl_c() {
    #[cfg(unix)]
    {
        extern "C" fn on_signal(sig: libc::c_int) {
            let _ = SIGNAL.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
            if INTERRUPTED.swap(true, Ordering::SeqCst) {
                // SAFETY: _exit is async-signal-safe.
                unsafe { libc::_exit(128 + sig) };
            }
        }
        // SAFETY: the handler only touches atomics and calls _exit.
        unsafe {
            for sig in [libc::SIGINT, libc::SIGTERM] {
                libc::signal(sig, on_signal as *const () as libc::sighandler_t);
            }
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
}
