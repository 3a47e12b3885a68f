//! Training of the 2D correspondence model (paper Sec. 3.2): pairs rendered on the fly from
//! the parametric template, CLIP-style contrastive loss plus the geometry-grounded negative
//! loss, validation by 2D PCK and symmetry-flip rate, checkpoints and logs.

pub mod batch;
pub mod config;
pub mod data;
pub mod plot;
pub mod trainer;
pub mod validate;

pub use config::TrainConfig;
pub use data::{PairSource, PixelMatch, SyntheticPairs, TemplatePairs, TrainPair};
pub use trainer::{TrainOptions, TrainReport, build_source, train};
pub use validate::ValMetrics;
