//! Area-uniform random points on a triangle mesh, deterministic for a given seed.

use glam::DVec3;

use crate::ops;

/// The splitmix64 output function (Steele et al.): a bijective mix of the bits of `z`.
pub fn splitmix64_mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// splitmix64 (Steele et al.): a tiny, well-mixed PRNG, so the crate needs no `rand`.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        splitmix64_mix(self.0)
    }
    /// Uniform in `[0, 1)` from the top 53 bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// `n` points uniformly distributed by area: face `i` is drawn with probability
/// `A_i / sum A` (inverse CDF by binary search), then barycentrics
/// `[1 - √r1, √r1 (1 - r2), √r1 r2]` for uniform `r1, r2` (uniform on the triangle).
/// Returns `(face, bary)` pairs; empty when the mesh has no area. Deterministic in
/// `seed`. Precondition: indices of `f` are in range.
pub fn sample_surface(v: &[DVec3], f: &[[u32; 3]], n: usize, seed: u64) -> Vec<(u32, [f64; 3])> {
    let areas = ops::face_areas(v, f);
    let mut cdf = Vec::with_capacity(areas.len());
    let mut total = 0.0;
    for a in &areas {
        total += if a.is_finite() { *a } else { 0.0 };
        cdf.push(total);
    }
    if total <= 0.0 || !total.is_finite() {
        return Vec::new();
    }
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| {
            let x = rng.next_f64() * total;
            // First face whose cumulative area exceeds x (skips zero-area faces).
            let face = cdf.partition_point(|&c| c <= x).min(cdf.len() - 1);
            let s = rng.next_f64().sqrt();
            let r2 = rng.next_f64();
            (face as u32, [1.0 - s, s * (1.0 - r2), s * r2])
        })
        .collect()
}

/// Positions of surface samples: `p = b0 v_{f0} + b1 v_{f1} + b2 v_{f2}`.
pub fn eval_points(v: &[DVec3], f: &[[u32; 3]], samples: &[(u32, [f64; 3])]) -> Vec<DVec3> {
    samples
        .iter()
        .map(|&(fi, b)| {
            let t = f[fi as usize];
            v[t[0] as usize] * b[0] + v[t[1] as usize] * b[1] + v[t[2] as usize] * b[2]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_follow_area_ratio_one_to_three() {
        // Triangle 0: legs 1,1 (area 1/2); triangle 1: legs 3,1 (area 3/2), disjoint.
        let v = vec![
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
            DVec3::new(5.0, 0.0, 0.0),
            DVec3::new(8.0, 0.0, 0.0),
            DVec3::new(5.0, 1.0, 0.0),
        ];
        let f = vec![[0, 1, 2], [3, 4, 5]];
        let n = 40_000;
        let s = sample_surface(&v, &f, n, 1);
        assert_eq!(s.len(), n);
        let c0 = s.iter().filter(|x| x.0 == 0).count() as f64;
        // Binomial(n, 1/4): sd = sqrt(n * 3/16) ≈ 87; allow ~5 sd.
        assert!((c0 - n as f64 / 4.0).abs() < 450.0, "face 0 got {c0}");
        for (_, b) in &s {
            assert!(b.iter().all(|&x| (0.0..=1.0).contains(&x)));
            assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        // Points lie in their triangles: for face 0, x + y <= 1.
        let pts = eval_points(&v, &f, &s);
        for (p, (fi, _)) in pts.iter().zip(&s) {
            if *fi == 0 {
                assert!(p.x >= 0.0 && p.y >= 0.0 && p.x + p.y <= 1.0 + 1e-12);
            } else {
                assert!(p.x >= 5.0 - 1e-12 && p.y >= 0.0 && (p.x - 5.0) / 3.0 + p.y <= 1.0 + 1e-12);
            }
        }
    }

    #[test]
    fn uniform_within_a_triangle_and_deterministic() {
        // Unit right triangle: E[x] = E[y] = 1/3, and the fraction with x + y < 1/2 is 1/4.
        let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
        let f = vec![[0, 1, 2]];
        let s = sample_surface(&v, &f, 20_000, 42);
        let p = eval_points(&v, &f, &s);
        let mx = p.iter().map(|q| q.x).sum::<f64>() / p.len() as f64;
        let my = p.iter().map(|q| q.y).sum::<f64>() / p.len() as f64;
        assert!((mx - 1.0 / 3.0).abs() < 0.01 && (my - 1.0 / 3.0).abs() < 0.01);
        let inner = p.iter().filter(|q| q.x + q.y < 0.5).count() as f64 / p.len() as f64;
        assert!((inner - 0.25).abs() < 0.015, "inner fraction {inner}");
        assert_eq!(s, sample_surface(&v, &f, 20_000, 42));
        assert_ne!(s, sample_surface(&v, &f, 20_000, 43));
    }

    #[test]
    fn zero_area_faces_are_never_drawn() {
        let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::new(2.0, 0.0, 0.0)];
        // Face 0 is degenerate (collinear), face 1 is the real one.
        let f = vec![[0, 1, 3], [0, 1, 2]];
        let s = sample_surface(&v, &f, 1000, 3);
        assert!(s.iter().all(|x| x.0 == 1));
        assert!(sample_surface(&v, &[[0, 1, 3]], 10, 3).is_empty());
    }
}
