//! Atomic file writes: write a temporary file in the destination directory, flush it
//! to disk, then rename it over the destination, so a reader never sees a half-written
//! file (rename within one directory is atomic on POSIX file systems).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{MeshError, MeshErrorKind, Result};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Temporary sibling path `.<name>.tmp.<pid>.<n>` of `path` (same directory, so the
/// final rename never crosses file systems).
fn temp_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp_name = format!(".{name}.tmp.{}.{n}", std::process::id());
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.join(tmp_name),
        _ => PathBuf::from(tmp_name),
    }
}

/// Write `bytes` to `path` atomically (temp file in the same directory + fsync + rename).
///
/// The parent directory must exist. On failure the temporary file is removed and the
/// destination is left untouched. Errors carry `path`.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    let io_err = |what: &str, e: std::io::Error| {
        MeshError::at(path, MeshErrorKind::Io(format!("{what}: {e}")))
    };
    let tmp = temp_sibling(path);
    let write = || -> std::io::Result<()> {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        Ok(())
    };
    if let Err(e) = write() {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err("cannot write temporary file", e));
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err("cannot rename temporary file into place", e));
    }
    Ok(())
}
/// [`atomic_write`], creating the parent directory first when it is missing (model files,
/// checkpoints and plots written into a fresh output folder).
pub fn atomic_write_creating_dir(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| {
            MeshError::at(
                dir,
                MeshErrorKind::Io(format!("cannot create the folder: {e}")),
            )
        })?;
    }
    atomic_write(path, bytes)
}
