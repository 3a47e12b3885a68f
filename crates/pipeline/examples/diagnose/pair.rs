//! What every diagnostic reads: a pair with its ground truth, a registration of it, and the
//! score of a map.

use std::path::{Path, PathBuf};

use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::SurfacePoint;
use stablescore_register::correspond::{project_onto, read_ground_truth, read_vts};
use stablescore_register::eval::{EvalSummary, geodesic_errors, summarize};
use stablescore_register::frame::Similarity;

/// A pair with a ground truth: (source vertex, target vertex) pairs, dense (gen-pairs
/// `gt.txt`, one per source vertex) or sparse (two `.vts` files of a scan set).
pub struct TruthPair {
    pub name: String,
    pub source: Mesh,
    pub target: Mesh,
    pub truth: Vec<(u32, u32)>,
}

impl TruthPair {
    /// A gen-pairs pair folder: `source.obj`, `target.obj`, `gt.txt`.
    pub fn gen_pairs(dir: &Path) -> anyhow::Result<Self> {
        let source = stablescore_mesh::io::load(&dir.join("source.obj"))?;
        let target = stablescore_mesh::io::load(&dir.join("target.obj"))?;
        let truth = dense_truth(&dir.join("gt.txt"), &target)?;
        Ok(Self {
            name: dir
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned(),
            source,
            target,
            truth,
        })
    }

    /// Two meshes and a truth given as `gt.txt` or `A.vts,B.vts`.
    pub fn files(source: &Path, target: &Path, truth: &str) -> anyhow::Result<Self> {
        let source_mesh = stablescore_mesh::io::load(source)?;
        let target_mesh = stablescore_mesh::io::load(target)?;
        let truth = match truth.split_once(',') {
            Some((a, b)) => read_vts(Path::new(a), source_mesh.v.len())?
                .into_iter()
                .zip(read_vts(Path::new(b), target_mesh.v.len())?)
                .collect(),
            None => dense_truth(Path::new(truth), &target_mesh)?,
        };
        Ok(Self {
            name: format!("{}-{}", stem(source), stem(target)),
            source: source_mesh,
            target: target_mesh,
            truth,
        })
    }

    /// The target vertex of every source vertex (a dense truth only).
    pub fn dense(&self) -> anyhow::Result<Vec<u32>> {
        anyhow::ensure!(
            self.truth.len() == self.source.v.len()
                && self
                    .truth
                    .iter()
                    .enumerate()
                    .all(|(i, p)| p.0 as usize == i),
            "{}: this diagnostic needs a dense ground truth (gt.txt)",
            self.name
        );
        Ok(self.truth.iter().map(|p| p.1).collect())
    }

    /// The geodesic error of a map given as one target surface point per source vertex.
    pub fn score_map(&self, map: &[SurfacePoint]) -> anyhow::Result<EvalSummary> {
        let pred: Vec<SurfacePoint> = self.truth.iter().map(|p| map[p.0 as usize]).collect();
        let gt: Vec<u32> = self.truth.iter().map(|p| p.1).collect();
        Ok(summarize(&geodesic_errors(
            &self.target.v,
            &self.target.f,
            &pred,
            &gt,
        )?))
    }

    /// The geodesic error of registered source vertices (projected onto the target).
    pub fn score(&self, registered: &[DVec3]) -> anyhow::Result<EvalSummary> {
        self.score_map(&project_onto(
            &self.target.v,
            &self.target.f,
            registered,
            "target",
        )?)
    }
}

fn dense_truth(gt: &Path, target: &Mesh) -> anyhow::Result<Vec<(u32, u32)>> {
    Ok(read_ground_truth(gt, target.v.len())?
        .into_iter()
        .enumerate()
        .map(|(i, t)| (i as u32, t))
        .collect())
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned()
}

/// The pair folders (with a `gt.txt`) of a gen-pairs folder, sorted.
pub fn pair_dirs(pairs: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(pairs)
        .map_err(|e| anyhow::anyhow!("{}: {e}", pairs.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("gt.txt").exists())
        .collect();
    dirs.sort();
    Ok(dirs)
}

/// The pairs of a gen-pairs folder that have a registration in `batch` (`register` or
/// `batch` outputs, one folder per pair name): the pair and its `registered.obj`.
pub fn registered_pairs(pairs: &Path, batch: &Path) -> anyhow::Result<Vec<(TruthPair, Mesh)>> {
    let mut out = Vec::new();
    for dir in pair_dirs(pairs)? {
        let reg = batch
            .join(dir.file_name().unwrap_or_default())
            .join("registered.obj");
        if reg.exists() {
            out.push((
                TruthPair::gen_pairs(&dir)?,
                stablescore_mesh::io::load(&reg)?,
            ));
        }
    }
    Ok(out)
}

/// `m` in its unit frame (area 1, centred).
pub fn unit(m: &Mesh) -> Mesh {
    let s = Similarity::unit_frame(&m.v, &m.f);
    Mesh::new(m.v.iter().map(|p| s.to_unit(*p)).collect(), m.f.clone())
}
