//! The yaw-and-flip rotation search (`--search-rotation`): candidate turns of the source
//! scored by multi-view flow consistency.

use crate::config::*;
use crate::orientation::consistency_score;
use burn::prelude::Device;
use glam::DMat3;
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;

/// The outcome of a [`RotationSearch`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct RotationChoice {
    /// Degrees about `+Y` of the kept candidate.
    pub yaw_deg: f64,
    /// Whether the kept candidate is turned upside down.
    pub flipped: bool,
    /// Its consistency score.
    pub score: f64,
    /// `(yaw_deg, flipped, score)` of every candidate.
    pub candidates: Vec<(f64, bool, f64)>,
}

impl RotationChoice {
    /// The rotation `R = R_y(yaw) R_x(flip ? pi : 0)`.
    pub fn matrix(&self) -> DMat3 {
        candidate_rotation(self.yaw_deg, self.flipped)
    }
}

/// `R_y(yaw) R_x(pi if flipped)`.
pub fn candidate_rotation(yaw_deg: f64, flipped: bool) -> DMat3 {
    let flip = if flipped {
        DMat3::from_rotation_x(std::f64::consts::PI)
    } else {
        DMat3::IDENTITY
    };
    DMat3::from_rotation_y(yaw_deg.to_radians()) * flip
}

/// Scores the candidate rotations of `search` for the source `src` against `tgt` (both in
/// their unit frames, with their appearance for an RGB model) and returns the best (ties:
/// the earlier candidate, i.e. no rotation).
pub fn search_rotation(
    src: &Mesh,
    tgt: &Mesh,
    model: &LoadedModel,
    cfg: &PipelineConfig,
    search: &RotationSearch,
    infer_device: &Device,
) -> anyhow::Result<RotationChoice> {
    anyhow::ensure!(
        search.yaw_steps >= 1,
        "rotation search needs yaw_steps >= 1"
    );
    let mut candidates = Vec::new();
    for flipped in [false, true] {
        if flipped && !search.flip {
            continue;
        }
        for k in 0..search.yaw_steps {
            let yaw = 360.0 * k as f64 / search.yaw_steps as f64;
            let score = consistency_score(
                src,
                tgt,
                candidate_rotation(yaw, flipped),
                model,
                cfg,
                &cfg.views,
                cfg.render_size,
                &search.consensus,
                infer_device,
            )?;
            candidates.push((yaw, flipped, score));
        }
    }
    let best = candidates
        .iter()
        .copied()
        .fold(None::<(f64, bool, f64)>, |acc, c| match acc {
            Some(a) if a.2 >= c.2 => Some(a),
            _ => Some(c),
        })
        .expect("at least one candidate");
    Ok(RotationChoice {
        yaw_deg: best.0,
        flipped: best.1,
        score: best.2,
        candidates,
    })
}
