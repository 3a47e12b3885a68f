//! Sources of training pairs: two rendered views, matched pixels with the template vertex
//! they show, and the template geometry the losses and metrics need (geodesic distance,
//! left/right side of a vertex).

use stablescore_infer::ViewImage;

/// A matched pixel pair: pixel coordinates (x right, y down, pixel centres at `+0.5`) in the
/// source (`a`) and target (`b`) views, and the template vertex both show; the sampler's
/// own match type.
pub use stablescore_data_gen::sampler2d::Match as PixelMatch;

/// One training / validation pair.
#[derive(Clone, Debug)]
pub struct TrainPair {
    pub src: ViewImage,
    pub tgt: ViewImage,
    pub matches: Vec<PixelMatch>,
    /// Template vertex seen at every source pixel (`u32::MAX` off the mask or where the
    /// mesh has no template point), for the one-sided negatives of
    /// [`crate::batch::point_batch`].
    pub src_vertex: Vec<u32>,
    /// Template vertex seen at every target pixel (`u32::MAX` off the mask), for the
    /// symmetry-flip metric and the one-sided negatives.
    pub tgt_vertex: Vec<u32>,
    /// Whether both views share the camera (`None` when the source does not say).
    pub same_camera: Option<bool>,
}

/// Where pairs come from.
pub trait PairSource: Send + Sync {
    /// Draws the pair for `seed` (deterministic).
    fn sample(&self, seed: u64) -> anyhow::Result<TrainPair>;
    /// Template (pseudo) geodesic distance between two template vertices, metres.
    fn geodesic(&self, a: u32, b: u32) -> f32;
    /// Signed lateral coordinate of a template vertex (positive on the character's left),
    /// metres; `|side| ~ 0` on the midline.
    fn side(&self, v: u32) -> f32;
    /// Human-readable description.
    fn describe(&self) -> String;
}

/// Corner of `face` with the largest barycentric weight.
fn nearest_corner(face: [u32; 3], bary: [f32; 3]) -> u32 {
    let k = if bary[0] >= bary[1] && bary[0] >= bary[2] {
        0
    } else if bary[1] >= bary[2] {
        1
    } else {
        2
    };
    face[k]
}

/// The model input of a sampler view: its normal render and mask.
fn normal_image(v: &stablescore_data_gen::sampler2d::View) -> ViewImage {
    ViewImage {
        width: v.raster.width as usize,
        height: v.raster.height as usize,
        pixels: v.normal.clone(),
        mask: v.mask.clone(),
    }
}

/// Per pixel of `view` (a render of the mesh with faces `f`), `label` of the face corner
/// nearest the pixel's surface point (`u32::MAX` off the mask).
fn pixel_vertices(
    view: &stablescore_data_gen::sampler2d::View,
    f: &[[u32; 3]],
    label: impl Fn(u32) -> u32,
) -> Vec<u32> {
    view.raster
        .face
        .iter()
        .zip(&view.raster.bary)
        .map(|(&t, &b)| {
            if t == stablescore_render::BACKGROUND {
                u32::MAX
            } else {
                label(nearest_corner(f[t as usize], b))
            }
        })
        .collect()
}

/// Pairs rendered on the fly from the parametric template (data_gen's 2D sampler).
pub struct TemplatePairs {
    pub model: stablescore_data_gen::TemplateModel,
    pub geodesics: stablescore_data_gen::GeodesicTable,
    pub config: stablescore_data_gen::sampler2d::SamplerConfig,
    /// Template rest x per vertex (`+X` is the character's left).
    rest_x: Vec<f32>,
}

impl TemplatePairs {
    /// Loads the template and its cached geodesic table (`k` farthest-point samples).
    pub fn load(
        config: stablescore_data_gen::sampler2d::SamplerConfig,
        k: usize,
    ) -> anyhow::Result<Self> {
        let model = stablescore_data_gen::TemplateModel::load()?;
        let geodesics = model.geodesic_table(k)?;
        let rest = model.body_of(&model.shaped_base(&stablescore_data_gen::ShapeParams::default()));
        let rest_x = rest.iter().map(|p| p.x).collect();
        Ok(Self {
            model,
            geodesics,
            config,
            rest_x,
        })
    }
}

impl PairSource for TemplatePairs {
    fn sample(&self, seed: u64) -> anyhow::Result<TrainPair> {
        let sampler =
            stablescore_data_gen::sampler2d::TrainingSampler::new(&self.model, self.config.clone());
        let s = sampler.sample(seed);
        let src_vertex = pixel_vertices(&s.a, &self.model.faces, |v| v);
        let tgt_vertex = pixel_vertices(&s.b, &self.model.faces, |v| v);
        Ok(TrainPair {
            src: normal_image(&s.a),
            tgt: normal_image(&s.b),
            matches: s.matches.clone(),
            src_vertex,
            tgt_vertex,
            same_camera: Some(s.same_camera),
        })
    }

    fn geodesic(&self, a: u32, b: u32) -> f32 {
        self.geodesics.distance(a as usize, b as usize)
    }

    fn side(&self, v: u32) -> f32 {
        self.rest_x.get(v as usize).copied().unwrap_or(0.0)
    }

    fn describe(&self) -> String {
        format!(
            "template ({} vertices, {}x{} normal renders)",
            self.model.n_vertices(),
            self.config.size,
            self.config.size
        )
    }
}

/// At most this many meshes are read from a collection folder.
pub const MAX_COLLECTION_MESHES: usize = 10_000;

/// Pairs rendered on the fly from a collection of meshes that share a correspondence
/// through a template ([`stablescore_data_gen::collection`]); a match's `vertex` is a
/// template point. Geodesics are measured on the reference mesh (mesh 0), over its
/// vertices, in the collection's scale.
pub struct CollectionPairs {
    pub collection: stablescore_data_gen::collection::Collection,
    pub config: stablescore_data_gen::sampler2d::SamplerConfig,
    pub geodesics: stablescore_data_gen::GeodesicTable,
    /// Where the meshes came from (for `describe`).
    pub folder: std::path::PathBuf,
    sides: Vec<f32>,
    /// Meshes training pairs are drawn from, and validation pairs (seeds at or above
    /// `val_seed`) when some are held out.
    train: Vec<usize>,
    val: Vec<usize>,
    val_seed: u64,
}

/// `rel` under `root`, refusing paths that leave it (`.` is the root itself).
fn inside(root: &std::path::Path, rel: &str, what: &str) -> anyhow::Result<std::path::PathBuf> {
    if rel.trim().is_empty() || rel.trim() == "." {
        return Ok(root.to_path_buf());
    }
    stablescore_mesh::io::output_path(root, std::path::Path::new(rel.trim()))
        .map_err(|e| anyhow::anyhow!("data.collection.{what}: {e}"))
}

/// The mesh files of `dir` (known extensions, sorted by name, at most
/// [`MAX_COLLECTION_MESHES`]).
fn mesh_files(dir: &std::path::Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    use anyhow::Context;
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let p = e
            .with_context(|| format!("cannot list {}", dir.display()))?
            .path();
        if p.is_file() && stablescore_mesh::io::Format::from_path(&p).is_ok() {
            out.push(p);
            anyhow::ensure!(
                out.len() <= MAX_COLLECTION_MESHES,
                "{}: more than {MAX_COLLECTION_MESHES} meshes",
                dir.display()
            );
        }
    }
    out.sort();
    Ok(out)
}

impl CollectionPairs {
    /// Reads the collection under `root` as `section` says, and loads (or builds and
    /// caches in the folder `cache`) the geodesic table of its reference mesh with `k`
    /// samples. Validation pairs are the seeds from `val_seed` on.
    pub fn load(
        root: &std::path::Path,
        section: &crate::config::CollectionSection,
        config: stablescore_data_gen::sampler2d::SamplerConfig,
        (k, cache): (usize, &std::path::Path),
        val_seed: u64,
    ) -> anyhow::Result<Self> {
        use crate::config::MapName;
        use anyhow::Context;
        use stablescore_register::correspond::{read_ground_truth, read_vts};
        let mesh_dir = inside(root, &section.meshes, "meshes")?;
        let corres = inside(root, &section.corres, "corres")?;
        let mut files = mesh_files(&mesh_dir)?;
        anyhow::ensure!(
            files.len() >= 2,
            "{}: a collection needs at least 2 meshes, found {}",
            mesh_dir.display(),
            files.len()
        );
        let stem = |p: &std::path::Path| {
            p.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        if !section.reference.is_empty() {
            let i = files
                .iter()
                .position(|p| stem(p) == section.reference)
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "data.collection.reference {:?} is not a mesh of {}",
                        section.reference,
                        mesh_dir.display()
                    )
                })?;
            let r = files.remove(i);
            files.insert(0, r);
        }
        let meshes = files
            .iter()
            .map(|p| {
                let m = stablescore_mesh::io::load(p)?;
                let name = stem(p);
                let file = |ext: &str| corres.join(format!("{name}.{ext}"));
                let n = m.v.len();
                let points = match section.map {
                    MapName::Vts => read_vts(&file("vts"), n)?,
                    MapName::Txt => read_ground_truth(&file("txt"), n)?,
                    MapName::Identity => (0..n as u32).collect(),
                    MapName::Auto if file("vts").is_file() => read_vts(&file("vts"), n)?,
                    MapName::Auto if file("txt").is_file() => read_ground_truth(&file("txt"), n)?,
                    MapName::Auto => (0..n as u32).collect(),
                };
                Ok((name, m.v, m.f, points))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let n_meshes = meshes.len();
        let collection =
            stablescore_data_gen::collection::Collection::new(meshes, section.up_vector()?)
                .with_context(|| format!("collection {}", mesh_dir.display()))?;
        let r = &collection.meshes[0];
        let v32: Vec<glam::Vec3> = r.v.iter().map(|p| p.as_vec3()).collect();
        let hash = stablescore_data_gen::geodesic_table::template_hash(&v32, &r.f);
        let cache = cache.join(format!("geodesic_collection_{hash:016x}_k{k}.bin"));
        let geodesics =
            stablescore_data_gen::GeodesicTable::load_or_build_at(&cache, &v32, &r.f, k)
                .with_context(|| format!("geodesics of {}", r.name))?;
        let sides = collection.point_sides();
        let (mut train, mut val) = (Vec::new(), Vec::new());
        for i in 0..n_meshes {
            if section.val_every >= 2 && i % section.val_every == 1 {
                val.push(i);
            } else {
                train.push(i);
            }
        }
        anyhow::ensure!(
            !train.is_empty(),
            "data.collection.val_every = {} leaves no training mesh",
            section.val_every
        );
        Ok(Self {
            collection,
            config,
            geodesics,
            folder: mesh_dir,
            sides,
            train,
            val,
            val_seed,
        })
    }

    /// Names of the meshes held out for validation.
    pub fn validation_meshes(&self) -> Vec<&str> {
        self.val
            .iter()
            .map(|&i| self.collection.meshes[i].name.as_str())
            .collect()
    }
}

impl PairSource for CollectionPairs {
    fn sample(&self, seed: u64) -> anyhow::Result<TrainPair> {
        let mut sampler = stablescore_data_gen::collection::CollectionSampler::new(
            &self.collection,
            self.config.clone(),
        );
        sampler.subset = if seed >= self.val_seed && !self.val.is_empty() {
            self.val.clone()
        } else {
            self.train.clone()
        };
        let s = sampler.sample(seed);
        let ma = &self.collection.meshes[s.mesh_a];
        let mb = &self.collection.meshes[s.mesh_b];
        let src_vertex = pixel_vertices(&s.a, &ma.f, |v| ma.vertex_point[v as usize]);
        let tgt_vertex = pixel_vertices(&s.b, &mb.f, |v| mb.vertex_point[v as usize]);
        Ok(TrainPair {
            src: normal_image(&s.a),
            tgt: normal_image(&s.b),
            matches: s.matches,
            src_vertex,
            tgt_vertex,
            same_camera: Some(s.same_camera),
        })
    }

    fn geodesic(&self, a: u32, b: u32) -> f32 {
        let p = &self.collection.meshes[0].points;
        match (p.get(a as usize), p.get(b as usize)) {
            (Some(&i), Some(&j)) => self.geodesics.distance(i as usize, j as usize),
            _ => 0.0,
        }
    }

    fn side(&self, v: u32) -> f32 {
        self.sides.get(v as usize).copied().unwrap_or(0.0)
    }

    fn describe(&self) -> String {
        format!(
            "collection {} ({} meshes, {} held out, {} template points, reference {}, {}x{} normal renders)",
            self.folder.display(),
            self.collection.meshes.len(),
            self.val.len(),
            self.collection.n_points,
            self.collection.meshes[0].name,
            self.config.size,
            self.config.size
        )
    }
}

/// A procedural 2D stick figure (torso, head, two arms, two legs as capsules, seen from the
/// front) in random poses and proportions: a self-contained stand-in for the template in
/// tests. Left and right limbs look identical locally (cylinder normals), so telling them
/// apart needs global context, as with real characters.
///
/// "Vertices" are quantised capsule coordinates `(segment, t along it, a across it)`;
/// geodesics are path lengths along the skeleton tree of the rest figure.
pub struct SyntheticPairs {
    pub size: usize,
    /// Rest joints and segments.
    joints: Vec<[f32; 2]>,
    segments: Vec<Segment>,
    /// All-pairs joint distances along the tree.
    joint_dist: Vec<Vec<f32>>,
}

#[derive(Clone, Copy, Debug)]
struct Segment {
    a: usize,
    b: usize,
    radius: f32,
    /// Paint order (higher on top).
    layer: u8,
}

const T_BINS: u32 = 12;
const A_BINS: u32 = 5;

impl SyntheticPairs {
    pub fn new(size: usize) -> Self {
        // Rest figure in metres-ish units, +x = character's left (image right, front view).
        let joints = vec![
            [0.0, 0.0],    // 0 pelvis
            [0.0, 0.5],    // 1 neck
            [0.0, 0.68],   // 2 head top
            [0.17, 0.47],  // 3 left shoulder
            [0.42, 0.45],  // 4 left elbow
            [0.65, 0.45],  // 5 left hand
            [-0.17, 0.47], // 6 right shoulder
            [-0.42, 0.45], // 7 right elbow
            [-0.65, 0.45], // 8 right hand
            [0.1, -0.02],  // 9 left hip
            [0.12, -0.42], // 10 left knee
            [0.13, -0.82], // 11 left foot
            [-0.1, -0.02], // 12 right hip
            [-0.12, -0.42],
            [-0.13, -0.82],
        ];
        let seg = |a, b, radius, layer| Segment {
            a,
            b,
            radius,
            layer,
        };
        let segments = vec![
            seg(0, 1, 0.13, 1),
            seg(1, 2, 0.08, 1),
            seg(1, 3, 0.05, 2),
            seg(3, 4, 0.045, 2),
            seg(4, 5, 0.04, 2),
            seg(1, 6, 0.05, 2),
            seg(6, 7, 0.045, 2),
            seg(7, 8, 0.04, 2),
            seg(0, 9, 0.07, 0),
            seg(9, 10, 0.065, 0),
            seg(10, 11, 0.055, 0),
            seg(0, 12, 0.07, 0),
            seg(12, 13, 0.065, 0),
            seg(13, 14, 0.055, 0),
        ];
        let n = joints.len();
        let len = |s: &Segment| dist(joints[s.a], joints[s.b]);
        let mut d = vec![vec![f32::INFINITY; n]; n];
        for (i, row) in d.iter_mut().enumerate() {
            row[i] = 0.0;
        }
        for s in &segments {
            d[s.a][s.b] = len(s);
            d[s.b][s.a] = len(s);
        }
        for k in 0..n {
            for i in 0..n {
                for j in 0..n {
                    let v = d[i][k] + d[k][j];
                    if v < d[i][j] {
                        d[i][j] = v;
                    }
                }
            }
        }
        Self {
            size,
            joints,
            segments,
            joint_dist: d,
        }
    }

    fn decode(&self, v: u32) -> (usize, f32, f32) {
        let s = (v / (T_BINS * A_BINS)) as usize;
        let t = ((v / A_BINS) % T_BINS) as f32 + 0.5;
        let a = (v % A_BINS) as f32 + 0.5;
        (s, t / T_BINS as f32, 2.0 * a / A_BINS as f32 - 1.0)
    }

    /// Random pose: joint positions after rotating every segment by a random angle
    /// relative to its parent (tree order of `segments`), plus a random global scale.
    fn pose(&self, rng: &mut Lcg) -> Vec<[f32; 2]> {
        let mut p = self.joints.clone();
        let scale_x = 0.85 + 0.3 * rng.uniform();
        let scale_y = 0.85 + 0.3 * rng.uniform();
        for s in &self.segments {
            let rest = sub(self.joints[s.b], self.joints[s.a]);
            let limb = s.layer != 1;
            let angle = if limb {
                (rng.uniform() - 0.5) * 1.6
            } else {
                (rng.uniform() - 0.5) * 0.3
            };
            let (c, si) = (angle.cos(), angle.sin());
            let r = [rest[0] * c - rest[1] * si, rest[0] * si + rest[1] * c];
            p[s.b] = [p[s.a][0] + r[0] * scale_x, p[s.a][1] + r[1] * scale_y];
        }
        p
    }

    /// Renders a posed figure: per pixel the normal, mask and vertex id.
    fn render(&self, joints: &[[f32; 2]], offset: [f32; 2], zoom: f32) -> (ViewImage, Vec<u32>) {
        let n = self.size;
        let mut img = ViewImage {
            width: n,
            height: n,
            pixels: vec![[0.0; 3]; n * n],
            mask: vec![false; n * n],
        };
        let mut vid = vec![u32::MAX; n * n];
        let mut layer = vec![0u8; n * n];
        let px_per_unit = n as f32 / 1.9 * zoom;
        for (si, s) in self.segments.iter().enumerate() {
            let (a, b) = (joints[s.a], joints[s.b]);
            let d = sub(b, a);
            let l2 = (d[0] * d[0] + d[1] * d[1]).max(1e-9);
            let l = l2.sqrt();
            let perp = [-d[1] / l, d[0] / l];
            for y in 0..n {
                for x in 0..n {
                    // Image -> figure coordinates (y up).
                    let fx = (x as f32 + 0.5 - 0.5 * n as f32) / px_per_unit - offset[0];
                    let fy = (0.5 * n as f32 - y as f32 - 0.5) / px_per_unit - offset[1] + 0.0;
                    let q = sub([fx, fy], a);
                    let t = ((q[0] * d[0] + q[1] * d[1]) / l2).clamp(0.0, 1.0);
                    let c = [a[0] + t * d[0], a[1] + t * d[1]];
                    let off = [fx - c[0], fy - c[1]];
                    let r = (off[0] * off[0] + off[1] * off[1]).sqrt();
                    if r > s.radius {
                        continue;
                    }
                    let i = y * n + x;
                    if img.mask[i] && layer[i] > s.layer {
                        continue;
                    }
                    let across = (off[0] * perp[0] + off[1] * perp[1]) / s.radius;
                    let across = across.clamp(-1.0, 1.0);
                    let nz = (1.0 - across * across).max(0.0).sqrt();
                    // Camera-space normal: x right, y up, z towards the viewer.
                    img.pixels[i] = [across * perp[0], across * perp[1], nz];
                    img.mask[i] = true;
                    layer[i] = s.layer;
                    let tb = ((t * T_BINS as f32) as u32).min(T_BINS - 1);
                    let ab = (((across + 1.0) * 0.5 * A_BINS as f32) as u32).min(A_BINS - 1);
                    vid[i] = si as u32 * T_BINS * A_BINS + tb * A_BINS + ab;
                }
            }
        }
        (img, vid)
    }
}

fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    let d = sub(a, b);
    (d[0] * d[0] + d[1] * d[1]).sqrt()
}

/// Small deterministic generator (no external state) for the synthetic source.
pub struct Lcg(u64);

impl Lcg {
    pub fn new(seed: u64) -> Self {
        Self(
            seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(0x2545_F491_4F6C_DD1D),
        )
    }
    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
}

impl PairSource for SyntheticPairs {
    fn sample(&self, seed: u64) -> anyhow::Result<TrainPair> {
        let mut rng = Lcg::new(seed);
        let ja = self.pose(&mut rng);
        let jb = self.pose(&mut rng);
        let mut jitter = || {
            [
                (rng.uniform() - 0.5) * 0.2,
                0.08 + (rng.uniform() - 0.5) * 0.2,
            ]
        };
        let (oa, ob) = (jitter(), jitter());
        let (src, va) = self.render(&ja, oa, 1.0);
        let (tgt, vb) = self.render(&jb, ob, 1.0);
        // One match per vertex id visible in both: the first pixel showing it in each.
        let n = self.size;
        let mut first_b = std::collections::HashMap::new();
        for (i, &v) in vb.iter().enumerate() {
            if v != u32::MAX {
                first_b.entry(v).or_insert(i);
            }
        }
        let mut seen = std::collections::HashSet::new();
        let mut matches = Vec::new();
        for (i, &v) in va.iter().enumerate() {
            if v == u32::MAX || !seen.insert(v) {
                continue;
            }
            if let Some(&j) = first_b.get(&v) {
                let c = |k: usize| [(k % n) as f32 + 0.5, (k / n) as f32 + 0.5];
                matches.push(PixelMatch {
                    a: c(i),
                    b: c(j),
                    vertex: v,
                });
            }
        }
        Ok(TrainPair {
            src,
            tgt,
            matches,
            src_vertex: va,
            tgt_vertex: vb,
            same_camera: Some(true),
        })
    }

    fn geodesic(&self, a: u32, b: u32) -> f32 {
        let (sa, ta, _) = self.decode(a);
        let (sb, tb, _) = self.decode(b);
        let (Some(ga), Some(gb)) = (self.segments.get(sa), self.segments.get(sb)) else {
            return f32::INFINITY;
        };
        let la = dist(self.joints[ga.a], self.joints[ga.b]);
        let lb = dist(self.joints[gb.a], self.joints[gb.b]);
        if sa == sb {
            return (ta - tb).abs() * la;
        }
        let ends_a = [(ga.a, ta * la), (ga.b, (1.0 - ta) * la)];
        let ends_b = [(gb.a, tb * lb), (gb.b, (1.0 - tb) * lb)];
        let mut best = f32::INFINITY;
        for (ja, da) in ends_a {
            for (jb, db) in ends_b {
                best = best.min(da + self.joint_dist[ja][jb] + db);
            }
        }
        best
    }

    fn side(&self, v: u32) -> f32 {
        let (s, t, _) = self.decode(v);
        self.segments.get(s).map_or(0.0, |g| {
            let (a, b) = (self.joints[g.a], self.joints[g.b]);
            a[0] + t * (b[0] - a[0])
        })
    }

    fn describe(&self) -> String {
        format!("synthetic stick figures ({0}x{0})", self.size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A folder `train/` of three ellipsoid meshes (one bent, one with its vertices listed in
    /// reverse) with `corres/NAME.vts` files, as the public sets lay them out.
    fn write_collection(dir: &std::path::Path) {
        use glam::DVec3;
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
        let n = v.len();
        let body: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(1.0, 0.5, 0.3)).collect();
        std::fs::create_dir_all(dir.join("train")).unwrap();
        std::fs::create_dir_all(dir.join("corres")).unwrap();
        for (k, name) in ["a", "b", "c"].iter().enumerate() {
            let bend = 0.1 * k as f64;
            let bent: Vec<DVec3> = body
                .iter()
                .map(|p| *p + DVec3::new(0.0, bend * p.x * p.x, 0.0))
                .collect();
            let (vk, fk, vts): (Vec<DVec3>, Vec<[u32; 3]>, Vec<usize>) = if k == 2 {
                (
                    bent.into_iter().rev().collect(),
                    f.iter()
                        .map(|t| t.map(|i| (n - 1 - i as usize) as u32))
                        .collect(),
                    (0..n).map(|i| n - i).collect(),
                )
            } else {
                (bent, f.clone(), (1..=n).collect())
            };
            let m = stablescore_mesh::Mesh::new(vk, fk);
            stablescore_mesh::io::save(&dir.join(format!("train/{name}.obj")), &m).unwrap();
            let text: String = vts.iter().map(|i| format!("{i}\n")).collect();
            std::fs::write(dir.join(format!("corres/{name}.vts")), text).unwrap();
        }
    }

    #[test]
    fn collections_load_sample_and_measure_on_the_reference() {
        let dir = tempfile::tempdir().unwrap();
        write_collection(dir.path());
        let cache = dir.path().join("cache");
        let geo = (64, cache.as_path());
        let section = crate::config::CollectionSection {
            meshes: "train".into(),
            val_every: 2,
            ..Default::default()
        };
        let mut cfg = stablescore_data_gen::sampler2d::SamplerConfig {
            size: 64,
            rgb: false,
            p_same_shape: 0.0,
            ..Default::default()
        };
        cfg.camera.p_same = 1.0;
        let src = CollectionPairs::load(dir.path(), &section, cfg.clone(), geo, 1000).unwrap();
        assert_eq!(src.collection.meshes.len(), 3);
        assert_eq!(src.validation_meshes(), vec!["b"]);
        // Training pairs are two different training meshes (a and c, bent differently);
        // validation pairs show the held-out b on both sides (one camera: equal images).
        for seed in 0..4 {
            let s = src.sample(seed).unwrap();
            assert!(s.matches.len() > 20, "{}", s.matches.len());
            assert_ne!(s.src.pixels, s.tgt.pixels);
            let v = src.sample(1000 + seed).unwrap();
            assert!(v.matches.len() > 20, "{}", v.matches.len());
            assert_eq!(v.src.pixels, v.tgt.pixels);
        }
        // Geodesics between template points: symmetric, zero on the diagonal, at most the
        // reference's size (the collection is scaled to a body's area).
        let (a, b) = (3u32, 200u32);
        assert_eq!(src.geodesic(a, a), 0.0);
        assert!((src.geodesic(a, b) - src.geodesic(b, a)).abs() < 1e-6);
        assert!(src.geodesic(a, b) > 0.0 && src.geodesic(a, b) < 3.0);
        // The cached table is found again.
        let again = CollectionPairs::load(dir.path(), &section, cfg.clone(), geo, 1000).unwrap();
        assert_eq!(again.geodesic(a, b), src.geodesic(a, b));

        // Bad folders and files are named.
        let escape = crate::config::CollectionSection {
            meshes: "../train".into(),
            ..section.clone()
        };
        let e = CollectionPairs::load(dir.path(), &escape, cfg.clone(), geo, 1000)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("data.collection.meshes"), "{e}");
        std::fs::write(dir.path().join("corres/b.vts"), "1\n99999\n").unwrap();
        let vts = crate::config::CollectionSection {
            map: crate::config::MapName::Vts,
            ..section.clone()
        };
        let e = format!(
            "{:#}",
            CollectionPairs::load(dir.path(), &vts, cfg.clone(), geo, 1000)
                .err()
                .unwrap()
        );
        assert!(e.contains("b.vts") && e.contains("99999"), "{e}");
        std::fs::remove_file(dir.path().join("corres/b.vts")).unwrap();
        let e = format!(
            "{:#}",
            CollectionPairs::load(dir.path(), &vts, cfg, geo, 1000)
                .err()
                .unwrap()
        );
        assert!(e.contains("b.vts"), "{e}");
    }

    #[test]
    fn synthetic_pairs_are_deterministic_and_matched() {
        let src = SyntheticPairs::new(64);
        let a = src.sample(3).unwrap();
        let b = src.sample(3).unwrap();
        assert_eq!(a.src.mask, b.src.mask);
        assert_eq!(a.matches, b.matches);
        assert!(
            a.src.foreground() > 300,
            "figure covers {} px",
            a.src.foreground()
        );
        assert!(a.matches.len() > 100, "{} matches", a.matches.len());
        // Matched pixels show the same vertex in the target's vertex map.
        for m in &a.matches {
            let j = (m.b[1] as usize) * 64 + m.b[0] as usize;
            assert_eq!(a.tgt_vertex[j], m.vertex);
            let i = (m.a[1] as usize) * 64 + m.a[0] as usize;
            assert!(a.src.mask[i]);
        }
        assert_ne!(src.sample(4).unwrap().src.mask, a.src.mask);
    }

    #[test]
    fn synthetic_geodesics_follow_the_skeleton() {
        let s = SyntheticPairs::new(64);
        // Vertex at t-bin k of segment seg, middle a-bin.
        let v = |seg: u32, k: u32| seg * T_BINS * A_BINS + k * A_BINS + 2;
        // Left hand tip (seg 4, last bin) to right hand tip (seg 7): path through the
        // shoulders and neck, close to 2 * (0.17+0.03 shoulder + 0.25 + 0.23) arm lengths.
        let d = s.geodesic(v(4, T_BINS - 1), v(7, T_BINS - 1));
        let arm = dist([0.0, 0.5], [0.17, 0.47])
            + dist([0.17, 0.47], [0.42, 0.45])
            + dist([0.42, 0.45], [0.65, 0.45]);
        let bin = dist([0.42, 0.45], [0.65, 0.45]) / T_BINS as f32 * 0.5;
        assert!(
            (d - 2.0 * (arm - bin)).abs() < 1e-4,
            "{d} vs {}",
            2.0 * (arm - bin)
        );
        assert_eq!(s.geodesic(v(3, 2), v(3, 2)), 0.0);
        assert!((s.geodesic(v(3, 2), v(4, 2)) - s.geodesic(v(4, 2), v(3, 2))).abs() < 1e-6);
        // Side: left arm positive, right arm negative, torso middle ~0.
        assert!(s.side(v(4, 5)) > 0.3 && s.side(v(7, 5)) < -0.3);
        assert!(s.side(v(0, 5)).abs() < 1e-6);
    }

    #[test]
    fn nearest_corner_picks_largest_weight() {
        assert_eq!(nearest_corner([7, 8, 9], [0.2, 0.5, 0.3]), 8);
        assert_eq!(nearest_corner([7, 8, 9], [0.2, 0.3, 0.5]), 9);
        assert_eq!(nearest_corner([7, 8, 9], [0.4, 0.3, 0.3]), 7);
    }
}
