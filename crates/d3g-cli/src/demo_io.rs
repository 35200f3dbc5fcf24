//! Demonstration files (CSV, JSON, NumPy `.npy` and `.npz`, by extension): the formats live
//! in the `d3g-formats` crate, shared with the Python package; here they meet `anyhow`.

use anyhow::Result;
use d3g::demo::Demo;
use d3g::Game;
use std::path::Path;

pub use d3g_formats::Format;

/// Writes demonstrations of `game` (scenario `scenario`) to `path`, in the format of its
/// extension, atomically; creates the parent directory if needed.
pub fn write(path: &Path, scenario: &str, game: &Game, demos: &[Demo]) -> Result<()> {
    Ok(d3g_formats::write(path, scenario, game, demos)?)
}

/// Reads demonstrations from `path` (format by extension) and checks them against `game`.
pub fn read(path: &Path, game: &Game) -> Result<Vec<Demo>> {
    Ok(d3g_formats::read(path, game)?)
}

/// The format of `path` from its extension.
pub fn format_of(path: &Path) -> Result<Format> {
    Ok(Format::of(path)?)
}
