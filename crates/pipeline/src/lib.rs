//! Stable-SCore end to end (paper Fig. 3, Sec. 3.3): render source and target under one
//! fixed camera rig, compute the semantic flow of every view pair with the 2D model, and
//! register the source onto the target with the flow loss added to the geometric terms.
//!
//! - [`plan`]: the job as data ([`Plan`], its [`Stage`]s; [`Plan::shipped`] the default);
//! - [`consensus`]: multi-view consistency score of the flows (the orientation search);
//! - [`geodesic_filter`]: geodesic consistency filter of the flows (limbs matched to the
//!   wrong limb);
//! - [`landmarks`]: user point pairs (Wrap, MeshLab, text, 3D points), their check and
//!   their registration term;
//! - [`layout_prior`]: geodesic trilateration of the source from the filter's anchors, a
//!   fading 3D pull that puts poorly matched limbs on the right limb;
//! - [`rematch`]: geodesically guided re-matching of the cells left without a match;
//! - [`flow_loss`]: the rendered-flow loss `L_flow = sum_i ||S~^i - S^i||_1` as a fixed
//!   sparse linear map of the projected deformed vertices;
//! - [`pipeline`]: the executor of a plan ([`run_pipeline`]);
//! - [`patch_fit`]: local rigid refinement of the registered mesh (hands turned about
//!   the forearm, parts slid along the target);
//! - [`oracle`]: flows from a ground-truth map (the benchmarks' oracle diagnostic);
//! - [`outputs`]: the files a registration writes.

pub mod articulated_start;
pub mod batch_jobs;
pub mod batch_pairs;
pub mod consensus;
pub mod corr3d;
pub mod flow_loss;
pub mod geodesic_filter;
pub mod geodesic_sketch;
pub mod intrinsic_orientation;
pub mod landmarks;
pub mod layout_prior;
pub mod oracle;
pub mod orientation;
mod orientation_scorer;
pub mod outputs;
pub mod patch_fit;
pub mod pipeline;
pub mod plan;
pub mod prepare;
pub mod rematch;
pub mod runner;
pub mod spectral;
pub mod views;

pub use consensus::{ConsensusConfig, multiview_consensus};
pub use flow_loss::{FlowLoss, FlowTarget};
pub use geodesic_filter::{GeodesicFilterConfig, GeodesicFilterReport, geodesic_consistency};
pub use layout_prior::{LayoutPriorConfig, trilaterate};
pub use oracle::OracleMap;
pub use orientation::{OrientationChoice, OrientationSearch, search_orientation};
pub use outputs::{Maps, correspondence_maps, write_outputs};
pub use patch_fit::{PatchFit, PatchFitConfig, PatchFitReport, fit_patches};
pub use pipeline::{
    Diagnostics, FrameReport, PipelineOutput, RunContext, SourcePreparation, StageReport,
    has_appearance, registration_distortion, registration_distortions, registration_turn,
    render_rgb_views, render_views, run_pipeline,
};
pub use plan::{
    FrameConfig, Guidance, Plan, RegisterStage, Resolution, RetryConfig, Stage, StageKind, UpAxis,
    UpChoice,
};
pub use runner::{PairInput, PairResult, PairRunner};
pub use spectral::{SourceBasis, SpectralConfig, SpectralRefinement, refine_spectral};
