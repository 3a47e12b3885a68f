//! End-to-end tests of `register` and `transfer texture|rig|retopo` on characters made of
//! several parts (the template body, two eye spheres, a garment shell with open
//! boundaries) and on dirty meshes: holes, non-manifold fins, duplicate faces, degenerate
//! faces, a patch with flipped winding, unreferenced vertices (near and far), on the
//! source, on the target and on both. Every case must give a good map of the body
//! (measured against the ground truth of `gen-pairs`, bounds a little above what the short
//! schedule gives) or a clear error naming the file; never a panic. One generated pair is
//! shared by all cases. Needs the template assets (fetched once, then cached).
//!
//! The parts and the dirt are appended after the body (or change body faces in place), so
//! the body's vertices keep their numbers and `gt.txt` applies to the first vertices.
//! The error of a case is measured on the clean target body: each predicted point on the
//! (dirty, multi-part) target is moved to the closest point of the clean body first, so a
//! body vertex mapped onto an eye or the garment counts by where that lies.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use crate::common;
use common::{fresh_tmp_dir, gen_character_pair, ok, read_json, run, s};

use glam::{DVec3, Vec2};
use stablescore_mesh::bvh::Bvh;
use stablescore_mesh::ops::{primitives::icosphere, vertex_normals};
use stablescore_mesh::{Mesh, io};
use stablescore_register::correspond::{eval_point, read_correspondence};
use stablescore_register::eval::{geodesic_errors, summarize};

/// Iterations of every registration here (a short schedule).
const ITERS: &str = "300";
const TEXTURE: &str = "256";
/// Bound on the body's mean geodesic error x100. Measured with 300 iterations
/// (2026-12, 2-core CPU): the clean pair 5.08, multi-part 5.45, dirty source 5.49, dirty
/// target 5.40 (10.2 before the target's unreferenced vertices were parked), dirty
/// character on both sides 5.52.
const BOUND: f64 = 6.5;

/// The pair (iso tier, seed 3, with `source_character.glb`), made once for all tests.
struct Fixture {
    root: PathBuf,
    pair: PathBuf,
    source: Mesh,
    target: Mesh,
    gt: Vec<u32>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = fresh_tmp_dir("cli_dirty");
        let pairs = root.join("pairs");
        let pair = gen_character_pair(&pairs, TEXTURE);
        let source = io::load(&pair.join("source.obj")).unwrap();
        let target = io::load(&pair.join("target.obj")).unwrap();
        let gt = std::fs::read_to_string(pair.join("gt.txt"))
            .unwrap()
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
            .map(|l| l.trim().parse().unwrap())
            .collect();
        Fixture {
            root,
            pair,
            source,
            target,
            gt,
        }
    })
}

/// A case's own folder.
fn case_dir(name: &str) -> PathBuf {
    let d = fixture().root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn height(m: &Mesh) -> f64 {
    let (lo, hi) = m.bounding_box();
    hi.y - lo.y
}

/// Appends vertices and faces (indices relative to the new vertices). New faces get one
/// UV at a corner of the atlas, new vertices the skin of their nearest old vertex.
fn append(m: &mut Mesh, v: &[DVec3], f: &[[u32; 3]]) {
    let base = m.v.len() as u32;
    let nearest: Vec<usize> = if m.skin.is_some() {
        v.iter()
            .map(|p| {
                (0..base as usize)
                    .min_by(|&a, &b| m.v[a].distance(*p).total_cmp(&m.v[b].distance(*p)))
                    .unwrap()
            })
            .collect()
    } else {
        Vec::new()
    };
    m.v.extend_from_slice(v);
    m.f.extend(f.iter().map(|t| t.map(|k| k + base)));
    if let (Some(uv), Some(f_uv)) = (&mut m.uv, &mut m.f_uv) {
        let k = uv.len() as u32;
        uv.push(Vec2::new(0.002, 0.002));
        f_uv.extend(f.iter().map(|_| [k; 3]));
    }
    if let Some(c) = &mut m.color {
        c.extend(v.iter().map(|_| glam::Vec3::splat(0.5)));
    }
    if let Some(skin) = &mut m.skin {
        for &i in &nearest {
            skin.joints.push(skin.joints[i]);
            skin.weights.push(skin.weights[i]);
        }
    }
}

/// Appends faces on existing vertices (their UVs: the corner UV of [`append`]).
fn append_faces(m: &mut Mesh, f: &[[u32; 3]]) {
    m.f.extend_from_slice(f);
    if let (Some(uv), Some(f_uv)) = (&mut m.uv, &mut m.f_uv) {
        let k = uv.len() as u32;
        uv.push(Vec2::new(0.002, 0.002));
        f_uv.extend(f.iter().map(|_| [k; 3]));
    }
}

/// Keeps the faces for which `keep(face index)` holds.
fn retain_faces(m: &mut Mesh, keep: impl Fn(usize) -> bool) {
    let idx: Vec<usize> = (0..m.f.len()).filter(|&i| keep(i)).collect();
    m.f = idx.iter().map(|&i| m.f[i]).collect();
    if let Some(fu) = &mut m.f_uv {
        *fu = idx.iter().map(|&i| fu[i]).collect();
    }
}

/// Faces of the first `n_faces` (the body) whose centroid lies within `r` of `c`.
fn faces_near(m: &Mesh, n_faces: usize, c: DVec3, r: f64) -> Vec<usize> {
    (0..n_faces)
        .filter(|&i| {
            let [a, b, d] = m.tri(i);
            ((a + b + d) / 3.0).distance(c) < r
        })
        .collect()
}

/// Adds two eye spheres in front of the head and a garment shell: the torso's faces
/// offset outwards along the normals, as a separate component with open boundaries
/// (cut at the waist, the neck and the arms).
fn with_parts(body: &Mesh) -> Mesh {
    let mut m = body.clone();
    let h = height(body);
    let (lo, hi) = body.bounding_box();
    let n = body.v.len();
    // Head: the top 8% of the body.
    let head: Vec<DVec3> = body
        .v
        .iter()
        .copied()
        .filter(|p| p.y > hi.y - 0.08 * h)
        .collect();
    let c = head.iter().copied().sum::<DVec3>() / head.len() as f64;
    let front = head.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
    let (sv, sf) = icosphere(2);
    let r = 0.012 * h;
    for side in [-1.0, 1.0] {
        let centre = DVec3::new(c.x + side * 0.018 * h, hi.y - 0.06 * h, front - 0.3 * r);
        let v: Vec<DVec3> = sv.iter().map(|&p| centre + r * p).collect();
        append(&mut m, &v, &sf);
    }
    // Garment: torso faces between 45% and 72% of the height, near the middle.
    let normals = vertex_normals(&body.v, &body.f);
    let mid_x = 0.5 * (lo.x + hi.x);
    let in_torso = |p: DVec3| {
        let t = (p.y - lo.y) / h;
        (0.45..0.72).contains(&t) && (p.x - mid_x).abs() < 0.13 * h
    };
    let faces: Vec<[u32; 3]> = body
        .f
        .iter()
        .copied()
        .filter(|t| t.iter().all(|&k| in_torso(body.v[k as usize])))
        .collect();
    let mut local = vec![u32::MAX; n];
    let mut gv = Vec::new();
    for t in &faces {
        for &k in t {
            if local[k as usize] == u32::MAX {
                local[k as usize] = gv.len() as u32;
                gv.push(body.v[k as usize] + 0.012 * h * normals[k as usize]);
            }
        }
    }
    let gf: Vec<[u32; 3]> = faces.iter().map(|t| t.map(|k| local[k as usize])).collect();
    assert!(gf.len() > 500, "garment has {} faces", gf.len());
    append(&mut m, &gv, &gf);
    m
}

/// What [`dirty`] puts into a mesh.
#[derive(Clone, Copy, Default)]
struct Dirt {
    /// A hole in the body (faces around a point on the back removed).
    hole: bool,
    /// Fins: a third face on 20 body edges.
    non_manifold: bool,
    /// Copies of 300 body faces, half of them with reversed winding.
    duplicates: bool,
    /// Faces with a repeated index, zero-area (collinear) faces, and a face of three
    /// coincident new vertices.
    degenerate: bool,
    /// The winding of a patch of body faces (around the belly) reversed.
    flipped: bool,
    /// 40 vertices no face uses, near the body.
    unreferenced: bool,
    /// One unreferenced vertex far away (10 body heights).
    far_stray: bool,
}

impl Dirt {
    fn all() -> Self {
        Self {
            hole: true,
            non_manifold: true,
            duplicates: true,
            degenerate: true,
            flipped: true,
            unreferenced: true,
            far_stray: true,
        }
    }
}

/// Applies `dirt` to `m`, whose first `nv` vertices and `nf` faces are the body.
/// Among the first `nv` vertices of `m`, those within 2% of height fraction `frac` of the
/// body (`(lowest y, height)`): the frontmost (largest z), or the backmost unless `front`.
fn at_height(m: &Mesh, nv: usize, (lo_y, h): (f64, f64), frac: f64, front: bool) -> usize {
    let band = (0..nv).filter(|&i| ((m.v[i].y - lo_y) / h - frac).abs() < 0.02);
    let by_z = |a: &usize, b: &usize| m.v[*a].z.total_cmp(&m.v[*b].z);
    if front {
        band.max_by(by_z)
    } else {
        band.min_by(by_z)
    }
    .unwrap()
}

fn dirty(m: &mut Mesh, nv: usize, nf: usize, dirt: Dirt) {
    let h = height(m);
    let (lo, hi) = m.bounding_box();
    let centre = 0.5 * (lo + hi);
    let normals = vertex_normals(&m.v, &m.f);
    // Deterministic picks spread over the body.
    let pick = |k: usize, n: usize| (k * 7919 + 13) % n;
    if dirt.flipped {
        let belly = at_height(m, nv, (lo.y, h), 0.55, true);
        let patch = faces_near(m, nf, m.v[belly], 0.06 * h);
        assert!(patch.len() > 50, "flipped patch of {}", patch.len());
        for &i in &patch {
            m.f[i].swap(1, 2);
            if let Some(fu) = &mut m.f_uv {
                fu[i].swap(1, 2);
            }
        }
    }
    if dirt.non_manifold {
        let mut fins = Vec::new();
        for k in 0..20 {
            let [a, b, _] = m.f[pick(k, nf)];
            let p = 0.5 * (m.v[a as usize] + m.v[b as usize]) + 0.02 * h * normals[a as usize];
            fins.push((a, b, p));
        }
        let base = m.v.len() as u32;
        let v: Vec<DVec3> = fins.iter().map(|f| f.2).collect();
        append(m, &v, &[]);
        let faces: Vec<[u32; 3]> = fins
            .iter()
            .enumerate()
            .map(|(k, &(a, b, _))| [b, a, base + k as u32])
            .collect();
        append_faces(m, &faces);
    }
    if dirt.duplicates {
        let faces: Vec<[u32; 3]> = (0..300)
            .map(|k| {
                let t = m.f[pick(k + 100, nf)];
                if k % 2 == 0 { t } else { [t[0], t[2], t[1]] }
            })
            .collect();
        append_faces(m, &faces);
    }
    if dirt.degenerate {
        let mut faces = Vec::new();
        let mut mids = Vec::new();
        for k in 0..30 {
            let [a, b, _] = m.f[pick(k + 500, nf)];
            faces.push([a, a, b]);
            mids.push((a, b));
        }
        let base = m.v.len() as u32;
        let mut v: Vec<DVec3> = mids
            .iter()
            .map(|&(a, b)| 0.5 * (m.v[a as usize] + m.v[b as usize]))
            .collect();
        let p = m.v[pick(7, nv)];
        v.extend([p, p, p]);
        append(m, &v, &[]);
        for (k, &(a, b)) in mids.iter().enumerate() {
            faces.push([a, b, base + k as u32]);
        }
        let t = base + mids.len() as u32;
        faces.push([t, t + 1, t + 2]);
        append_faces(m, &faces);
    }
    if dirt.unreferenced {
        let v: Vec<DVec3> = (0..40)
            .map(|k| {
                let q = m.v[pick(k + 900, nv)];
                q + 0.05 * h * (q - centre).normalize_or_zero()
            })
            .collect();
        append(m, &v, &[]);
    }
    if dirt.far_stray {
        append(m, &[centre + DVec3::new(3.0, 10.0, -4.0) * h], &[]);
    }
    if dirt.hole {
        let back = at_height(m, nv, (lo.y, h), 0.62, false);
        let gone = faces_near(m, nf, m.v[back], 0.04 * h);
        assert!(gone.len() > 20, "hole of {}", gone.len());
        retain_faces(m, |i| !gone.contains(&i));
    }
}

/// `stablescore register SRC TGT --out OUT --iters ITERS --quiet --orientation off`
/// (flow guidance; the template pairs face the same way).
fn register(src: &Path, tgt: &Path, out: &Path) -> Output {
    run(&[
        "register",
        s(src),
        s(tgt),
        "--out",
        s(out),
        "--iters",
        ITERS,
        "--quiet",
        "--orientation",
        "off",
    ])
}

/// Mean geodesic error x100 of the body's vertices (the first `gt.len()` source
/// vertices that the source's faces use), measured on the clean target body.
fn body_error(source: &Mesh, target: &Mesh, corr: &Path) -> f64 {
    let fx = fixture();
    let pred = read_correspondence(corr, target.f.len()).unwrap();
    assert_eq!(pred.len(), source.v.len(), "{}", corr.display());
    let mut used = vec![false; source.v.len()];
    for t in &source.f {
        for &k in t {
            used[k as usize] = true;
        }
    }
    let bvh = Bvh::new(&fx.target.v, &fx.target.f).unwrap();
    let (mut p, mut g) = (Vec::new(), Vec::new());
    for (i, &gt) in fx.gt.iter().enumerate() {
        if !used[i] {
            continue;
        }
        let hit = bvh.closest_point(eval_point(&target.v, &target.f, &pred[i]));
        p.push((hit.face, hit.bary));
        g.push(gt);
    }
    let errors = geodesic_errors(&fx.target.v, &fx.target.f, &p, &g).unwrap();
    summarize(&errors).mean
}

/// Registers `src` onto `tgt` (written to the case's folder), which must succeed, and
/// returns the body's mean error and the output folder.
fn register_case(name: &str, src: &Mesh, tgt: &Mesh, ext: (&str, &str)) -> (f64, PathBuf) {
    let dir = case_dir(name);
    let (sp, tp) = (
        dir.join(format!("source.{}", ext.0)),
        dir.join(format!("target.{}", ext.1)),
    );
    io::save(&sp, src).unwrap();
    io::save(&tp, tgt).unwrap();
    let (src, tgt) = (io::load(&sp).unwrap(), io::load(&tp).unwrap());
    let out = dir.join("reg");
    let t = std::time::Instant::now();
    let o = register(&sp, &tp, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    ok(&o);
    let back = std::fs::read_to_string(out.join("target_to_source.txt")).unwrap();
    let lines = back.lines().filter(|l| !l.starts_with('#')).count();
    assert_eq!(lines, tgt.v.len(), "{name}: target_to_source.txt");
    let e = body_error(&src, &tgt, &out.join("correspondence.txt"));
    eprintln!(
        "{name}: body mean geodesic error x100 {e:.3} ({:.1} s)",
        t.elapsed().as_secs_f64()
    );
    (e, out)
}

/// `m` with its parts and every kind of dirt (on the body's vertices and faces).
fn all_dirt(m: &Mesh) -> Mesh {
    let mut d = with_parts(m);
    dirty(&mut d, m.v.len(), m.f.len(), Dirt::all());
    d
}

/// `transfer texture --source SOURCE --target TARGET --corr CORR --direction to-target
/// --out OUT --size SIZE EXTRA...`.
fn transfer_texture(
    source: &Path,
    target: &Path,
    corr: &Path,
    out: &Path,
    size: &str,
    extra: &[&str],
) -> Output {
    let mut args = vec!["transfer", "texture", "--source", s(source)];
    args.extend(["--target", s(target), "--corr", s(corr)]);
    args.extend(["--direction", "to-target", "--out", s(out), "--size", size]);
    args.extend_from_slice(extra);
    run(&args)
}

/// Tests that register the fixture pair as OBJ files after `source` and `target` edits
/// (case folder named like the test) and check the error stays under [`BOUND`].
macro_rules! registration_cases {
    ($($(#[$doc:meta])* $name:ident: $source:ident, $target:ident;)*) => {
        $(
            $(#[$doc])*
            #[test]
            fn $name() {
                let fx = fixture();
                let (src, tgt) = ($source(&fx.source), $target(&fx.target));
                let (e, _) = register_case(stringify!($name), &src, &tgt, ("obj", "obj"));
                assert!(e < BOUND, "{}: {e}", stringify!($name));
            }
        )*
    };
}

registration_cases! {
    multi_part_characters_on_both_sides: with_parts, with_parts;
    dirty_source: all_dirt, with_parts;
    dirty_target: with_parts, all_dirt;
}

/// The stderr of a run that must have failed cleanly (exit code 1, no panic).
fn failed(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "succeeded: {err}");
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// The textured, skinned character (source_character.glb) with eyes, garment and every
/// kind of dirt, registered onto the dirty multi-part target; then the three transfers.
#[test]
fn dirty_character_on_both_sides_through_the_transfers() {
    let fx = fixture();
    let character = io::load(&fx.pair.join("source_character.glb")).unwrap();
    let (src, tgt) = (all_dirt(&character), all_dirt(&fx.target));
    let (e, reg) = register_case("dirty_character", &src, &tgt, ("glb", "obj"));
    assert!(e < BOUND, "dirty character: {e}");
    let dir = case_dir("dirty_character");
    let (sp, tp) = (dir.join("source.glb"), dir.join("target.obj"));
    let src = io::load(&sp).unwrap();
    let tgt = io::load(&tp).unwrap();
    assert!(src.texture.is_some() && src.skin.is_some());

    // Texture: the character's texture baked into the dirty target's UVs.
    let tex = dir.join("texture");
    let back_map = reg.join("target_to_source.txt");
    let stdout = ok(&transfer_texture(
        &sp,
        &tp,
        &back_map,
        &tex,
        TEXTURE,
        &["--preview-size", "64"],
    ));
    assert!(stdout.contains("baked"), "{stdout}");
    let baked = io::load(&tex.join("target_textured.glb")).unwrap();
    assert_eq!(baked.f.len(), tgt.f.len());
    assert!(baked.texture.is_some());
    assert!(tex.join("texture_preview.png").exists());

    // Rig: the character's skin on the registered mesh and, through the back map, on the
    // target; every vertex (strays, fins, eyes, garment included) gets finite weights
    // summing to 1.
    let rig = dir.join("rig");
    ok(&run(&[
        "transfer",
        "rig",
        "--source",
        s(&sp),
        "--registered",
        s(&reg.join("registered.obj")),
        "--target",
        s(&tp),
        "--corr-back",
        s(&back_map),
        "--out",
        s(&rig),
        "--preview-size",
        "64",
    ]));
    for (f, n) in [
        ("registered_rigged.glb", src.v.len()),
        ("target_rigged.glb", tgt.v.len()),
    ] {
        let m = io::load(&rig.join(f)).unwrap();
        assert!(m.v.len() >= n, "{f}: {} < {n} vertices", m.v.len());
        let skin = m.skin.unwrap_or_else(|| panic!("{f} has no skin"));
        assert_eq!(skin.joint_names.len(), 52, "{f}");
        for (i, w) in skin.weights.iter().enumerate() {
            let t: f32 = w.iter().sum();
            assert!(
                t.is_finite() && (t - 1.0).abs() < 1e-3,
                "{f}: vertex {i} sums to {t}"
            );
        }
    }

    // Re-topology: the registered mesh against the dirty target; finite report.
    let retopo = dir.join("retopo");
    ok(&run(&[
        "transfer",
        "retopo",
        "--registered",
        s(&reg.join("registered.obj")),
        "--source",
        s(&sp),
        "--target",
        s(&tp),
        "--out",
        s(&retopo),
        "--samples",
        "5000",
    ]));
    let report: serde_json::Value = read_json(&retopo.join("retopo_report.json"));
    let numbers = report.as_object().unwrap();
    for (k, v) in numbers {
        if let Some(x) = v.as_f64() {
            assert!(x.is_finite(), "retopo report {k} = {x}");
        }
    }
    assert!(retopo.join("registered.glb").exists());
    eprintln!("retopo report: {report}");

    // A back map made for another target: a clear error naming the file.
    let other = case_dir("dirty_character_other");
    io::save(&other.join("target.obj"), &fx.target).unwrap();
    let err = failed(&transfer_texture(
        &sp,
        &other.join("target.obj"),
        &back_map,
        &other.join("tex"),
        "64",
        &[],
    ));
    assert!(err.contains("target_to_source.txt"), "{err}");
    eprintln!("mismatched map: {}", err.trim());
}

/// Inputs no cleaning can save: a clear error that names the file, exit code 1.
#[test]
fn unusable_dirty_meshes_are_errors_that_name_the_file() {
    let fx = fixture();
    let dir = case_dir("errors");
    let good = dir.join("good.obj");
    io::save(&good, &fx.target).unwrap();
    let o = dir.join("out");
    // Every face degenerate (zero area): repeated indices and collinear corners.
    std::fs::write(
        dir.join("flat.obj"),
        "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 5 5 5\nf 1 2 3\nf 1 1 2\nf 2 3 3\n",
    )
    .unwrap();
    // Only degenerate and duplicate faces plus unreferenced vertices, in a glTF-free OFF.
    std::fs::write(
        dir.join("dups.off"),
        "OFF\n5 3 0\n0 0 0\n1 1 1\n2 2 2\n9 9 9\n-4 0 0\n3 0 1 2\n3 2 1 0\n3 0 0 1\n",
    )
    .unwrap();
    // Faces only on a single vertex position (all corners coincide).
    std::fs::write(
        dir.join("point.ply"),
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
         property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
         end_header\n1 1 1\n1 1 1\n1 1 1\n3 0 1 2\n",
    )
    .unwrap();
    for bad in ["flat.obj", "dups.off", "point.ply"] {
        let p = dir.join(bad);
        for (a, b) in [(&p, &good), (&good, &p)] {
            let err = failed(&register(a, b, &o));
            assert!(err.contains(bad), "{bad}: {err}");
            eprintln!("{bad}: {}", err.trim());
        }
    }
}
