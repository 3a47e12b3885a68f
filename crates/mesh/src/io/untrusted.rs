//! Files that come from elsewhere: the references a mesh makes to other files, bounded
//! reads, and output paths that stay inside their output folder.
//!
//! A mesh downloaded from the web names other files (glTF buffers and images, OBJ
//! `mtllib` and `map_Kd`). By default such a reference must be a relative path that stays
//! inside the folder of the file that names it, after symlinks are resolved, and must be a
//! regular file: [`resolve_reference`] refuses absolute paths, drive letters, UNC paths,
//! URI schemes, `..` that climbs above the folder and symlinks that lead out of it, so a
//! character cannot make the run read `/dev/zero` or a private image elsewhere on the disk
//! (and then embed it in a GLB it writes). [`LoadOptions::allow_external_refs`] lifts the
//! folder rule, never the regular-file rule or the size caps.
//!
//! Every whole-file read of untrusted input goes through [`read_regular_file`]: the path
//! must name a regular file no larger than a stated cap, and at most that many bytes are
//! read even when the file grows meanwhile.
//!
//! Outputs: [`output_path`] is the one check of a path under an output folder that
//! `register`, `batch`, `transfer`, `interpolate` and `demo` use: plain relative
//! components only, and no existing symlink on the way that leads out of the folder.

use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// Largest mesh file read (OBJ, OFF, PLY, glTF, GLB): 4 GiB is about 50 million faces of
/// binary PLY, far above what the pipeline registers, and bounds a mistaken device or a
/// runaway file.
pub const MAX_MESH_FILE_BYTES: u64 = 4 << 30;
/// Largest external glTF buffer: the same bound as a mesh file (a buffer holds geometry).
pub const MAX_BUFFER_BYTES: u64 = MAX_MESH_FILE_BYTES;
/// Largest texture file: 256 MiB holds an uncompressed 8k x 8k RGBA image; the decoder's
/// own pixel and allocation limits (`decode_texture`) apply after it.
pub const MAX_TEXTURE_FILE_BYTES: u64 = 256 << 20;
/// Largest OBJ material library: MTL files are a few kilobytes of text; 16 MiB is far
/// beyond any real one.
pub const MAX_MTL_FILE_BYTES: u64 = 16 << 20;

/// Largest correspondence or ground-truth text file (`correspondence.txt`, `gt.txt`): a
/// line per vertex of ~50 bytes, so 4 GiB is some 80 million vertices.
pub const MAX_MAP_FILE_BYTES: u64 = 4 << 30;
/// Largest settings file (TOML or JSON configs, model `config.json`, `pairs.json`): they
/// are a few kilobytes; 64 MiB also holds a gen-pairs index of a million pairs.
pub const MAX_CONFIG_FILE_BYTES: u64 = 64 << 20;
/// Largest weights file (2D models, adapters, safetensors checkpoints): DINOv2-giant is
/// 4.4 GB in f32; 16 GiB leaves room and still bounds a mistaken device or runaway file.
pub const MAX_WEIGHTS_FILE_BYTES: u64 = 16 << 30;

/// [`read_regular_file`] of a text file: the error also says when it is not UTF-8.
pub fn read_text_file(path: &Path, max_bytes: u64) -> Result<String, String> {
    String::from_utf8(read_regular_file(path, max_bytes)?)
        .map_err(|_| "the file is not UTF-8 text".to_string())
}

/// How a loader treats the files a mesh names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Read referenced files outside the mesh's folder (absolute paths, `..`, symlinks
    /// leaving it). Off by default: a mesh from elsewhere could otherwise read any file
    /// the user can, and a texture read that way ends up in the outputs. Referenced files
    /// must still be regular files within the size caps.
    pub allow_external_refs: bool,
}

/// Read the whole of `path`, which must be a regular file of at most `max_bytes`; the
/// error says why not (not a regular file, too large, I/O error). At most `max_bytes`
/// are read even if the file grows after the check.
pub fn read_regular_file(path: &Path, max_bytes: u64) -> Result<Vec<u8>, String> {
    let len = regular_file_len(path)?;
    if len > max_bytes {
        return Err(format!(
            "the file has {len} bytes, more than the {max_bytes} allowed"
        ));
    }
    read_at_most(path, len.min(max_bytes), max_bytes)
}

/// Why [`read_regular_prefix`] failed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PrefixError {
    /// The file is shorter than the bytes asked for.
    Short(String),
    /// Not a regular file, over the cap, or an I/O error.
    Refused(String),
}

/// Read the first `len` bytes of `path`, which must be a regular file at least that long
/// (a glTF buffer is read up to its declared `byteLength` and no further).
pub fn read_regular_prefix(path: &Path, len: u64, max_bytes: u64) -> Result<Vec<u8>, PrefixError> {
    if len > max_bytes {
        return Err(PrefixError::Refused(format!(
            "its byteLength {len} is more than the {max_bytes} bytes allowed"
        )));
    }
    let file_len = regular_file_len(path).map_err(PrefixError::Refused)?;
    let short = |have: u64| {
        PrefixError::Short(format!(
            "the file has {have} bytes, but its byteLength is {len}"
        ))
    };
    if file_len < len {
        return Err(short(file_len));
    }
    let bytes = read_at_most(path, len, len).map_err(PrefixError::Refused)?;
    if (bytes.len() as u64) < len {
        return Err(short(bytes.len() as u64));
    }
    Ok(bytes)
}

/// The length of `path` when it is a regular file (symlinks followed); devices, FIFOs,
/// sockets and directories are refused before they are opened (opening a FIFO would
/// block, reading a device would not end).
fn regular_file_len(path: &Path) -> Result<u64, String> {
    let meta = std::fs::metadata(path).map_err(|e| format!("cannot read it: {e}"))?;
    if !meta.is_file() {
        return Err(format!("it is not a regular file ({})", file_kind(&meta)));
    }
    Ok(meta.len())
}

/// Open, re-check the opened handle (the path may have been swapped meanwhile) and read
/// at most `max_bytes`, pre-allocating `expected`.
fn read_at_most(path: &Path, expected: u64, max_bytes: u64) -> Result<Vec<u8>, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("cannot open it: {e}"))?;
    let meta = file
        .metadata()
        .map_err(|e| format!("cannot read it: {e}"))?;
    if !meta.is_file() {
        return Err(format!("it is not a regular file ({})", file_kind(&meta)));
    }
    let mut bytes = Vec::with_capacity(expected.min(max_bytes) as usize);
    file.take(max_bytes)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read it: {e}"))?;
    Ok(bytes)
}

fn file_kind(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a file"
    }
}

/// The file that `reference` (as written in a mesh file, already percent-decoded for
/// glTF) names, relative to `base_dir`, the folder of the file that names it.
///
/// Unless `opts.allow_external_refs`, the reference must be relative (no root, drive
/// letter, UNC prefix or URI scheme), its `..` must not climb above `base_dir`, and once
/// symlinks are resolved the file must still lie inside `base_dir`. Either way it must
/// exist and be a regular file. The error says why the reference is refused; nothing is
/// read.
pub fn resolve_reference(
    base_dir: &Path,
    reference: &str,
    opts: &LoadOptions,
) -> Result<PathBuf, String> {
    let base_dir = non_empty(base_dir);
    if reference.is_empty() {
        return Err("the reference is empty".into());
    }
    if reference.contains('\0') {
        return Err("the reference contains a NUL byte".into());
    }
    let path = if opts.allow_external_refs {
        base_dir.join(reference.replace('\\', "/"))
    } else {
        base_dir.join(relative_reference(reference)?)
    };
    let meta = std::fs::metadata(&path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => "no such file".to_string(),
        _ => format!("cannot read it: {e}"),
    })?;
    if !opts.allow_external_refs {
        let inside = |p: &Path| -> Result<PathBuf, String> {
            p.canonicalize()
                .map_err(|e| format!("cannot resolve '{}': {e}", p.display()))
        };
        let (base, file) = (inside(base_dir)?, inside(&path)?);
        if !file.starts_with(&base) {
            return Err(format!(
                "it resolves to '{}', outside the mesh's folder '{}' (a symlink leaves it)",
                file.display(),
                base.display()
            ));
        }
    }
    if !meta.is_file() {
        return Err(format!("it is not a regular file ({})", file_kind(&meta)));
    }
    Ok(path)
}

/// `reference` as a relative path that stays inside its folder (checked on the text,
/// before any file-system access). Backslashes count as separators, as Windows tools
/// write them.
fn relative_reference(reference: &str) -> Result<PathBuf, String> {
    let r = reference.replace('\\', "/");
    if r.starts_with("//") {
        return Err("it is a UNC path (references must be relative to the mesh's folder)".into());
    }
    if r.starts_with('/') {
        return Err(
            "it is an absolute path (references must be relative to the mesh's folder)".into(),
        );
    }
    let b = r.as_bytes();
    if b.len() >= 2 && b[0].is_ascii_alphabetic() && b[1] == b':' {
        return Err(
            "it starts with a drive letter (references must be relative to the mesh's folder)"
                .into(),
        );
    }
    if let Some((scheme, _)) = r.split_once(':')
        && !scheme.is_empty()
        && !scheme.contains('/')
        && scheme
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'))
        && scheme.starts_with(|c: char| c.is_ascii_alphabetic())
    {
        return Err(format!(
            "it is a '{scheme}:' URI, not a file relative to the mesh's folder"
        ));
    }
    let mut out = PathBuf::new();
    let mut depth = 0usize;
    for c in Path::new(&r).components() {
        match c {
            Component::Normal(part) => {
                out.push(part);
                depth += 1;
            }
            Component::CurDir => {}
            Component::ParentDir => {
                if depth == 0 {
                    return Err("its '..' climbs above the mesh's folder".into());
                }
                out.pop();
                depth -= 1;
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(
                    "it is an absolute path (references must be relative to the mesh's folder)"
                        .into(),
                );
            }
        }
    }
    if depth == 0 {
        return Err("it names the mesh's folder itself, not a file".into());
    }
    Ok(out)
}

/// `out_dir` joined with `rel`, for a file or folder a command writes: `rel` must be a
/// plain relative path (no root, drive, `.` or `..` components), and no part of it that
/// already exists may be a symlink leading out of `out_dir`. Every output path under a
/// user's `--out` goes through here (manifests name per-pair folders with it).
pub fn output_path(out_dir: &Path, rel: &Path) -> Result<PathBuf, String> {
    if rel.as_os_str().is_empty() {
        return Err("the output path is empty".into());
    }
    if let Some(c) = rel
        .components()
        .find(|c| !matches!(c, Component::Normal(_)))
    {
        let why = match c {
            Component::ParentDir => "'..'",
            Component::CurDir => "'.'",
            _ => "an absolute path",
        };
        return Err(format!(
            "'{}' must be a plain relative path inside the output folder (it has {why})",
            rel.display()
        ));
    }
    let text = rel.to_string_lossy();
    if text.contains('\\') || text.contains('\0') {
        return Err(format!(
            "'{}' must be a plain relative path inside the output folder (no backslashes or NUL)",
            rel.display()
        ));
    }
    let joined = out_dir.join(rel);
    let out_dir = non_empty(out_dir);
    // Symlinks already on the way: the deepest existing ancestor must resolve inside.
    if let Ok(base) = out_dir.canonicalize() {
        let mut probe = joined.clone();
        loop {
            if std::fs::symlink_metadata(&probe).is_ok() {
                if let Ok(real) = probe.canonicalize()
                    && !real.starts_with(&base)
                {
                    return Err(format!(
                        "'{}' resolves to '{}', outside the output folder '{}'",
                        rel.display(),
                        real.display(),
                        base.display()
                    ));
                }
                break;
            }
            if !probe.pop() || probe == out_dir {
                break;
            }
        }
    }
    Ok(joined)
}

/// `dir`, or `.` for the empty path (the parent of a bare file name).
fn non_empty(dir: &Path) -> &Path {
    if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_references_are_normalised_and_escapes_refused() {
        assert_eq!(
            relative_reference("tex/../a.png").unwrap(),
            PathBuf::from("a.png")
        );
        assert_eq!(
            relative_reference(r"sub\a.png").unwrap(),
            PathBuf::from("sub/a.png")
        );
        for bad in [
            "/dev/zero",
            "../a.png",
            "sub/../../a.png",
            r"C:\x.png",
            "c:x.png",
            r"\\server\share\x.png",
            "//server/share/x.png",
            "file:///etc/passwd",
            "http://example.com/x.png",
            ".",
            "sub/..",
        ] {
            assert!(relative_reference(bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn output_paths_must_be_plain_relative() {
        let d = Path::new("/tmp/out");
        assert_eq!(
            output_path(d, Path::new("a/b")).unwrap(),
            PathBuf::from("/tmp/out/a/b")
        );
        for bad in ["/etc", "../x", "a/../../x", "./a", "", r"a\..\x"] {
            assert!(output_path(d, Path::new(bad)).is_err(), "{bad} accepted");
        }
    }
}
