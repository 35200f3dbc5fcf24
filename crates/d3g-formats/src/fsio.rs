//! Writing a file atomically (a temporary file next to it, flushed, then renamed over it),
//! so a reader never sees a half-written demonstration or record file.

use crate::FormatError;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A fresh temporary path next to `path` that keeps its extension (`.x.png.<pid>.<n>.tmp.png`
/// for `x.png`), so writers that pick a format from the extension still work; shared with
/// the CLI's atomic writes.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let mut tmp = format!(".{name}.{}.{n}.tmp", std::process::id());
    if let Some(ext) = path.extension() {
        tmp.push('.');
        tmp.push_str(&ext.to_string_lossy());
    }
    path.with_file_name(tmp)
}

/// Creates the parent directory of `path` if it has one and it is missing.
pub(crate) fn ensure_parent(path: &Path) -> Result<(), FormatError> {
    match path.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(dir) => fs::create_dir_all(dir).map_err(|source| FormatError::CreateDir {
            dir: dir.display().to_string(),
            source,
        }),
        None => Ok(()),
    }
}

/// Writes `bytes` to `path` atomically (the directory must exist); the temporary file is
/// removed on failure.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    let tmp = temp_path(path);
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map_err(|source| FormatError::Write {
        path: path.display().to_string(),
        source,
    })
}
