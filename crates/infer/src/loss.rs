//! Training losses of the 2D correspondence model (paper Sec. 3.2), in Burn so they
//! backpropagate into the adapter and backbone.
//!
//! Shapes: `src`, `tgt` are `[B, N, D]` unit embeddings sampled at `N` matched points of
//! `B` image pairs (row `i` of `src` matches row `i` of `tgt`); `valid` is `[B, N]` with 1
//! for real points and 0 for padding.

use burn::config::Config;
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, relu};

/// Lower clamp of the temperature: CLIP clamps its logit scale at 100.
pub const MIN_TEMPERATURE: f64 = 0.01;
/// Upper clamp of the temperature.
pub const MAX_TEMPERATURE: f64 = 1.0;

/// `tau = exp(clamp(ln_tau, ln 0.01, ln 1))` from the `[1]` log-temperature parameter.
pub fn temperature(log_temperature: Tensor<1>) -> Tensor<1> {
    log_temperature
        .clamp(MIN_TEMPERATURE.ln(), MAX_TEMPERATURE.ln())
        .exp()
}

/// Symmetric CLIP-style InfoNCE over matched points (GeoAware-SC / CLIP):
///
/// `s_ij = <src_i, tgt_j> / tau`,
/// `L = 1/2 [ mean_i -log softmax_j(s_i.)_i + mean_j -log softmax_i(s_.j)_j ]`,
///
/// per pair `b`, means over valid points, averaged over the batch (weighted by valid
/// counts). Padding columns are excluded from the softmax (logit `-1e4`).
pub fn info_nce(
    src: Tensor<3>,
    tgt: Tensor<3>,
    valid: Tensor<2>,
    log_temperature: Tensor<1>,
) -> Tensor<1> {
    let [b, n, _] = src.dims();
    let device = src.device();
    let tau = temperature(log_temperature).reshape([1, 1, 1]);
    let logits = src.matmul(tgt.swap_dims(1, 2)) / tau;
    let v_row = valid.clone().reshape([b, n, 1]);
    let v_col = valid.clone().reshape([b, 1, n]);
    // Invalid columns (targets) and rows (sources) drop out of the respective softmax.
    let masked_cols = logits.clone() + (v_col.clone() - 1.0) * 1e4;
    let masked_rows = logits + (v_row.clone() - 1.0) * 1e4;
    let eye = Tensor::<2>::eye(n, &device).reshape([1, n, n]);
    let diag_rows = (log_softmax(masked_cols, 2) * eye.clone()).sum_dim(2); // [B, N, 1]
    let diag_cols = (log_softmax(masked_rows, 1) * eye).sum_dim(1); // [B, 1, N]
    let count = valid.sum().clamp_min(1.0);
    let row_loss = (diag_rows * v_row).sum().neg() / count.clone();
    let col_loss = (diag_cols * v_col).sum().neg() / count;
    (row_loss + col_loss) * 0.5
}

/// How the geometry-grounded negative loss penalises a far pair's cosine similarity `c`.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum NegativePenalty {
    /// `|c|`: the paper's `||X_s(p) . X_t(q)||_2` for a scalar product (pushes far pairs to
    /// orthogonal).
    Abs,
    /// `relu(c)^2`: only penalises positive similarity, softly.
    ReluSquared,
}

/// Which far pairs enter the negative loss.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum NegativeMining {
    /// Every pair `(i, j)` of sampled points whose template geodesic distance exceeds the
    /// threshold (the expectation of the paper's random sampling of `(p, q)`).
    All,
    /// Per source point, only the most similar far target point (hard negative).
    Hardest,
}

/// Geometry-grounded negative loss (paper eq. 2), averaged instead of summed so its weight
/// does not depend on the number of sampled points:
///
/// `L_neg = sum_{i,j} F_ij pen(<src_i, tgt_j>) / sum_{i,j} F_ij`
///
/// where `far: [B, N, M]` is 1 where `G(v_i, v_j) > th` (template geodesic distance of the
/// two points' vertices) and both points are valid. With [`NegativeMining::Hardest`] only
/// the most similar far `j` per row counts (rows without a far `j` are skipped).
pub fn geodesic_negative_loss(
    src: Tensor<3>,
    tgt: Tensor<3>,
    far: Tensor<3>,
    penalty: NegativePenalty,
    mining: NegativeMining,
) -> Tensor<1> {
    let cos = src.matmul(tgt.swap_dims(1, 2));
    let pen = |c: Tensor<3>| match penalty {
        NegativePenalty::Abs => c.abs(),
        NegativePenalty::ReluSquared => relu(c).square(),
    };
    match mining {
        NegativeMining::All => {
            let count = far.clone().sum().clamp_min(1.0);
            (pen(cos) * far).sum() / count
        }
        NegativeMining::Hardest => {
            // Non-far entries pushed below any cosine so the max picks a far pair.
            let p = pen(cos) * far.clone() + (far.clone() - 1.0) * 4.0;
            let hardest = p.max_dim(2); // [B, N, 1]
            let has_far = far.max_dim(2); // 1 where the row has a far pair
            let count = has_far.clone().sum().clamp_min(1.0);
            (hardest * has_far).sum() / count
        }
    }
}

/// Settings of the total loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossConfig {
    /// `lambda_neg` (paper: 5.0).
    pub lambda_neg: f64,
    pub penalty: NegativePenalty,
    pub mining: NegativeMining,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            lambda_neg: 5.0,
            penalty: NegativePenalty::Abs,
            mining: NegativeMining::All,
        }
    }
}

/// [`total_loss`] of a batch of pairs embedded as `[sources; targets]` (`emb`: `2 b` maps):
/// the source points at `src_cells` of the first `b` maps, the target points at `tgt_cells`
/// of the last `b`.
pub fn paired_loss(
    emb: Tensor<4>,
    src_cells: &[Vec<u32>],
    tgt_cells: &[Vec<u32>],
    valid: Tensor<2>,
    far: Tensor<3>,
    log_temperature: Tensor<1>,
    cfg: &LossConfig,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let b = emb.dims()[0] / 2;
    let src = gather_points(emb.clone().narrow(0, 0, b), src_cells);
    let tgt = gather_points(emb.narrow(0, b, b), tgt_cells);
    total_loss(src, tgt, valid, far, log_temperature, cfg)
}

/// Total 2D loss `L = L_con + lambda_neg * L_neg`, returning `(total, l_con, l_neg)`.
pub fn total_loss(
    src: Tensor<3>,
    tgt: Tensor<3>,
    valid: Tensor<2>,
    far: Tensor<3>,
    log_temperature: Tensor<1>,
    cfg: &LossConfig,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let l_con = info_nce(src.clone(), tgt.clone(), valid, log_temperature);
    let l_neg = geodesic_negative_loss(src, tgt, far, cfg.penalty, cfg.mining);
    (l_con.clone() + l_neg.clone() * cfg.lambda_neg, l_con, l_neg)
}

/// Samples rows of a `[B, D, H, W]` embedding map at flat cell indices `[B, N]`
/// (`y * W + x`), giving `[B, N, D]` (nearest-cell sampling; differentiable).
pub fn gather_points(emb: Tensor<4>, cells: &[Vec<u32>]) -> Tensor<3> {
    let [b, d, h, w] = emb.dims();
    let n = cells.first().map_or(0, |c| c.len());
    let device = emb.device();
    let flat = emb.permute([0, 2, 3, 1]).reshape([b * h * w, d]);
    let mut idx = Vec::with_capacity(b * n);
    for (k, c) in cells.iter().enumerate() {
        assert_eq!(c.len(), n, "every pair needs the same number of points");
        idx.extend(c.iter().map(|&i| (k * h * w) as i64 + i as i64));
    }
    let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [b * n]), &device);
    flat.select(0, idx).reshape([b, n, d])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dev() -> Device {
        Device::flex()
    }

    fn t3(v: &[f32], s: [usize; 3]) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v.to_vec(), s), &dev())
    }

    fn t2(v: &[f32], s: [usize; 2]) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), s), &dev())
    }

    fn log_tau(tau: f64) -> Tensor<1> {
        Tensor::from_data(TensorData::new(vec![tau.ln() as f32], [1]), &dev())
    }

    fn scalar(t: Tensor<1>) -> f64 {
        crate::host_f32(t)[0] as f64
    }

    /// `-log softmax` of the entry `a` against one other entry `b`: `ln(1 + e^(b - a))`.
    fn nll2(a: f64, b: f64) -> f64 {
        (1.0 + (b - a).exp()).ln()
    }

    #[test]
    fn info_nce_identity_embeddings() {
        // s = I / 1: every row/col is softmax([1, 0]) -> loss ln(1 + e^-1) = 0.3132617.
        let e = t3(&[1.0, 0.0, 0.0, 1.0], [1, 2, 2]);
        let l = scalar(info_nce(
            e.clone(),
            e,
            t2(&[1.0, 1.0], [1, 2]),
            log_tau(1.0),
        ));
        assert!((l - 0.313_261_7).abs() < 1e-5, "{l}");
    }

    #[test]
    fn info_nce_asymmetric_hand_computed() {
        // src = [[1,0],[0.6,0.8]], tgt = I, tau = 0.5 -> s = [[2, 0], [1.2, 1.6]].
        // rows: ln(1+e^-2), ln(1+e^-0.4); cols: ln(1+e^-0.8), ln(1+e^-1.6).
        let src = t3(&[1.0, 0.0, 0.6, 0.8], [1, 2, 2]);
        let tgt = t3(&[1.0, 0.0, 0.0, 1.0], [1, 2, 2]);
        let l = scalar(info_nce(src, tgt, t2(&[1.0, 1.0], [1, 2]), log_tau(0.5)));
        let rows = (nll2(2.0, 0.0) + nll2(1.6, 1.2)) / 2.0;
        let cols = (nll2(2.0, 1.2) + nll2(1.6, 0.0)) / 2.0;
        let expected = 0.5 * (rows + cols);
        assert!(
            (expected - 0.298_736_2).abs() < 1e-6,
            "closed form {expected}"
        );
        assert!((l - expected).abs() < 1e-5, "{l} vs {expected}");
    }

    #[test]
    fn info_nce_ignores_padding_points() {
        // A third padded point with an embedding equal to point 0 would confuse row/col 0
        // if it were not masked; masked, the loss equals the 2-point identity case.
        let e = t3(&[1.0, 0.0, 0.0, 1.0, 1.0, 0.0], [1, 3, 2]);
        let l = scalar(info_nce(
            e.clone(),
            e,
            t2(&[1.0, 1.0, 0.0], [1, 3]),
            log_tau(1.0),
        ));
        assert!((l - nll2(1.0, 0.0)).abs() < 1e-5, "{l}");
    }

    #[test]
    fn temperature_is_clamped() {
        let t = scalar(temperature(log_tau(1e-4)));
        assert!((t - 0.01).abs() < 1e-6, "{t}");
        let t = scalar(temperature(log_tau(0.07)));
        assert!((t - 0.07).abs() < 1e-6, "{t}");
    }

    #[test]
    fn negative_loss_all_pairs_hand_computed() {
        // cos = src . tgt^T with src = [[1,0],[0.6,0.8]], tgt = [[0.8,0.6],[0,-1]]:
        // [[0.8, 0], [0.96, -0.8]]. Far pairs: (0,1), (1,0), (1,1).
        let src = t3(&[1.0, 0.0, 0.6, 0.8], [1, 2, 2]);
        let tgt = t3(&[0.8, 0.6, 0.0, -1.0], [1, 2, 2]);
        let far = t3(&[0.0, 1.0, 1.0, 1.0], [1, 2, 2]);
        let abs = scalar(geodesic_negative_loss(
            src.clone(),
            tgt.clone(),
            far.clone(),
            NegativePenalty::Abs,
            NegativeMining::All,
        ));
        assert!((abs - (0.0 + 0.96 + 0.8) / 3.0).abs() < 1e-6, "{abs}");
        let sq = scalar(geodesic_negative_loss(
            src.clone(),
            tgt.clone(),
            far.clone(),
            NegativePenalty::ReluSquared,
            NegativeMining::All,
        ));
        assert!((sq - 0.96f64 * 0.96 / 3.0).abs() < 1e-6, "{sq}");
        // Hardest: row 0 -> only j=1 (|0| = 0); row 1 -> max(|0.96|, |-0.8|) = 0.96.
        let hard = scalar(geodesic_negative_loss(
            src,
            tgt,
            far,
            NegativePenalty::Abs,
            NegativeMining::Hardest,
        ));
        assert!((hard - (0.0 + 0.96) / 2.0).abs() < 1e-6, "{hard}");
    }

    #[test]
    fn negative_loss_without_far_pairs_is_zero() {
        let e = t3(&[1.0, 0.0, 0.0, 1.0], [1, 2, 2]);
        let far = t3(&[0.0; 4], [1, 2, 2]);
        for m in [NegativeMining::All, NegativeMining::Hardest] {
            let l = scalar(geodesic_negative_loss(
                e.clone(),
                e.clone(),
                far.clone(),
                NegativePenalty::Abs,
                m,
            ));
            assert_eq!(l, 0.0);
        }
    }

    #[test]
    fn info_nce_gradient_matches_finite_differences() {
        let device = Device::flex().autodiff();
        let base = [
            0.3f32, -0.2, 0.9, 0.1, 0.5, -0.7, 0.2, 0.4, -0.6, 0.8, 0.05, 0.3,
        ];
        let tgt: Tensor<3> = Tensor::from_data(
            TensorData::new(base.iter().rev().copied().collect::<Vec<_>>(), [1, 3, 4]),
            &device,
        );
        let valid: Tensor<2> = Tensor::ones([1, 3], &device);
        let lt: Tensor<1> = Tensor::from_data(TensorData::new(vec![0.2f32.ln()], [1]), &device);
        let f = |v: &[f32]| -> f64 {
            let s: Tensor<3> = Tensor::from_data(TensorData::new(v.to_vec(), [1, 3, 4]), &device);
            crate::host_f32(info_nce(s, tgt.clone(), valid.clone(), lt.clone()))[0] as f64
        };
        let src: Tensor<3> =
            Tensor::from_data(TensorData::new(base.to_vec(), [1, 3, 4]), &device).require_grad();
        let loss = info_nce(src.clone(), tgt.clone(), valid.clone(), lt.clone());
        let grads = loss.backward();
        let g = crate::host_f32(src.grad(&grads).expect("grad"));
        let h = 1e-2f32;
        for k in 0..base.len() {
            let mut p = base;
            p[k] += h;
            let mut m = base;
            m[k] -= h;
            let fd = (f(&p) - f(&m)) / (2.0 * h as f64);
            assert!(
                (fd - g[k] as f64).abs() < 2e-3,
                "k={k}: fd {fd} vs {}",
                g[k]
            );
        }
    }

    #[test]
    fn gather_points_picks_cells() {
        // emb [2, 2, 1, 3]: pair 0 channel values 0..3 and 10..13, pair 1 20.., 30...
        let v: Vec<f32> = [
            0.0, 1.0, 2.0, 10.0, 11.0, 12.0, 20.0, 21.0, 22.0, 30.0, 31.0, 32.0,
        ]
        .to_vec();
        let emb: Tensor<4> = Tensor::from_data(TensorData::new(v, [2, 2, 1, 3]), &dev());
        let g = crate::host_f32(gather_points(emb, &[vec![2, 0], vec![1, 1]]));
        assert_eq!(g, vec![2.0, 12.0, 0.0, 10.0, 21.0, 31.0, 21.0, 31.0]);
    }
}
