//! Diagnostic: how well geodesic trilateration ([`stablescore_pipeline::layout_prior`])
//! places a pair's source vertices on the target from anchors mapped by the ground truth.
//!
//! `diagnose trilaterate PAIR_DIR [ANCHORS] [NEAR]`

use std::path::Path;

use stablescore_mesh::geodesic::EdgeGraph;
use stablescore_pipeline::GeodesicFilterConfig;
use stablescore_pipeline::geodesic_filter::AnchorDistances;
use stablescore_pipeline::layout_prior::trilaterate;

use crate::pair::{TruthPair, unit};

pub fn run(a: &[String]) -> anyhow::Result<()> {
    anyhow::ensure!(
        !a.is_empty(),
        "usage: trilaterate PAIR_DIR [ANCHORS] [NEAR]"
    );
    let dir = Path::new(&a[0]);
    let k: usize = a.get(1).map(|s| s.parse()).transpose()?.unwrap_or(120);
    let near: usize = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(24);
    let pair = TruthPair::gen_pairs(dir)?;
    let gt = pair.dense()?;
    let (src, tgt) = (unit(&pair.source), unit(&pair.target));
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
