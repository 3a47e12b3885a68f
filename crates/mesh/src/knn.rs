//! Exact k-nearest-neighbour queries over 3D points (kiddo immutable kd-tree,
//! squared Euclidean metric).

use std::num::NonZeroUsize;

use glam::DVec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use crate::error::{MeshError, MeshErrorKind, Result};

/// A static kd-tree over a point set; results are `(index into the points, squared
/// distance)`.
pub struct PointKnn {
    tree: ImmutableKdTree<f64, 3>,
    n: usize,
}

impl PointKnn {
    /// Builds the tree. Errors on an empty set, non-finite coordinates, or more than
    /// `u32::MAX` points.
    pub fn new(points: &[DVec3]) -> Result<Self> {
        if points.is_empty() {
            return Err(MeshError::new(MeshErrorKind::Invalid(
                "nearest-neighbour index over an empty point set".into(),
            )));
        }
        if let Some(i) = points.iter().position(|p| !p.is_finite()) {
            return Err(MeshError::new(MeshErrorKind::NonFinite(i)));
        }
        let pts: Vec<[f64; 3]> = points.iter().map(|p| p.to_array()).collect();
        let tree = ImmutableKdTree::new_from_slice(&pts).map_err(|e| {
            MeshError::new(MeshErrorKind::Invalid(format!("kd-tree construction: {e}")))
        })?;
        Ok(Self {
            tree,
            n: points.len(),
        })
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false (construction rejects empty sets).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Nearest point: `argmin_i |p_i - p|^2` and that squared distance.
    pub fn nearest(&self, p: DVec3) -> (usize, f64) {
        let q = p.to_array();
        let r = self
            .tree
            .query(&q)
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (r.item as usize, r.distance)
    }

    /// The `min(k, len)` nearest points, ordered by increasing squared distance.
    pub fn knn(&self, p: DVec3, k: usize) -> Vec<(usize, f64)> {
        let Some(k) = NonZeroUsize::new(k.min(self.n)) else {
            return Vec::new();
        };
        let q = p.to_array();
        self.tree
            .query(&q)
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|r| (r.item as usize, r.distance))
            .collect()
    }

    /// [`PointKnn::nearest`] for many queries, in parallel (rayon).
    pub fn nearest_many(&self, ps: &[DVec3]) -> Vec<(usize, f64)> {
        ps.par_iter().map(|&p| self.nearest(p)).collect()
    }

    /// [`PointKnn::knn`] for many queries, in parallel (rayon).
    pub fn knn_many(&self, ps: &[DVec3], k: usize) -> Vec<Vec<(usize, f64)>> {
        ps.par_iter().map(|&p| self.knn(p, k)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg_points(n: usize, seed: u64) -> Vec<DVec3> {
        let mut s = seed;
        let mut next = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| DVec3::new(next(), next(), next()) * 2.0 - 1.0)
            .collect()
    }

    fn brute(points: &[DVec3], p: DVec3) -> Vec<(usize, f64)> {
        let mut all: Vec<(usize, f64)> = points
            .iter()
            .enumerate()
            .map(|(i, q)| (i, (*q - p).length_squared()))
            .collect();
        all.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        all
    }

    #[test]
    fn nearest_and_knn_match_brute_force() {
        let pts = lcg_points(2000, 7);
        let knn = PointKnn::new(&pts).unwrap();
        assert_eq!(knn.len(), 2000);
        let queries = lcg_points(300, 99);
        let many = knn.nearest_many(&queries);
        for (q, m) in queries.iter().zip(&many) {
            let b = brute(&pts, *q);
            let (i, d) = knn.nearest(*q);
            assert!(
                (d - b[0].1).abs() < 1e-12,
                "nearest distance {d} vs {}",
                b[0].1
            );
            assert!((pts[i] - *q).length_squared() - d < 1e-12);
            assert_eq!(*m, (i, d));
            let k = knn.knn(*q, 8);
            assert_eq!(k.len(), 8);
            for (r, (_, bd)) in k.iter().zip(&b) {
                assert!((r.1 - bd).abs() < 1e-12);
                assert!(((pts[r.0] - *q).length_squared() - r.1).abs() < 1e-12);
            }
            assert!(k.windows(2).all(|w| w[0].1 <= w[1].1));
        }
    }

    #[test]
    fn exact_hits_and_clamped_k() {
        let pts = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
        let knn = PointKnn::new(&pts).unwrap();
        assert_eq!(knn.nearest(DVec3::X), (1, 0.0));
        let (i, d) = knn.nearest(DVec3::new(0.0, 2.0, 0.0));
        assert_eq!((i, d), (2, 1.0));
        assert_eq!(knn.knn(DVec3::ZERO, 10).len(), 3);
        assert!(knn.knn(DVec3::ZERO, 0).is_empty());
        assert_eq!(knn.knn_many(&[DVec3::ZERO], 2)[0][0], (0, 0.0));
    }

    #[test]
    fn rejects_bad_input() {
        assert!(PointKnn::new(&[]).is_err());
        let e = PointKnn::new(&[DVec3::ZERO, DVec3::new(f64::NAN, 0.0, 0.0)]).err();
        assert_eq!(e.map(|e| e.kind), Some(MeshErrorKind::NonFinite(1)));
    }
}
