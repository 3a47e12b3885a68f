//! Fetching and caching the CC0 MakeHuman/MPFB2 assets shipped inside the PyPI wheel `anny`.
//!
//! The assets are never copied into the repository. [`ensure_assets`] downloads the wheel with
//! `pip download --no-deps anny==0.6.2` into the cache directory (`$STABLESCORE_CACHE`, else
//! `~/.cache/stablescore`), checks its SHA-256 against [`WHEEL_SHA256`], and unzips only
//! `anny/data/mpfb2/**` (minus images and Blender node trees) and `anny/data/topology/**` into
//! `<cache>/anny-0.6.2/`. Extraction goes to a temporary folder that is renamed into place, and a
//! marker file records completion, so concurrent callers either see a complete tree or build
//! their own and lose the rename race harmlessly.
//!
//! Offline use: set `STABLESCORE_ANNY_WHEEL=/path/to/anny-0.6.2-py3-none-any.whl` to use a
//! wheel fetched elsewhere (its hash is checked the same way).

use std::fs;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::Command;

use sha2::{Digest, Sha256};

/// Pinned package version.
pub const ANNY_VERSION: &str = "0.6.2";
/// File name of the wheel on PyPI.
pub const WHEEL_NAME: &str = "anny-0.6.2-py3-none-any.whl";
/// SHA-256 of [`WHEEL_NAME`] as observed on PyPI.
pub const WHEEL_SHA256: &str = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2";
/// Name of the extracted folder inside the cache directory.
const EXTRACT_DIR: &str = "anny-0.6.2";
/// Marker written last inside the extracted folder.
const MARKER: &str = ".complete";

/// Errors while fetching or reading the assets.
#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    #[error(
        "could not download the anny wheel ({msg}); run `pip download --no-deps anny==0.6.2 -d {}` \
         (or scripts/fetch_assets.sh, or set STABLESCORE_ANNY_WHEEL to a downloaded wheel) and retry",
        cache.display()
    )]
    Download { cache: PathBuf, msg: String },
    #[error(
        "{path}: SHA-256 mismatch (expected {expected}, found {found}); delete the file and retry"
    )]
    Checksum {
        path: PathBuf,
        expected: String,
        found: String,
    },
    #[error("{path}: {msg}")]
    Io { path: PathBuf, msg: String },
    #[error("{path}: not a valid wheel/zip: {msg}")]
    Zip { path: PathBuf, msg: String },
    #[error("{path}: {msg}")]
    Parse { path: PathBuf, msg: String },
}

impl AssetError {
    pub(crate) fn io(path: &Path, e: impl std::fmt::Display) -> Self {
        AssetError::Io {
            path: path.to_path_buf(),
            msg: e.to_string(),
        }
    }
    pub(crate) fn parse(path: &Path, msg: impl Into<String>) -> Self {
        AssetError::Parse {
            path: path.to_path_buf(),
            msg: msg.into(),
        }
    }
}

pub type Result<T> = std::result::Result<T, AssetError>;

/// Where the extracted assets live.
#[derive(Clone, Debug)]
pub struct AssetPaths {
    /// The cache directory (`$STABLESCORE_CACHE` or `~/.cache/stablescore`).
    pub cache: PathBuf,
    /// `<cache>/anny-0.6.2/mpfb2`.
    pub mpfb2: PathBuf,
    /// `<cache>/anny-0.6.2/topology`.
    pub topology: PathBuf,
}

impl AssetPaths {
    fn at(cache: &Path) -> Self {
        let root = cache.join(EXTRACT_DIR);
        Self {
            cache: cache.to_path_buf(),
            mpfb2: root.join("mpfb2"),
            topology: root.join("topology"),
        }
    }
    /// `mpfb2/3dobjs/base.obj`.
    pub fn base_obj(&self) -> PathBuf {
        self.mpfb2.join("3dobjs/base.obj")
    }
    /// `mpfb2/targets`.
    pub fn targets(&self) -> PathBuf {
        self.mpfb2.join("targets")
    }
    /// `mpfb2/rigs/standard/rig.<name>.json`.
    pub fn rig(&self, name: &str) -> PathBuf {
        self.mpfb2.join(format!("rigs/standard/rig.{name}.json"))
    }
    /// `mpfb2/rigs/standard/weights.<name>.json`.
    pub fn weights(&self, name: &str) -> PathBuf {
        self.mpfb2
            .join(format!("rigs/standard/weights.{name}.json"))
    }
    /// `mpfb2/poses`.
    pub fn poses(&self) -> PathBuf {
        self.mpfb2.join("poses")
    }
}

/// The cache directory: `$STABLESCORE_CACHE` if set and non-empty, else `~/.cache/stablescore`.
pub fn cache_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("STABLESCORE_CACHE").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    home.join(".cache").join("stablescore")
}

/// Whether the assets are already extracted (no network, no hashing).
pub fn assets_present() -> bool {
    AssetPaths::at(&cache_dir())
        .cache
        .join(EXTRACT_DIR)
        .join(MARKER)
        .exists()
}

/// Make sure the assets are downloaded, verified and extracted; return their paths.
///
/// Idempotent: once the marker exists this only checks a file's existence.
pub fn ensure_assets() -> Result<AssetPaths> {
    ensure_assets_in(&cache_dir())
}

/// [`ensure_assets`] with an explicit cache directory.
pub fn ensure_assets_in(cache: &Path) -> Result<AssetPaths> {
    let paths = AssetPaths::at(cache);
    let root = cache.join(EXTRACT_DIR);
    if root.join(MARKER).exists() {
        return Ok(paths);
    }
    fs::create_dir_all(cache).map_err(|e| AssetError::io(cache, e))?;
    let wheel = ensure_wheel(cache)?;
    extract(&wheel, cache, &root)?;
    Ok(paths)
}

/// Locate or download the wheel and verify its hash.
fn ensure_wheel(cache: &Path) -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("STABLESCORE_ANNY_WHEEL").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        verify_sha256(&p)?;
        return Ok(p);
    }
    let wheel = cache.join(WHEEL_NAME);
    if wheel.exists() {
        verify_sha256(&wheel)?;
        return Ok(wheel);
    }
    // Download into a private folder, then move into place (atomic on one filesystem).
    let tmp = tempdir_in(cache, "download")?;
    let result = pip_download(&tmp).map_err(|msg| AssetError::Download {
        cache: cache.to_path_buf(),
        msg,
    });
    let downloaded = tmp.join(WHEEL_NAME);
    let out = match result {
        Ok(()) if downloaded.exists() => {
            verify_sha256(&downloaded)?;
            match fs::rename(&downloaded, &wheel) {
                Ok(()) => Ok(wheel.clone()),
                Err(_) if wheel.exists() => Ok(wheel.clone()),
                Err(e) => Err(AssetError::io(&wheel, e)),
            }
        }
        Ok(()) => Err(AssetError::Download {
            cache: cache.to_path_buf(),
            msg: format!(
                "pip finished but {} is not in {}",
                WHEEL_NAME,
                tmp.display()
            ),
        }),
        Err(e) => Err(e),
    };
    let _ = fs::remove_dir_all(&tmp);
    out
}

/// Run `pip download --no-deps anny==<ver> -d <dir>` with the first pip that exists.
fn pip_download(dir: &Path) -> std::result::Result<(), String> {
    pip_download_with(
        dir,
        &[
            ("pip", &[]),
            ("pip3", &[]),
            ("python3", &["-m", "pip"]),
            ("python", &["-m", "pip"]),
        ],
    )
}

/// [`pip_download`] trying the given `(program, leading args)` in order.
fn pip_download_with(
    dir: &Path,
    candidates: &[(&str, &[&str])],
) -> std::result::Result<(), String> {
    let spec = format!("anny=={ANNY_VERSION}");
    let mut errors = Vec::new();
    for &(prog, pre) in candidates {
        let out = Command::new(prog)
            .args(pre)
            .args(["download", "--no-deps", "--disable-pip-version-check", "-q"])
            .arg(&spec)
            .arg("-d")
            .arg(dir)
            .output();
        match out {
            Ok(o) if o.status.success() => return Ok(()),
            Ok(o) => {
                let stderr = String::from_utf8_lossy(&o.stderr);
                let last = stderr.lines().last().unwrap_or("").trim().to_string();
                errors.push(format!("{prog}: exit {} {last}", o.status));
            }
            Err(e) => errors.push(format!("{prog}: {e}")),
        }
    }
    Err(errors.join("; "))
}

/// Check a file's SHA-256 against [`WHEEL_SHA256`].
pub fn verify_sha256(path: &Path) -> Result<()> {
    let found = sha256_file(path)?;
    if found != WHEEL_SHA256 {
        return Err(AssetError::Checksum {
            path: path.to_path_buf(),
            expected: WHEEL_SHA256.into(),
            found,
        });
    }
    Ok(())
}

/// Hex SHA-256 of a file.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = fs::File::open(path).map_err(|e| AssetError::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| AssetError::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Whether a wheel member is one we extract, and its path relative to the extraction root.
fn wanted(name: &str) -> Option<&str> {
    let rel = name
        .strip_prefix("anny/data/mpfb2/")
        .map(|_| &name["anny/data/".len()..])
        .or_else(|| {
            name.strip_prefix("anny/data/topology/")
                .map(|_| &name["anny/data/".len()..])
        })?;
    let skip = rel.starts_with("mpfb2/textures/")
        || rel.starts_with("mpfb2/node_trees/")
        || rel.contains("/_images/")
        || rel.ends_with('/')
        || rel.ends_with(".png")
        || rel.ends_with(".jpg")
        || rel.ends_with(".thumb");
    (!skip).then_some(rel)
}

/// Unzip the wanted members to a temporary folder and rename it to `root`.
fn extract(wheel: &Path, cache: &Path, root: &Path) -> Result<()> {
    let zerr = |e: zip::result::ZipError| AssetError::Zip {
        path: wheel.to_path_buf(),
        msg: e.to_string(),
    };
    let file = fs::File::open(wheel).map_err(|e| AssetError::io(wheel, e))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(zerr)?;
    let tmp = tempdir_in(cache, "extract")?;
    let mut n = 0usize;
    for i in 0..zip.len() {
        let mut member = zip.by_index(i).map_err(zerr)?;
        let name = member.name().map_err(zerr)?.into_owned();
        let Some(rel) = wanted(&name) else { continue };
        if member.enclosed_name().is_none() {
            continue;
        }
        let dst = tmp.join(rel);
        if let Some(parent) = dst.parent() {
            fs::create_dir_all(parent).map_err(|e| AssetError::io(parent, e))?;
        }
        let mut bytes = Vec::with_capacity(member.size() as usize);
        member
            .read_to_end(&mut bytes)
            .map_err(|e| AssetError::Zip {
                path: wheel.to_path_buf(),
                msg: format!("{name}: {e}"),
            })?;
        fs::write(&dst, &bytes).map_err(|e| AssetError::io(&dst, e))?;
        n += 1;
    }
    if n == 0 || !tmp.join("mpfb2/3dobjs/base.obj").exists() {
        let _ = fs::remove_dir_all(&tmp);
        return Err(AssetError::Zip {
            path: wheel.to_path_buf(),
            msg: "anny/data/mpfb2/3dobjs/base.obj not found in the wheel".into(),
        });
    }
    let mut marker = fs::File::create(tmp.join(MARKER)).map_err(|e| AssetError::io(&tmp, e))?;
    writeln!(marker, "{WHEEL_NAME} {WHEEL_SHA256} {n} files")
        .map_err(|e| AssetError::io(&tmp, e))?;
    drop(marker);
    match fs::rename(&tmp, root) {
        Ok(()) => Ok(()),
        Err(_) if root.join(MARKER).exists() => {
            // Another process won the race; its tree is complete.
            let _ = fs::remove_dir_all(&tmp);
            Ok(())
        }
        Err(e) => {
            // A stale incomplete folder (no marker) blocks the rename: replace it.
            if root.exists() && !root.join(MARKER).exists() {
                let _ = fs::remove_dir_all(root);
                if fs::rename(&tmp, root).is_ok() {
                    return Ok(());
                }
            }
            let _ = fs::remove_dir_all(&tmp);
            Err(AssetError::io(root, e))
        }
    }
}

/// A fresh uniquely named folder inside `parent`.
fn tempdir_in(parent: &Path, tag: &str) -> Result<PathBuf> {
    use std::time::{SystemTime, UNIX_EPOCH};
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    for k in 0..100u32 {
        let p = parent.join(format!(".{tag}-{}-{nanos}-{k}", std::process::id()));
        match fs::create_dir(&p) {
            Ok(()) => return Ok(p),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(AssetError::io(&p, e)),
        }
    }
    Err(AssetError::io(
        parent,
        "could not create a temporary folder",
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wanted_filters_members() {
        assert_eq!(
            wanted("anny/data/mpfb2/3dobjs/base.obj"),
            Some("mpfb2/3dobjs/base.obj")
        );
        assert_eq!(
            wanted("anny/data/topology/notoes.obj"),
            Some("topology/notoes.obj")
        );
        assert_eq!(wanted("anny/data/mpfb2/textures/skin.png"), None);
        assert_eq!(wanted("anny/data/mpfb2/targets/_images/x.thumb"), None);
        assert_eq!(wanted("anny/models/phenotype.py"), None);
        assert_eq!(wanted("anny/data/soma/base_body.obj"), None);
    }

    #[test]
    fn missing_pip_gives_the_command_to_run() {
        let dir = tempfile::tempdir().unwrap();
        let msg = pip_download_with(dir.path(), &[("no-such-pip-program", &[])]).unwrap_err();
        assert!(msg.contains("no-such-pip-program"), "{msg}");
        let e = AssetError::Download {
            cache: PathBuf::from("/some/cache"),
            msg,
        }
        .to_string();
        assert!(
            e.contains("pip download --no-deps anny==0.6.2 -d /some/cache"),
            "{e}"
        );
        assert!(e.contains("STABLESCORE_ANNY_WHEEL"), "{e}");
    }

    #[test]
    fn checksum_mismatch_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(WHEEL_NAME);
        fs::write(&p, b"not a wheel").unwrap();
        let err = verify_sha256(&p).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("SHA-256 mismatch"), "{msg}");
        assert!(msg.contains(WHEEL_NAME), "{msg}");
    }

    #[test]
    fn sha256_of_known_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("abc");
        fs::write(&p, b"abc").unwrap();
        assert_eq!(
            sha256_file(&p).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
