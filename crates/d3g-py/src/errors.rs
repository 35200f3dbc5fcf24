//! Exceptions: every library error reaches Python as an exception carrying the library's
//! message (never a panic: the library returns errors and pyo3 turns a stray panic into
//! `PanicException`).

use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::PyErr;

create_exception!(
    _d3g,
    ScenarioError,
    PyValueError,
    "A scenario (built-in name, TOML file or text) that cannot be loaded; the message names \
     the origin and the key."
);
create_exception!(
    _d3g,
    SolverError,
    PyRuntimeError,
    "A solve or a learning run that failed (not a non-convergence: that is a status)."
);
create_exception!(
    _d3g,
    FormatError,
    PyValueError,
    "A demonstration file that cannot be read or written; the message names the file and \
     the place in it."
);

/// The one-line form of a scenario error: `<origin>: <key>: <message>`.
pub fn scenario_error(e: d3g::scenario::ScenarioError) -> PyErr {
    if e.key.is_empty() {
        ScenarioError::new_err(format!("{}: {}", e.origin, e.message))
    } else {
        ScenarioError::new_err(e.to_string())
    }
}

/// A library error as a `SolverError` with its message.
pub fn solver_error(e: impl std::fmt::Display) -> PyErr {
    SolverError::new_err(e.to_string())
}

/// A file-format error with its whole chain of causes, as the CLI prints it.
pub fn format_error(e: d3g_formats::FormatError) -> PyErr {
    let mut msg = e.to_string();
    let mut source = std::error::Error::source(&e);
    while let Some(s) = source {
        msg.push_str(": ");
        msg.push_str(&s.to_string());
        source = s.source();
    }
    FormatError::new_err(msg)
}

/// A `ValueError` (bad shapes, bad option values).
pub fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}
