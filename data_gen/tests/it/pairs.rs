//! Pair generation on the real template (needs the assets, fetched once by `ensure_assets`).

use std::path::Path;
use std::sync::OnceLock;

use stablescore_data_gen::pairs::{
    PairConfig, PairRecord, PairTier, PairsIndex, generate_pair, parse_gt, write_pairs,
};
use stablescore_data_gen::{TemplateModel, ensure_assets};
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::topology_report;

pub fn model() -> &'static TemplateModel {
    static M: OnceLock<TemplateModel> = OnceLock::new();
    M.get_or_init(|| TemplateModel::load_from(&ensure_assets().expect("assets")).expect("template"))
}

/// Pairs of `tier` from `seed`, every other setting the default.
pub fn tier_config(seed: u64, tier: PairTier) -> PairConfig {
    PairConfig {
        seed,
        tier,
        ..Default::default()
    }
}

/// Non-isometric pairs from `seed` with remeshed targets.
fn remeshed_noniso(seed: u64) -> PairConfig {
    PairConfig {
        remesh: true,
        ..tier_config(seed, PairTier::Noniso)
    }
}

/// Dominant default-rig bone of each template vertex, as a body-part label.
fn part_names(m: &TemplateModel) -> Vec<String> {
    m.rig
        .weights
        .dominant_bone()
        .iter()
        .map(|&b| m.rig.bones[b as usize].clone())
        .collect()
}

#[test]
fn iso_pairs_share_shape_and_topology() {
    let m = model();
    let cfg = tier_config(3, PairTier::Iso);
    let p = generate_pair(m, &cfg, 0);
    assert_eq!(p.record.source_shape, p.record.target_shape);
    assert_ne!(p.record.source_pose, p.record.target_pose);
    assert_eq!(p.source.f, p.target.f);
    assert_eq!(p.gt, (0..m.n_vertices() as u32).collect::<Vec<_>>());
    // Near-isometric: edge lengths change little (skinning stretches a bit at the joints).
    let ratio: Vec<f64> = p
        .source
        .f
        .iter()
        .map(|t| {
            let (a, b) = (t[0] as usize, t[1] as usize);
            p.target.v[a].distance(p.target.v[b]) / p.source.v[a].distance(p.source.v[b])
        })
        .collect();
    let mut sorted = ratio.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!((median - 1.0).abs() < 0.02, "median edge ratio {median}");
    // Determinism: the same index gives the same pair.
    let q = generate_pair(m, &cfg, 0);
    assert_eq!(p.target.v, q.target.v);
    assert!(
        p.record.source_quality.non_finite_vertices == 0
            && p.record.target_quality.degenerate_faces == 0
    );
}

#[test]
fn noniso_remeshed_pairs_have_local_ground_truth() {
    let m = model();
    let cfg = remeshed_noniso(5);
    let parts = part_names(m);
    for i in 0..3 {
        let p = generate_pair(m, &cfg, i);
        assert_ne!(p.record.source_shape, p.record.target_shape);
        assert_ne!(p.target.v.len(), p.source.v.len());
        assert_eq!(p.gt.len(), p.source.v.len());
        let rep = topology_report(&p.target);
        assert!(
            rep.is_watertight() && rep.is_manifold() && rep.n_components == 1,
            "{rep:?}"
        );
        assert_eq!(rep.inconsistent_edges, 0);
        assert_eq!(p.record.target_quality.degenerate_faces, 0);
        // Each gt vertex lies within about an edge of the true point on the target.
        assert!(
            p.record.gt_mean_offset < 0.01,
            "mean gt offset {}",
            p.record.gt_mean_offset
        );
        // Ground truth keeps body parts: the template vertex nearest to each gt vertex (on
        // the target instance) has the same dominant bone as the source vertex.
        let tv = &p.target_instance.posed;
        let knn = stablescore_mesh::knn::PointKnn::new(
            &tv.iter().map(|x| x.as_dvec3()).collect::<Vec<_>>(),
        )
        .unwrap();
        let mut same = 0;
        for (v, &g) in p.gt.iter().enumerate() {
            let q = p.target.v[g as usize];
            let d = q.as_vec3().distance(tv[v]);
            assert!(d < 0.05, "vertex {v}: gt vertex {d} m from the true point");
            let (near, _) = knn.nearest(q);
            if parts[near] == parts[v] {
                same += 1;
            }
        }
        let frac = same as f64 / parts.len() as f64;
        assert!(frac > 0.95, "same body part for {frac:.3} of the vertices");
    }
}

#[test]
fn written_pairs_parse_back() {
    let m = model();
    let cfg = remeshed_noniso(1);
    let (dir, index, back) = written_pairs(2, &cfg);
    assert_eq!(index.pairs.len(), 2);
    assert_eq!(back.pairs, index.pairs);
    for rec in &index.pairs {
        let (_, tgt, gt) = read_pair(dir.path(), rec);
        assert_eq!(tgt.v.len(), rec.n_target_vertices);
        // Regenerating pair i alone gives the same files (pairs are independent of n).
        let again = generate_pair(m, &cfg, rec.index);
        assert_eq!(again.gt, gt);
        for (a, b) in again.target.v.iter().zip(&tgt.v) {
            assert!((*a - *b).length() < 1e-5);
        }
    }
}

/// `n` pairs of `cfg` written into a fresh folder: the folder, the index `write_pairs`
/// returned and the one read back from its `pairs.json`.
pub fn written_pairs(n: usize, cfg: &PairConfig) -> (tempfile::TempDir, PairsIndex, PairsIndex) {
    let dir = tempfile::tempdir().unwrap();
    let index = write_pairs(model(), dir.path(), n, cfg, |_, _| Ok(())).unwrap();
    let json = std::fs::read_to_string(dir.path().join("pairs.json")).unwrap();
    let back: PairsIndex = serde_json::from_str(&json).unwrap();
    (dir, index, back)
}

/// The source, target and ground truth written for `rec` under `dir`, checked against the
/// record's source size (one ground-truth line per source vertex).
pub fn read_pair(dir: &Path, rec: &PairRecord) -> (Mesh, Mesh, Vec<u32>) {
    let pd = dir.join(&rec.name);
    let src = stablescore_mesh::io::load(&pd.join("source.obj")).unwrap();
    let tgt = stablescore_mesh::io::load(&pd.join("target.obj")).unwrap();
    assert_eq!(src.v.len(), rec.n_source_vertices);
    let gt = parse_gt(
        &std::fs::read_to_string(pd.join("gt.txt")).unwrap(),
        tgt.v.len(),
    )
    .unwrap();
    assert_eq!(gt.len(), src.v.len());
    (src, tgt, gt)
}
