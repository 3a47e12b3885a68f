//! The 3D-correspondence baseline of the paper's Table 4 (Diff3F style): the 2D model's
//! per-pixel embeddings are back-projected onto the mesh vertices and averaged over the
//! views, source vertices are matched to target vertices by nearest neighbour in embedding
//! space, and the matches supervise the registration as 3D point targets.
//!
//! ```text
//! e_v     = normalize( sum_i sum_{p in view i, v in face(p)} w_v(p) E_i(p) )
//! m(v)    = argmax_u <e_v, e'_u>                     (kept when the cycle closes)
//! L_corr  = sum_v c_v rho(||Phi_v - U_m(v)||) / sum_v c_v,   rho(d) = sqrt(d^2 + eps^2) - eps
//! ```
//!
//! `w_v(p)` are the barycentrics of the surface point seen through pixel `p`, `c_v` the
//! match similarity. Distances are in the target's unit frame.

use burn::tensor::{Int, Tensor, TensorData};
use glam::DVec3;
use stablescore_infer::matcher::nearest_neighbours_on;
use stablescore_infer::model::EmbeddingMap;
use stablescore_register::Loss;
use stablescore_render::{BACKGROUND, Raster};

/// Per-vertex embeddings back-projected from several views.
#[derive(Clone, Debug)]
pub struct VertexEmbeddings {
    pub dim: usize,
    /// `data[v * dim + k]`, unit length where `seen[v]`, zero elsewhere.
    pub data: Vec<f32>,
    /// Vertices seen in at least one view.
    pub seen: Vec<bool>,
}

/// Back-projects `grids[i]` (the embeddings of view `i`, any grid size) through
/// `rasters[i]` (the rasterization of the mesh with `n_vertices` vertices and faces `f`
/// under the same camera): every foreground pixel adds its grid cell's embedding to the
/// corners of its face, weighted by the barycentrics; sums are normalised to unit length.
pub fn back_project(
    n_vertices: usize,
    f: &[[u32; 3]],
    rasters: &[Raster],
    grids: &[EmbeddingMap],
) -> anyhow::Result<VertexEmbeddings> {
    anyhow::ensure!(
        rasters.len() == grids.len() && !grids.is_empty(),
        "back-projection: {} rasters for {} embedding grids",
        rasters.len(),
        grids.len()
    );
    let dim = grids[0].dim;
    let mut acc = vec![0.0f64; n_vertices * dim];
    let mut weight = vec![0.0f64; n_vertices];
    for (r, g) in rasters.iter().zip(grids) {
        anyhow::ensure!(g.dim == dim, "embedding grids of different widths");
        let (w, h) = (r.width as usize, r.height as usize);
        for y in 0..h {
            let gy = (y * g.height / h).min(g.height - 1);
            for x in 0..w {
                let p = y * w + x;
                let face = r.face[p];
                if face == BACKGROUND {
                    continue;
                }
                let cell = gy * g.width + (x * g.width / w).min(g.width - 1);
                let e = g.at(cell);
                let t = f[face as usize];
                for (&corner, &bk) in t.iter().zip(&r.bary[p]) {
                    let b = bk as f64;
                    if b <= 0.0 {
                        continue;
                    }
                    let v = corner as usize;
                    weight[v] += b;
                    for (a, &ek) in acc[v * dim..(v + 1) * dim].iter_mut().zip(e) {
                        *a += b * ek as f64;
                    }
                }
            }
        }
    }
    let mut data = vec![0.0f32; n_vertices * dim];
    let mut seen = vec![false; n_vertices];
    for v in 0..n_vertices {
        let a = &acc[v * dim..(v + 1) * dim];
        let norm = a.iter().map(|x| x * x).sum::<f64>().sqrt();
        if weight[v] > 0.0 && norm > 1e-12 {
            seen[v] = true;
            for (d, &x) in data[v * dim..(v + 1) * dim].iter_mut().zip(a) {
                *d = (x / norm) as f32;
            }
        }
    }
    Ok(VertexEmbeddings { dim, data, seen })
}

/// One 3D correspondence: source vertex -> target vertex, with its similarity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VertexMatch {
    pub source: u32,
    pub target: u32,
    pub similarity: f32,
}

impl VertexMatch {
    /// Vertex `i` to vertex `i` for every `i < n`, similarity 1 (two meshes of one topology).
    pub fn identity(n: usize) -> Vec<Self> {
        (0..n as u32)
            .map(|i| Self {
                source: i,
                target: i,
                similarity: 1.0,
            })
            .collect()
    }
}

/// Nearest-neighbour matches of the seen source vertices among the seen target vertices.
/// With `cycle_tolerance = Some(t)`, a match `v -> u` is kept only when the target's own
/// nearest source vertex lies within `t` (Euclidean, in `source_v`'s units) of `v`.
pub fn match_vertices(
    src: &VertexEmbeddings,
    source_v: &[DVec3],
    tgt: &VertexEmbeddings,
    cycle_tolerance: Option<f64>,
    device: &burn::prelude::Device,
) -> Vec<VertexMatch> {
    let pick = |e: &VertexEmbeddings| -> (Vec<u32>, Vec<f32>) {
        let ids: Vec<u32> = (0..e.seen.len() as u32)
            .filter(|&i| e.seen[i as usize])
            .collect();
        let mut d = Vec::with_capacity(ids.len() * e.dim);
        for &i in &ids {
            d.extend_from_slice(&e.data[i as usize * e.dim..(i as usize + 1) * e.dim]);
        }
        (ids, d)
    };
    let (sid, sd) = pick(src);
    let (tid, td) = pick(tgt);
    if sid.is_empty() || tid.is_empty() || src.dim != tgt.dim {
        return Vec::new();
    }
    let nn = nearest_neighbours_on(device, &sd, &td, src.dim, 2048);
    nn.forward
        .iter()
        .enumerate()
        .filter_map(|(a, &(b, sim))| {
            let b = b as usize;
            if b >= tid.len() {
                return None;
            }
            if let Some(tol) = cycle_tolerance {
                let back = nn.backward[b].0 as usize;
                let (v, w) = (sid[a] as usize, sid.get(back).copied()? as usize);
                if (source_v[v] - source_v[w]).length() > tol {
                    return None;
                }
            }
            Some(VertexMatch {
                source: sid[a],
                target: tid[b],
                similarity: sim,
            })
        })
        .collect()
}

/// The 3D-correspondence loss `L_corr` (module docs) over fixed matches.
pub struct Corr3dLoss {
    idx: Tensor<1, Int>,
    /// `[M, 3]` target positions (unit frame).
    goal: Tensor<2>,
    /// `[M]` weights summing to 1.
    weight: Tensor<1>,
    eps: f64,
    name: &'static str,
}

impl Corr3dLoss {
    /// `matches` index the registration's (cleaned) source vertices and `target_v`.
    pub fn new(
        matches: &[VertexMatch],
        target_v: &[DVec3],
        eps: f64,
        device: &burn::prelude::Device,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            !matches.is_empty(),
            "3D correspondence guidance found no vertex matches (nothing of the meshes is \
             visible in the views?)"
        );
        let m = matches.len();
        let idx: Vec<i64> = matches.iter().map(|c| c.source as i64).collect();
        let goal: Vec<f32> = matches
            .iter()
            .flat_map(|c| {
                let p = target_v[c.target as usize];
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect();
        let w: Vec<f64> = matches
            .iter()
            .map(|c| c.similarity.max(0.0) as f64)
            .collect();
        let total: f64 = w.iter().sum();
        let w: Vec<f32> = if total > 0.0 {
            w.iter().map(|x| (x / total) as f32).collect()
        } else {
            vec![1.0 / m as f32; m]
        };
        Ok(Self {
            idx: Tensor::<1, Int>::from_data(TensorData::new(idx, [m]), device),
            goal: Tensor::<2>::from_data(TensorData::new(goal, [m, 3]), device),
            weight: Tensor::<1>::from_data(TensorData::new(w, [m]), device),
            eps,
            name: "corr3d",
        })
    }

    /// The same term reported under another name (e.g. the layout prior's pull).
    pub fn named(self, name: &'static str) -> Self {
        Self { name, ..self }
    }
}

impl Loss for Corr3dLoss {
    fn name(&self) -> &str {
        self.name
    }

    fn loss(&self, phi: &Tensor<2>, _iter: usize) -> Tensor<1> {
        let diff = phi.clone().select(0, self.idx.clone()) - self.goal.clone();
        weighted_rho(diff, &self.weight, self.eps)
    }
}

/// `sum_m w_m rho(|diff_m|)`, `rho(d) = sqrt(d^2 + eps^2) - eps`, of `[M, 3]` differences
/// and `[M]` weights: the robust point-to-goal distance of the 3D terms.
pub(crate) fn weighted_rho(diff: Tensor<2>, weight: &Tensor<1>, eps: f64) -> Tensor<1> {
    let m = weight.dims()[0];
    let d2 = diff.powi_scalar(2).sum_dim(1).reshape([m]);
    let rho = d2.add_scalar(eps * eps).sqrt().sub_scalar(eps);
    (rho * weight.clone()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::prelude::Device;

    fn grid_of(dim: usize, cells: &[Vec<f32>], w: usize, h: usize) -> EmbeddingMap {
        EmbeddingMap {
            width: w,
            height: h,
            dim,
            data: cells.concat(),
            mask: vec![true; w * h],
        }
    }

    #[test]
    fn back_projection_averages_with_barycentrics() {
        // One triangle, a 2x1 raster: pixel 0 sees bary (1,0,0) with embedding e0 = (1,0),
        // pixel 1 sees (0.5,0.5,0) with e1 = (0,1). Vertex 0: 1*e0 + 0.5*e1 -> normalised
        // (2,1)/sqrt5; vertex 1: 0.5*e1 -> (0,1); vertex 2 unseen.
        let f = [[0u32, 1, 2]];
        let r = Raster {
            width: 2,
            height: 1,
            face: vec![0, 0],
            bary: vec![[1.0, 0.0, 0.0], [0.5, 0.5, 0.0]],
            depth: vec![1.0, 1.0],
            front: vec![true, true],
        };
        let g = grid_of(2, &[vec![1.0, 0.0], vec![0.0, 1.0]], 2, 1);
        let e = back_project(3, &f, &[r], &[g]).unwrap();
        assert_eq!(e.seen, vec![true, true, false]);
        let s5 = 5f32.sqrt();
        assert!((e.data[0] - 2.0 / s5).abs() < 1e-6 && (e.data[1] - 1.0 / s5).abs() < 1e-6);
        assert!(e.data[2].abs() < 1e-6 && (e.data[3] - 1.0).abs() < 1e-6);
        assert_eq!(&e.data[4..6], &[0.0, 0.0]);
    }

    #[test]
    fn matches_follow_embeddings_and_cycle_check_drops_many_to_one() {
        let emb = |rows: &[[f32; 2]]| VertexEmbeddings {
            dim: 2,
            data: rows.iter().flatten().copied().collect(),
            seen: vec![true; rows.len()],
        };
        let a = std::f32::consts::FRAC_1_SQRT_2;
        // Source 0 ~ target 1, source 1 ~ target 0; source 2 also nearest to target 0.
        let src = emb(&[[1.0, 0.0], [0.0, 1.0], [a, a + 0.01]]);
        let tgt = emb(&[[0.0, 1.0], [1.0, 0.0]]);
        let sv = [DVec3::ZERO, DVec3::X, DVec3::new(5.0, 0.0, 0.0)];
        let dev = Device::flex();
        let all = match_vertices(&src, &sv, &tgt, None, &dev);
        let pairs: Vec<(u32, u32)> = all.iter().map(|m| (m.source, m.target)).collect();
        assert_eq!(pairs, vec![(0, 1), (1, 0), (2, 0)]);
        let kept = match_vertices(&src, &sv, &tgt, Some(0.5), &dev);
        let pairs: Vec<(u32, u32)> = kept.iter().map(|m| (m.source, m.target)).collect();
        assert_eq!(pairs, vec![(0, 1), (1, 0)]);
    }

    #[test]
    fn corr3d_loss_value_and_gradient() {
        let dev = Device::flex().autodiff();
        let target_v = [DVec3::new(1.0, 0.0, 0.0), DVec3::new(0.0, 2.0, 0.0)];
        let matches = [
            VertexMatch {
                source: 0,
                target: 1,
                similarity: 1.0,
            },
            VertexMatch {
                source: 1,
                target: 0,
                similarity: 3.0,
            },
        ];
        let loss = Corr3dLoss::new(&matches, &target_v, 0.0, &dev).unwrap();
        let phi = Tensor::<2>::from_data(
            TensorData::new(vec![0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0], [2, 3]),
            &dev,
        )
        .require_grad();
        // Vertex 0 is 2 from (0,2,0), weight 1/4; vertex 1 sits on its goal.
        let l = loss.loss(&phi, 0);
        assert!((l.clone().into_scalar::<f64>() - 0.5).abs() < 1e-6);
        let g = l.backward();
        let grad: Vec<f32> = phi.grad(&g).unwrap().to_data().iter::<f32>().collect();
        // d/dphi_0 of 0.25 * |phi_0 - (0,2,0)| = 0.25 * (0,-1,0).
        assert!(
            (grad[1] + 0.25).abs() < 1e-5 && grad[0].abs() < 1e-6,
            "{grad:?}"
        );
    }

    #[test]
    fn no_matches_is_an_error() {
        let e = Corr3dLoss::new(&[], &[], 0.0, &Device::flex())
            .err()
            .unwrap();
        assert!(e.to_string().contains("no vertex matches"), "{e}");
    }
}
