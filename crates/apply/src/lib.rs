//! Downstream applications of a dense correspondence (paper Sec. 4.4, Fig. 6):
//! re-topology report, texture transfer both ways, rig transfer, shape interpolation,
//! and side-by-side previews.
//!
//! Inputs are what `stablescore register SOURCE TARGET --out DIR` writes:
//! `registered.obj` (source topology and UVs, positions on the target surface),
//! `correspondence.txt` (per source vertex a target surface point) and
//! `target_to_source.txt` (per target vertex a source surface point); see
//! [`correspondence`].
//!
//! Modules:
//! - [`correspondence`]: the correspondence file format (parse / write);
//! - [`retopo`]: re-topology quality report (Chamfer, flips, angle distortion);
//! - [`texture`]: texture re-export and baking through the correspondence;
//! - [`rig`]: skeleton refit, weight transfer, linear blend skinning;
//! - [`interpolate`]: position blends between two registrations;
//! - [`preview`]: side-by-side renders;
//! - [`jobs`]: the file-level pipelines the CLI subcommands run;
//! - [`appearance`], [`topology`], [`linalg`]: texture sampling, topology matching
//!   (welded glTF sources), 3x3 eigen / polar decompositions.

pub mod appearance;
pub mod correspondence;
pub mod error;
pub mod interpolate;
pub mod jobs;
pub mod linalg;
pub mod preview;
pub mod retopo;
pub mod rig;
pub mod texture;
pub mod topology;

pub use correspondence::{
    Correspondence, correspondence_to_string, load_correspondence, parse_correspondence,
    write_correspondence,
};
pub use error::{ApplyError, Result, Role};
