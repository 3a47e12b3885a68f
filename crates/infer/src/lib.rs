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
pub mod safetensors;
pub mod viz;

pub use adapter::{Adapter, AdapterConfig};
pub use backbone::{Backbone, UNetBackbone, UNetConfig};
pub use flow::{FlowConfig, SemanticFlow, semantic_flow, semantic_flows};
pub use input::{ImageKind, ViewImage};
pub use matcher::{GridMatches, MatchFilter, match_grids, match_grids_on, nearest_neighbours};
pub use model::{Corr2d, CorrespondenceModel, EmbeddingMap, LoadedModel, ModelConfig};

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
