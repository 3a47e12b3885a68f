//! `gen-pairs --subdivide K` / `--faces N` on the real template (needs the assets, fetched once
//! by `ensure_assets`): counts, ground truth in range, exact subdivided ground truth without
//! remeshing, decimated ground truth close to the true points.

use std::collections::HashMap;

use glam::DVec3;
use stablescore_data_gen::pairs::{PairConfig, PairTier, generate_pair};
use stablescore_mesh::clean::topology_report;
use stablescore_mesh::ops::edges;

use crate::pairs::{model, read_pair, tier_config, written_pairs};

fn noniso(seed: u64) -> PairConfig {
    tier_config(seed, PairTier::Noniso)
}

fn key(p: DVec3) -> [u64; 3] {
    p.to_array().map(f64::to_bits)
}

#[test]
fn subdivided_noniso_pair_has_exact_bijective_gt() {
    let m = model();
    let base = generate_pair(m, &noniso(5), 0);
    let p = generate_pair(
        m,
        &PairConfig {
            subdivide: 1,
            ..noniso(5)
        },
        0,
    );
    let (nv, nf) = (base.source.v.len(), base.source.f.len());
    let e = edges(&base.source.f);
    assert_eq!(p.source.v.len(), nv + e.len());
    assert_eq!(p.source.f.len(), 4 * nf);
    assert_eq!(p.target.f.len(), 4 * base.target.f.len());
    assert_eq!(p.record.n_source_faces, 4 * nf);
    assert_eq!(p.record.n_target_vertices, p.target.v.len());
    // Every original vertex stays at its index; the pair is as before, refined.
    assert_eq!(&p.source.v[..nv], &base.source.v[..]);
    assert_eq!(&p.target.v[..nv], &base.target.v[..]);
    assert_eq!(p.record.source_shape, base.record.source_shape);
    // gt: a bijection, equal to the base gt on the original vertices, and each edge vertex
    // maps to the target vertex at the midpoint of its endpoints' targets (exact).
    assert_eq!(p.gt.len(), p.source.v.len());
    let mut seen = vec![false; p.target.v.len()];
    for &g in &p.gt {
        assert!(!std::mem::replace(&mut seen[g as usize], true), "{g} twice");
    }
    assert!(seen.iter().all(|&s| s));
    assert_eq!(&p.gt[..nv], &base.gt[..]);
    for (k, [a, b]) in e.iter().enumerate() {
        let (ta, tb) = (
            base.target.v[base.gt[*a as usize] as usize],
            base.target.v[base.gt[*b as usize] as usize],
        );
        assert_eq!(p.target.v[p.gt[nv + k] as usize], (ta + tb) * 0.5);
    }
    assert_eq!(p.record.gt_mean_offset, 0.0);
    // Still one closed surface, with subdivided UVs.
    let r = topology_report(&p.source);
    assert!(r.is_watertight() && r.is_manifold(), "{r:?}");
    assert_eq!(p.source.f_uv.as_ref().map(|f| f.len()), Some(4 * nf));
    assert_eq!(p.record.source_quality.degenerate_faces, 0);
}

#[test]
fn decimated_noniso_pair_has_close_gt() {
    let m = model();
    let n = 10_000;
    let base = generate_pair(m, &noniso(100), 1);
    let p = generate_pair(
        m,
        &PairConfig {
            faces: Some(n),
            ..noniso(100)
        },
        1,
    );
    for (what, f) in [("source", &p.source.f), ("target", &p.target.f)] {
        let rel = (f.len() as f64 - n as f64).abs() / n as f64;
        assert!(rel < 0.05, "{what}: {} faces for --faces {n}", f.len());
    }
    assert!(p.source.v.len() < 5_200 && p.source.v.len() > 4_800);
    assert_eq!(p.gt.len(), p.source.v.len());
    assert!(p.gt.iter().all(|&g| (g as usize) < p.target.v.len()));
    assert!(topology_report(&p.source).is_watertight());
    assert!(topology_report(&p.target).is_watertight());
    assert!(p.source.uv.is_none());
    // Decimated vertices are original ones: find each source vertex's template index, whose
    // true target point is the base target's vertex of that index.
    let index_of = |v: &[DVec3]| -> HashMap<[u64; 3], usize> {
        v.iter().enumerate().map(|(i, &p)| (key(p), i)).collect()
    };
    let (index, target_index) = (index_of(&base.source.v), index_of(&base.target.v));
    assert!(
        p.target
            .v
            .iter()
            .all(|v| target_index.contains_key(&key(*v)))
    );
    let mut dist = Vec::new();
    let mut globally_nearest = 0;
    for (s, &g) in p.source.v.iter().zip(&p.gt) {
        let i = index[&key(*s)];
        let truth = base.target.v[base.gt[i] as usize];
        let d = truth.distance(p.target.v[g as usize]);
        let best = p
            .target
            .v
            .iter()
            .map(|t| truth.distance(*t))
            .fold(f64::INFINITY, f64::min);
        assert!(d >= best);
        if d == best {
            globally_nearest += 1;
        }
        dist.push(d);
    }
    let mean = dist.iter().sum::<f64>() / dist.len() as f64;
    let max = dist.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "10k faces: mean gt offset {:.2} mm, max {:.1} mm, globally nearest {}/{}",
        mean * 1e3,
        max * 1e3,
        globally_nearest,
        dist.len()
    );
    assert!((mean - p.record.gt_mean_offset as f64).abs() < 1e-5);
    assert!(mean < 0.008, "mean offset {mean}");
    assert!(max < 0.05, "max offset {max}");
    assert!(globally_nearest as f64 > 0.95 * dist.len() as f64);
}

#[test]
fn remeshed_resampled_pairs_write_and_read_back() {
    let cfg = PairConfig {
        remesh: true,
        subdivide: 1,
        faces: Some(30_000),
        ..noniso(7)
    };
    let (dir, index, read) = written_pairs(1, &cfg);
    assert_eq!(read.config.subdivide, 1);
    assert_eq!(read.config.faces, Some(30_000));
    let rec = &index.pairs[0];
    let (src, tgt, _) = read_pair(dir.path(), rec);
    assert_eq!(tgt.f.len(), rec.n_target_faces);
    assert!(
        src.f.len() <= 30_000 && src.f.len() > 28_500,
        "{}",
        src.f.len()
    );
    // The remeshed target (~18k faces) subdivided to ~72k, then decimated too.
    assert!(
        tgt.f.len() <= 30_000 && tgt.f.len() > 28_500,
        "{}",
        tgt.f.len()
    );
    assert!(rec.gt_mean_offset > 0.0 && rec.gt_mean_offset < 0.008);
}
