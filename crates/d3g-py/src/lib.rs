//! The `d3g` Python package's extension module `d3g._d3g`: scenarios, forward solves,
//! demonstrations, learning and the whole experiment, over the library's pipeline (nothing
//! here computes what the library or the CLI computes; this is conversion only).
//!
//! - [`scenario`]: `Scenario` (load, parameters, solve) and `Solution`;
//! - [`demos`]: `Demonstrations` (generated, from numpy arrays, from files);
//! - [`learning`]: `learn`, `LearnResult` and `run`;
//! - [`drive`]: `drive` and `DriveResult` (the receding-horizon controller);
//! - [`convert`]: numpy arrays ↔ trajectories, records → Python objects;
//! - [`file_layout`]: what a demonstration file says of its game, for reading it without
//!   a scenario;
//! - [`worker`]: long work on a worker thread with the GIL released, Ctrl-C checked;
//! - [`errors`]: the exception types and the library errors' messages.

#![warn(missing_docs)]

pub mod convert;
pub mod demos;
pub mod drive;
pub mod errors;
pub mod file_layout;
pub mod learning;
pub mod scenario;
pub mod worker;

use pyo3::prelude::*;

/// The extension module (re-exported by the pure-Python `d3g/__init__.py`).
#[pymodule]
fn _d3g(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ScenarioError", py.get_type::<errors::ScenarioError>())?;
    m.add("SolverError", py.get_type::<errors::SolverError>())?;
    m.add("FormatError", py.get_type::<errors::FormatError>())?;
    m.add_class::<scenario::PyScenario>()?;
    m.add_class::<scenario::PySolution>()?;
    m.add_class::<demos::PyDemonstrations>()?;
    m.add_class::<learning::PyLearnResult>()?;
    m.add_function(wrap_pyfunction!(learning::learn, m)?)?;
    m.add_function(wrap_pyfunction!(learning::run, m)?)?;
    m.add_class::<drive::PyDriveResult>()?;
    m.add_function(wrap_pyfunction!(drive::drive, m)?)?;
    m.add_function(wrap_pyfunction!(scenario::builtins, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
