//! Errors of the applications: each names the file (when there is one) and what is
//! missing or wrong.

use std::fmt;
use std::path::{Path, PathBuf};

use stablescore_mesh::MeshError;
use stablescore_render::RenderError;

/// Which input a problem concerns, so that a command line front end can name the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// The source character (the mesh that was registered).
    Source,
    /// The target character.
    Target,
    /// The source deformed onto the target (`registered.obj`).
    Registered,
    /// First registration of a blend (`--a`).
    A,
    /// Second registration of a blend (`--b`).
    B,
    /// The mesh that receives a texture or rig (source or target, by direction).
    Receiver,
    /// The mesh whose texture / colours / rig are read.
    Donor,
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Role::Source => "source mesh",
            Role::Target => "target mesh",
            Role::Registered => "registered mesh",
            Role::A => "registration A",
            Role::B => "registration B",
            Role::Receiver => "receiving mesh",
            Role::Donor => "donor mesh",
        })
    }
}

fn at(path: &Option<PathBuf>) -> String {
    path.as_ref()
        .map(|p| format!("{}: ", p.display()))
        .unwrap_or_default()
}

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum ApplyError {
    /// A file could not be read or written.
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    /// A text file (correspondence) is malformed at a 1-based line.
    #[error("{}: line {line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A mesh lacks something an application needs (UVs, texture, skin, ...).
    #[error("{}{role} has no {what}{}", at(path), if hint.is_empty() { String::new() } else { format!(" ({hint})") })]
    Missing {
        role: Role,
        path: Option<PathBuf>,
        what: String,
        hint: String,
    },
    /// Inputs that must agree (vertex counts, faces) do not.
    #[error("{0}")]
    Mismatch(String),
    /// A parameter is out of range.
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error(transparent)]
    Render(#[from] RenderError),
}

impl ApplyError {
    /// A [`ApplyError::Missing`] without a path (see [`ApplyError::name_file`]).
    pub fn missing(role: Role, what: impl Into<String>, hint: impl Into<String>) -> Self {
        Self::Missing {
            role,
            path: None,
            what: what.into(),
            hint: hint.into(),
        }
    }

    /// Attach `path` to a [`ApplyError::Missing`] error about `role` that has none yet;
    /// other errors are returned unchanged. Front ends call this once per input file.
    pub fn name_file(self, role: Role, file: &Path) -> Self {
        match self {
            Self::Missing {
                role: r,
                path: None,
                what,
                hint,
            } if r == role => Self::Missing {
                role: r,
                path: Some(file.to_path_buf()),
                what,
                hint,
            },
            other => other,
        }
    }

    /// [`ApplyError::name_file`] for several inputs at once.
    pub fn name_files(self, files: &[(Role, &Path)]) -> Self {
        files
            .iter()
            .fold(self, |e, (role, path)| e.name_file(*role, path))
    }
}

pub type Result<T> = std::result::Result<T, ApplyError>;

/// Write bytes atomically, turning mesh-crate I/O errors into [`ApplyError::Io`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    stablescore_mesh::io::atomic_write(path, bytes).map_err(ApplyError::from)
}
