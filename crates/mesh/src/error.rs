//! Errors that name the file and the problem.

use std::path::{Path, PathBuf};

/// What went wrong with a mesh (independent of where it came from).
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MeshErrorKind {
    #[error("file is empty")]
    Empty,
    #[error("unsupported format '{0}' (supported: obj, off, ply, gltf, glb)")]
    UnsupportedFormat(String),
    #[error("parse error at line {line}: {msg}")]
    Parse { line: usize, msg: String },
    #[error("file is truncated: {0}")]
    Truncated(String),
    #[error("non-finite coordinate (NaN or inf) at vertex {0}")]
    NonFinite(usize),
    #[error("face {face} refers to vertex {index}, but there are only {n} vertices")]
    IndexOutOfRange { face: usize, index: i64, n: usize },
    #[error("mesh has no faces")]
    NoFaces,
    #[error("mesh has zero total area (all faces degenerate)")]
    ZeroArea,
    #[error("mesh is non-manifold: {0} edges shared by more than two faces")]
    NonManifold(usize),
    #[error("{0}")]
    Invalid(String),
    #[error("iterative solver did not converge: {0}")]
    NotConverged(String),
    #[error("I/O error: {0}")]
    Io(String),
}

/// A mesh error, with the file it concerns when there is one.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("{}: {kind}", path.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "<mesh>".into()))]
pub struct MeshError {
    pub path: Option<PathBuf>,
    pub kind: MeshErrorKind,
}

impl MeshError {
    pub fn new(kind: MeshErrorKind) -> Self {
        Self { path: None, kind }
    }
    pub fn at(path: &Path, kind: MeshErrorKind) -> Self {
        Self {
            path: Some(path.to_path_buf()),
            kind,
        }
    }
    /// Attach a path if none is set yet.
    pub fn with_path(mut self, path: &Path) -> Self {
        if self.path.is_none() {
            self.path = Some(path.to_path_buf());
        }
        self
    }
}

pub type Result<T> = std::result::Result<T, MeshError>;
