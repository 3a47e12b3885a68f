//! The oracle diagnostic of the benchmarks: semantic flows computed from a pair's ground-truth
//! map instead of the 2D model.
//!
//! The registration's error has two sources, the 2D matches (the model confuses left and
//! right, or matches a raised knee to the other leg) and the registration (the deformation
//! cannot follow the matches: local minima under large articulation, the geometric terms
//! pulling elsewhere). Registering with *perfect* matches measures the registration's ceiling;
//! the gap between the oracle and the model's run is the 2D model's share.
//!
//! For view `k` and a source pixel `p` whose centre sees the source surface point
//! `x = sum_i b_i v_i` (face corners `v_i`, barycentrics `b_i` from the raster), the true
//! target point is `y = sum_i b_i g(v_i)` with `g` the ground-truth map of the vertices. `y` is
//! projected with the same camera, `q = P_k(y)`, and the flow is `q - (p + 1/2)` (pixel
//! centres, as [`stablescore_infer::flow`] writes them). The pixel is valid only where `y` is
//! visible in the target's render of view `k` (the target raster at `q` sees a point within
//! `depth_tolerance` of `y`'s depth): a 2D model cannot match an occluded point either.

use std::fmt;

use glam::DVec3;
use stablescore_infer::flow::SemanticFlow;
use stablescore_mesh::Mesh;
use stablescore_mesh::knn::PointKnn;
use stablescore_register::frame::Similarity;
use stablescore_render::{BACKGROUND, Camera, Raster};

/// A ground-truth map of the source onto the target, by source position (so that it serves
/// the decimated proxy of the coarse-to-fine schedule too: its vertices are input vertices).
pub struct OracleMap {
    /// The input source vertices that have a truth, and their index.
    points: Vec<DVec3>,
    source: PointKnn,
    /// Per input source vertex its true point on the target (input frame of the target).
    truth: Vec<DVec3>,
    /// Occlusion test: the target's render must see the true point within this view-space
    /// depth (unit frame of the target, whose area is 1).
    pub depth_tolerance: f64,
}

impl fmt::Debug for OracleMap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OracleMap")
            .field("vertices", &self.truth.len())
            .field("depth_tolerance", &self.depth_tolerance)
            .finish()
    }
}

impl OracleMap {
    /// From per source vertex the index of its true target vertex (a gen-pairs `gt.txt`).
    pub fn from_vertex_map(source: &Mesh, target: &Mesh, gt: &[u32]) -> anyhow::Result<Self> {
        anyhow::ensure!(
            gt.len() == source.v.len(),
            "ground truth has {} entries but the source has {} vertices",
            gt.len(),
            source.v.len()
        );
        let truth = gt
            .iter()
            .enumerate()
            .map(|(i, &j)| {
                target.v.get(j as usize).copied().ok_or_else(|| {
                    anyhow::anyhow!(
                        "ground truth of source vertex {i} is target vertex {j}, but the target has {} vertices",
                        target.v.len()
                    )
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(Self {
            source: PointKnn::new(&source.v)?,
            points: source.v.clone(),
            truth,
            depth_tolerance: 0.02,
        })
    }

    /// The same map after the source was moved by `source_map` and the target by `target_map`
    /// (the pipeline's frame and orientation stages turn the meshes it works on).
    pub fn mapped(
        &self,
        source_map: impl Fn(DVec3) -> DVec3,
        target_map: impl Fn(DVec3) -> DVec3,
    ) -> anyhow::Result<Self> {
        let points: Vec<DVec3> = self.points.iter().map(|&p| source_map(p)).collect();
        Ok(Self {
            source: PointKnn::new(&points)?,
            points,
            truth: self.truth.iter().map(|&q| target_map(q)).collect(),
            depth_tolerance: self.depth_tolerance,
        })
    }

    /// From sparse pairs of (source vertex, target vertex), as a real-scan set's `.vts` files
    /// give: a source point takes the truth of the nearest source vertex that has a pair (the
    /// first pair of a vertex listed twice). Dense enough where the pairs cover most vertices
    /// (SCAPE: 12,500 template points on 6.6k-vertex scans).
    pub fn from_vertex_pairs(
        source: &Mesh,
        target: &Mesh,
        pairs: &[(u32, u32)],
    ) -> anyhow::Result<Self> {
        let mut seen = vec![false; source.v.len()];
        let (mut points, mut truth) = (Vec::new(), Vec::new());
        for (k, &(i, j)) in pairs.iter().enumerate() {
            let (Some(p), Some(q)) = (source.v.get(i as usize), target.v.get(j as usize)) else {
                anyhow::bail!(
                    "ground-truth pair {k} ({i}, {j}) is out of range ({} source, {} target vertices)",
                    source.v.len(),
                    target.v.len()
                );
            };
            if !std::mem::replace(&mut seen[i as usize], true) {
                points.push(*p);
                truth.push(*q);
            }
        }
        anyhow::ensure!(!points.is_empty(), "the ground truth has no pairs");
        Ok(Self {
            source: PointKnn::new(&points)?,
            points,
            truth,
            depth_tolerance: 0.02,
        })
    }

    /// The true target points (target unit frame `tf`) of the vertices `v` of a registration's
    /// source (unit frame `sf`): each vertex is looked up by position among the input source's
    /// vertices.
    pub fn truth_of(&self, v: &[DVec3], sf: &Similarity, tf: &Similarity) -> Vec<DVec3> {
        v.iter()
            .map(|&p| {
                let (i, _) = self.source.nearest(sf.from_unit(p));
                tf.to_unit(self.truth[i])
            })
            .collect()
    }

    /// The oracle flow of every view: `source_rasters` render the faces `f` of a source whose
    /// vertices have the true target points `truth` (see [`truth_of`](Self::truth_of)),
    /// `target_rasters` the target, both under `cameras`.
    pub fn flows(
        &self,
        f: &[[u32; 3]],
        truth: &[DVec3],
        cameras: &[Camera],
        source_rasters: &[Raster],
        target_rasters: &[Raster],
    ) -> Vec<SemanticFlow> {
        cameras
            .iter()
            .zip(source_rasters.iter().zip(target_rasters))
            .map(|(cam, (sr, tr))| self.view_flow(f, truth, cam, sr, tr))
            .collect()
    }

    fn view_flow(
        &self,
        f: &[[u32; 3]],
        truth: &[DVec3],
        cam: &Camera,
        sr: &Raster,
        tr: &Raster,
    ) -> SemanticFlow {
        let (w, h) = (sr.width as usize, sr.height as usize);
        let mut out = SemanticFlow {
            width: w,
            height: h,
            flow: vec![[0.0; 2]; w * h],
            confidence: vec![0.0; w * h],
            valid: vec![false; w * h],
        };
        for p in 0..w * h {
            let face = sr.face[p];
            if face == BACKGROUND {
                continue;
            }
            let Some(corners) = f.get(face as usize) else {
                continue;
            };
            let b = sr.bary[p];
            let y: DVec3 = (0..3)
                .map(|c| f64::from(b[c]) * truth[corners[c] as usize])
                .sum();
            let q = cam.project(y);
            if !q.x.is_finite() || !q.y.is_finite() || !cam.contains(q.x, q.y) {
                continue;
            }
            let (qx, qy) = (q.x.floor() as usize, q.y.floor() as usize);
            let t = qy * tr.width as usize + qx;
            if t >= tr.face.len() || tr.face[t] == BACKGROUND {
                continue;
            }
            if (f64::from(tr.depth[t]) - q.depth).abs() > self.depth_tolerance {
                continue;
            }
            let (sx, sy) = ((p % w) as f64 + 0.5, (p / w) as f64 + 0.5);
            out.flow[p] = [(q.x - sx) as f32, (q.y - sy) as f32];
            out.confidence[p] = 1.0;
            out.valid[p] = true;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablescore_mesh::ops::primitives::grid;
    use stablescore_render::{RigConfig, ViewRig, rasterize};

    /// The oracle of `tgt` as a vertex-for-vertex image of `src` (unit frames) in the front
    /// view of `size` pixels: the true points, the cameras, the source rasters and the flows.
    fn identity_oracle_flows(
        src: &Mesh,
        tgt: &Mesh,
        size: u32,
    ) -> (Vec<DVec3>, Vec<Camera>, Vec<Raster>, Vec<SemanticFlow>) {
        let gt: Vec<u32> = (0..src.v.len() as u32).collect();
        let oracle = OracleMap::from_vertex_map(src, tgt, &gt).expect("oracle");
        let unit = Similarity {
            center: [0.0; 3],
            scale: 1.0,
        };
        let truth = oracle.truth_of(&src.v, &unit, &unit);
        let cams = front_camera(&[src, tgt], size);
        let sr: Vec<Raster> = cams.iter().map(|c| rasterize(&src.v, &src.f, c)).collect();
        let tr: Vec<Raster> = cams.iter().map(|c| rasterize(&tgt.v, &tgt.f, c)).collect();
        let flows = oracle.flows(&src.f, &truth, &cams, &sr, &tr);
        (truth, cams, sr, flows)
    }

    /// The rig's front view (azimuth 0, elevation 0) framing `meshes`.
    fn front_camera(meshes: &[&Mesh], size: u32) -> Vec<Camera> {
        let cfg = RigConfig {
            width: size,
            height: size,
            ..Default::default()
        };
        ViewRig::for_meshes(meshes, &[(0.0, 0.0)], &cfg)
            .expect("rig")
            .cameras
    }

    /// Sparse pairs: a vertex without a pair takes the truth of the nearest paired one; bad
    /// indices are errors naming the pair.
    #[test]
    fn sparse_pairs_give_the_nearest_paired_truth() {
        let (v, f) = grid(5, 5, 0.25, 0.25);
        let src = Mesh::new(v.clone(), f.clone());
        let tgt = Mesh::new(v.iter().map(|p| *p + DVec3::Z).collect(), f.clone());
        // Every other vertex has a pair (its own copy on the target); vertex 0 twice.
        let pairs: Vec<(u32, u32)> = (0..v.len() as u32)
            .step_by(2)
            .map(|i| (i, i))
            .chain([(0, 3)])
            .collect();
        let o = OracleMap::from_vertex_pairs(&src, &tgt, &pairs).expect("oracle");
        let id = Similarity {
            center: [0.0; 3],
            scale: 1.0,
        };
        let truth = o.truth_of(&v, &id, &id);
        for (i, t) in truth.iter().enumerate() {
            // Paired vertices map exactly; the others at most one grid step off.
            let err = (*t - (v[i] + DVec3::Z)).length();
            if i % 2 == 0 {
                assert!(err < 1e-12, "vertex {i}: {err}");
            } else {
                assert!(err <= 0.25 + 1e-12, "vertex {i}: {err}");
            }
        }
        let e = OracleMap::from_vertex_pairs(&src, &tgt, &[(0, 0), (1, 99)]).unwrap_err();
        assert!(e.to_string().contains("pair 1 (1, 99)"), "{e}");
        assert!(OracleMap::from_vertex_pairs(&src, &tgt, &[]).is_err());
    }

    /// Target = source shifted right by `d`: every visible pixel's oracle flow is the
    /// projection of that shift, which for an orthographic-free (perspective) camera looking
    /// straight at the plane is `s * d / depth` pixels along +x.
    #[test]
    fn oracle_flow_of_a_translated_plane_is_the_projected_shift() {
        let (v, f) = grid(9, 9, 0.125, 0.125);
        let src = Mesh::new(v.clone(), f.clone());
        let d = 0.05;
        let tgt = Mesh::new(
            v.iter().map(|p| *p + DVec3::new(d, 0.0, 0.0)).collect(),
            f.clone(),
        );
        let (truth, cams, sr, flows) = identity_oracle_flows(&src, &tgt, 64);
        assert_eq!(truth, tgt.v);
        let fl = &flows[0];
        let cam = &cams[0];
        let mut n = 0;
        for p in 0..fl.valid.len() {
            if !fl.valid[p] {
                continue;
            }
            n += 1;
            let (sx, sy) = ((p % fl.width) as f64 + 0.5, (p / fl.width) as f64 + 0.5);
            // Hand computation: the point seen at the pixel centre, shifted by d, projected.
            let (o, dir) = cam.ray(sx, sy);
            let hit = sr[0].depth[p] as f64;
            let fwd = cam.forward();
            let x = o + dir * (hit / dir.dot(fwd));
            let q = cam.project(x + DVec3::new(d, 0.0, 0.0));
            assert!(
                (fl.flow[p][0] as f64 - (q.x - sx)).abs() < 0.05,
                "pixel {p}: {:?} vs {}",
                fl.flow[p],
                q.x - sx
            );
            assert!((fl.flow[p][1] as f64 - (q.y - sy)).abs() < 0.05);
            assert!(fl.flow[p][0] > 0.5, "a shift to +x moves pixels right");
        }
        assert!(n > 100, "only {n} valid pixels");
        // Nothing occludes the shifted plane: every covered source pixel has its match.
        let covered = sr[0].face.iter().filter(|&&x| x != BACKGROUND).count();
        assert_eq!(n, covered);
    }

    /// A point hidden behind another part of the target is not a valid oracle match.
    #[test]
    fn occluded_truth_is_not_valid() {
        let (v, f) = grid(6, 6, 0.2, 0.2);
        let src = Mesh::new(v.clone(), f.clone());
        // The target: the same plane pushed back, with an occluder (a copy) in front of it.
        let back: Vec<DVec3> = v.iter().map(|p| *p - DVec3::new(0.0, 0.0, 0.5)).collect();
        let mut tv = back.clone();
        tv.extend(v.iter().map(|p| *p + DVec3::new(0.0, 0.0, 0.3)));
        let n = v.len() as u32;
        let mut tf = f.clone();
        tf.extend(f.iter().map(|t| t.map(|i| i + n)));
        let tgt = Mesh::new(tv, tf);
        let (_, _, _, flows) = identity_oracle_flows(&src, &tgt, 48);
        assert_eq!(flows[0].n_valid(), 0);
    }

    #[test]
    fn ground_truth_out_of_range_is_an_error() {
        let (v, f) = grid(3, 3, 1.0, 1.0);
        let m = Mesh::new(v, f);
        let gt = vec![u32::MAX; m.v.len()];
        let e = OracleMap::from_vertex_map(&m, &m, &gt).expect_err("must fail");
        assert!(e.to_string().contains("target vertex"), "{e}");
        let e = OracleMap::from_vertex_map(&m, &m, &[0]).expect_err("must fail");
        assert!(e.to_string().contains("entries"), "{e}");
    }
}
