//! 2D character correspondence model (paper Sec. 3.2): backbone trait, adapter to
//! L2-normalised per-pixel embeddings, and semantic-flow inference (mutual nearest
//! neighbours between source and target renders). Lands with the 2D model issue.
