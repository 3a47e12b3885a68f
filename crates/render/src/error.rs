//! Render errors: each names the file (if any) and the problem.

use std::path::PathBuf;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A view list such as `"0:0,60:10"` could not be parsed.
    #[error("invalid view list '{input}': {message}")]
    ParseViews { input: String, message: String },
    /// A camera or rig parameter is out of range (zero image size, bad fov, ...).
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    /// The meshes given to a rig have no vertices (or only non-finite ones).
    #[error("cannot frame cameras: {0}")]
    EmptyScene(String),
    /// Buffers passed together do not have matching sizes.
    #[error("size mismatch: {0}")]
    SizeMismatch(String),
    /// Writing an image failed.
    #[error("{}: {message}", path.display())]
    Write { path: PathBuf, message: String },
}

pub type Result<T> = std::result::Result<T, RenderError>;
