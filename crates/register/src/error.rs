//! Errors of the registration stage.

/// Why a mesh cannot be registered, or why a registration run failed.
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    /// The mesh cannot define a Poisson system (empty, degenerate faces, bad indices).
    #[error("{what}: {msg}")]
    BadMesh { what: String, msg: String },
    /// The sparse Cholesky factorization failed (the pinned system was not SPD).
    #[error("Poisson factorization failed for {what}: {msg}")]
    Factorization { what: String, msg: String },
    /// The configuration file is unreadable or invalid.
    #[error("config {path}: {msg}")]
    Config { path: String, msg: String },
    /// A correspondence / ground-truth file is malformed.
    #[error("{path}: {msg}")]
    BadFile { path: String, msg: String },
    #[error(transparent)]
    Mesh(#[from] stablescore_mesh::MeshError),
    #[error("I/O error on {path}: {msg}")]
    Io { path: String, msg: String },
}

impl RegisterError {
    pub(crate) fn bad_mesh(what: &str, msg: impl Into<String>) -> Self {
        Self::BadMesh {
            what: what.to_string(),
            msg: msg.into(),
        }
    }
}

pub type Result<T> = std::result::Result<T, RegisterError>;
