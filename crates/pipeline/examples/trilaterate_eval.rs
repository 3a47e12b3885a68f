//! Diagnostic: how well geodesic trilateration ([`stablescore_pipeline::layout_prior`])
//! places a pair's source vertices on the target from anchors mapped by the ground truth.
//!
//! `cargo run --release -p stablescore-pipeline --example trilaterate_eval -- PAIR_DIR [ANCHORS] [NEAR]`

use std::path::PathBuf;

use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::EdgeGraph;
use stablescore_pipeline::GeodesicFilterConfig;
use stablescore_pipeline::geodesic_filter::AnchorDistances;
use stablescore_pipeline::layout_prior::trilaterate;
use stablescore_register::correspond::read_ground_truth;
use stablescore_register::frame::Similarity;

fn unit(m: &Mesh) -> Mesh {
    let s = Similarity::unit_frame(&m.v, &m.f);
    Mesh::new(m.v.iter().map(|p| s.to_unit(*p)).collect(), m.f.clone())
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        a.len() >= 2,
        "usage: trilaterate_eval PAIR_DIR [ANCHORS] [NEAR]"
    );
    let dir = PathBuf::from(&a[1]);
    let k: usize = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(120);
    let near: usize = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(24);
    let src = unit(&stablescore_mesh::io::load(&dir.join("source.obj"))?);
    let tgt = unit(&stablescore_mesh::io::load(&dir.join("target.obj"))?);
    let gt = read_ground_truth(&dir.join("gt.txt"), tgt.v.len())?;
    let (gs, gtg) = (
        EdgeGraph::new(&src.v, &src.f)?,
        EdgeGraph::new(&tgt.v, &tgt.f)?,
    );
    let anchors = gs.farthest_point_sampling(k, 0);
    let ad = AnchorDistances {
        ds: anchors.iter().map(|&s| gs.dijkstra(s)).collect(),
        dt: anchors
            .iter()
            .map(|&s| gtg.dijkstra(gt[s] as usize))
            .collect(),
        pairs: anchors.iter().map(|&s| (s as u32, gt[s])).collect(),
    };
    let t = std::time::Instant::now();
    let pl = trilaterate(&ad, &GeodesicFilterConfig::default(), near, 20_000);
    let secs = t.elapsed().as_secs_f64();
    let d: Vec<f64> = pl
        .iter()
        .map(|p| tgt.v[p.target as usize].distance(tgt.v[gt[p.source as usize] as usize]))
        .collect();
    let n = d.len() as f64;
    println!(
        "{}: {} anchors, near {near}: mean {:.4}, wrong (>0.15) {:.1}%, residual mean {:.3}, {secs:.2} s",
        dir.display(),
        k,
        d.iter().sum::<f64>() / n,
        100.0 * d.iter().filter(|&&x| x > 0.15).count() as f64 / n,
        pl.iter().map(|p| p.residual).sum::<f64>() / n
    );
    Ok(())
}
