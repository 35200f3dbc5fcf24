//! File output. Every file is written atomically: the bytes go to a temporary file in the
//! same directory, which is flushed and then renamed over the target, so a reader never sees
//! a half-written file and an interrupted run leaves the previous version intact.

use anyhow::{Context, Result};
use d3g_formats::temp_path;
use serde::Serialize;
use std::fs;
use std::io::Write;
use std::path::Path;

/// Creates `dir` and its parents if needed.
pub fn ensure_dir(dir: &Path) -> Result<()> {
    fs::create_dir_all(dir).with_context(|| format!("cannot create directory `{}`", dir.display()))
}

/// Runs `write` on a temporary path next to `path`, then renames the result over `path`.
/// The temporary file is removed if `write` or the rename fails.
pub fn with_atomic_path<T>(path: &Path, write: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    let tmp = temp_path(path);
    let result = write(&tmp).and_then(|v| {
        fs::rename(&tmp, path)
            .with_context(|| format!("cannot move `{}` into place", tmp.display()))?;
        Ok(v)
    });
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.with_context(|| format!("cannot write `{}`", path.display()))
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    with_atomic_path(path, |tmp| {
        let mut f = fs::File::create(tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        Ok(())
    })
}

/// Writes `value` as pretty-printed JSON (with a final newline) to `path` atomically.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let bytes = d3g_formats::records::json_bytes(value)
        .map_err(|e| anyhow::anyhow!("cannot serialise `{}`: {e}", path.display()))?;
    write_atomic(path, &bytes)
}

/// Writes a CSV file with a header row to `path` atomically. Every row must have as many
/// cells as the header.
pub fn write_csv<S: AsRef<str>>(path: &Path, header: &[S], rows: &[Vec<String>]) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let encode = |w: &mut csv::Writer<Vec<u8>>| -> Result<()> {
        w.write_record(header.iter().map(|h| h.as_ref()))?;
        for row in rows {
            w.write_record(row)?;
        }
        w.flush()?;
        Ok(())
    };
    encode(&mut w).with_context(|| format!("cannot encode `{}`", path.display()))?;
    let bytes = w
        .into_inner()
        .map_err(|e| anyhow::anyhow!("{}", e.error()))?;
    write_atomic(path, &bytes)
}

pub use d3g_formats::table::cell;

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("d3g-io-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp_files() {
        let dir = scratch("atomic");
        let p = dir.join("a.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn failed_write_names_the_file_and_cleans_up() {
        let dir = scratch("fail");
        let p = dir.join("x.png");
        let err = with_atomic_path(&p, |tmp| -> Result<()> {
            assert!(tmp.to_string_lossy().ends_with(".png"));
            fs::write(tmp, b"partial")?;
            anyhow::bail!("boom")
        })
        .unwrap_err();
        assert!(format!("{err:#}").contains("x.png"), "{err:#}");
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 0);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn csv_cells_round_trip() {
        for v in [0.1, -2.5e-12, 1.0, 123456789.125] {
            assert_eq!(cell(v).parse::<f64>().unwrap(), v);
        }
    }
}
