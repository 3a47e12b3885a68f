//! 2D character correspondence model (paper Sec. 3.2): a backbone (trait, with a compact
//! trainable U-Net by default), a GeoAware-SC style adapter to L2-normalised per-pixel
//! embeddings, the training losses (CLIP-style InfoNCE + geometry-grounded negative loss),
//! and semantic-flow inference (mutual nearest neighbours between source and target views).

pub mod adapter;
pub mod backbone;
pub mod dinov2;
pub mod flow;
pub mod foundation;
pub mod input;
pub mod loss;
pub mod matcher;
pub mod model;
pub mod net;
pub mod safetensors;
pub mod viz;

pub use adapter::{Adapter, AdapterConfig};
pub use backbone::{Backbone, UNetBackbone, UNetConfig};
pub use flow::{FlowConfig, SemanticFlow, semantic_flow, semantic_flows};
pub use input::{BodyFrame, ImageKind, ViewImage};
pub use matcher::{GridMatches, MatchFilter, match_grids, match_grids_on, nearest_neighbours};
pub use model::{LoadedModel, load_any};
pub use net::{Corr2d, CorrespondenceModel, EmbeddingMap, ModelConfig};

use burn::prelude::*;

/// Reads an integer tensor to the host as `i64`.
pub fn host_i64<const D: usize>(t: Tensor<D, Int>) -> Vec<i64> {
    t.try_into_vec_as::<i64>()
        .unwrap_or_else(|e| panic!("reading a tensor back from the backend failed: {e}"))
}

/// Reads a float tensor to the host as `f32` (converting the dtype if needed).
///
/// A failure here is an internal backend error, not bad input.
pub fn host_f32<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>()
        .unwrap_or_else(|e| panic!("reading a tensor back from the backend failed: {e}"))
}

/// The bytes of a weights file (2D model, adapter, safetensors checkpoint): a regular file
/// of at most [`stablescore_mesh::io::untrusted::MAX_WEIGHTS_FILE_BYTES`]; the error names it.
pub(crate) fn read_weights_file(path: &std::path::Path) -> anyhow::Result<Vec<u8>> {
    use stablescore_mesh::io::untrusted::{MAX_WEIGHTS_FILE_BYTES, read_regular_file};
    read_regular_file(path, MAX_WEIGHTS_FILE_BYTES)
        .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))
}
