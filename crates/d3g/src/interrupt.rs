//! Asking a long computation to stop: one process-global flag.
//!
//! A forward solve or a learning run can take minutes, and whoever started it may want it
//! back early: a Python caller whose user pressed Ctrl-C (the extension runs the work on a
//! worker thread and raises `KeyboardInterrupt` once it returns), or a command-line tool's
//! signal handler. Neither can reach into the loops, so they [`request`] a stop and the
//! loops poll [`requested`] at safe points: once per Newton iteration of the centralised
//! `newton` solver (it stops with [`Status::Interrupted`](crate::forward::Status)) and once
//! per learning iteration (the driver stops with
//! [`StopReason::Interrupted`](crate::learn::StopReason), after recording the iteration).
//! Whatever comes back is a valid result of the iterations done, marked as interrupted.
//!
//! The flag stays set until [`clear`]: everything that polls it stops early until then,
//! including later stages of the same pipeline (the fit solves after an interrupted
//! learning run return at once). The requester clears it when the interrupted work has
//! returned. [`request`] is one atomic store, safe to call from a signal handler. (Being
//! process-global, the flag is tested in its own test binary, `tests/interrupt.rs`, not
//! beside the library's unit tests, which solve games on parallel threads.)

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Asks every running computation that polls the flag to stop at its next check.
/// Async-signal-safe (a single atomic store).
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Whether a stop has been requested (and not [`clear`]ed since).
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// Withdraws the request, so that the next computation runs to its end.
pub fn clear() {
    REQUESTED.store(false, Ordering::SeqCst);
}
