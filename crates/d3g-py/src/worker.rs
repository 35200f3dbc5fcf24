//! Long work off the interpreter: every solve, generation and learning run goes through
//! [`run`], which does the work on a worker thread with the GIL released while the calling
//! thread waits in slices of [`POLL`] and checks for signals between them. On Ctrl-C
//! (`KeyboardInterrupt`, or any exception a signal handler raises) it asks the library to
//! stop ([`d3g::interrupt::request`]), waits for the worker (the newton solver and the
//! learning loop stop at their next iteration), clears the request and raises the
//! exception; the interrupted result is dropped.
//!
//! Learning records reach the caller's `callback` on the calling thread: the worker sends
//! each record over a channel and waits for the answer (carry on or stop), so the callback
//! runs where the user called `learn` and can be as slow as it likes. An exception in the
//! callback stops the work like Ctrl-C and is raised.

use d3g::learn::IterationRecord;
use pyo3::prelude::*;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

/// How often the waiting thread checks for signals.
pub const POLL: Duration = Duration::from_millis(50);

/// Called on the calling thread with each learning record; `Ok(false)` or an error stops
/// learning (the error is raised when the work has returned).
pub type OnRecord<'a> = &'a mut dyn FnMut(Python<'_>, &IterationRecord) -> PyResult<bool>;

/// Runs `work` on a worker thread with the GIL released; `work` gets the learning observer
/// (which forwards records to `on_record`, if given, and returns its answer). Returns the
/// work's result, the first error of `on_record`, or the exception a signal handler raised
/// (after the work stopped). A panic in the work is re-raised here (pyo3 turns it into
/// `PanicException`).
pub fn run<T: Send>(
    py: Python<'_>,
    on_record: Option<OnRecord<'_>>,
    work: impl FnOnce(&mut dyn FnMut(&IterationRecord) -> bool) -> T + Send,
) -> PyResult<T> {
    let (tx, rx) = mpsc::channel::<IterationRecord>();
    let (reply_tx, reply_rx) = mpsc::channel::<bool>();
    let forward = on_record.is_some();
    let mut on_record = on_record;
    let mut err: Option<PyErr> = None;
    std::thread::scope(|s| {
        let worker = s.spawn(move || {
            let mut observer = |rec: &IterationRecord| {
                if !forward {
                    return true;
                }
                // The caller gone (interrupted) or an answer lost: stop.
                tx.send(rec.clone()).is_ok() && reply_rx.recv().unwrap_or(false)
            };
            work(&mut observer)
            // `tx` drops here: the waiting thread sees the channel disconnect.
        });
        let mut rx = rx;
        loop {
            // (`Receiver` is not `Sync`: it goes into the GIL-free closure and comes back.)
            let (back, got) = py.detach(move || {
                let got = rx.recv_timeout(POLL);
                (rx, got)
            });
            rx = back;
            match got {
                Ok(rec) => {
                    let keep = match on_record.as_mut() {
                        Some(f) if err.is_none() => f(py, &rec).unwrap_or_else(|e| {
                            // The error will be raised: stop the rest of the work too (the
                            // fit solves after learning), as on Ctrl-C.
                            d3g::interrupt::request();
                            err = Some(e);
                            false
                        }),
                        _ => false,
                    };
                    let _ = reply_tx.send(keep);
                }
                Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {}
            }
            if let Err(e) = py.check_signals() {
                d3g::interrupt::request();
                // A worker waiting for an answer gets `false` (its channels close).
                drop(reply_tx);
                drop(rx);
                let joined = py.detach(move || worker.join());
                d3g::interrupt::clear();
                if let Err(panic) = joined {
                    std::panic::resume_unwind(panic);
                }
                return Err(e);
            }
        }
        let joined = py.detach(move || worker.join());
        if err.is_some() {
            d3g::interrupt::clear();
        }
        let out = match joined {
            Ok(v) => v,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        match err {
            Some(e) => Err(e),
            None => Ok(out),
        }
    })
}
