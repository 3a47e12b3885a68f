//! File-level pipelines: what the CLI commands run.
use crate::common;

use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3};
use stablescore_apply::jobs::{Blend, Direction, InterpolateJob, RetopoJob, RigJob, TextureJob};
use stablescore_apply::preview::PreviewConfig;
use stablescore_apply::retopo::RetopoConfig;
use stablescore_apply::rig::{RigTransferConfig, joint_positions};
use stablescore_apply::texture::BakeConfig;
use stablescore_apply::{Correspondence, write_correspondence};
use stablescore_mesh::{Mesh, io};

fn deform(p: DVec3) -> DVec3 {
    // A known smooth deformation: anisotropic scale, then a gentle bend about y.
    let q = DVec3::new(1.2 * p.x, 0.9 * p.y, 1.1 * p.z);
    let r = DMat3::from_rotation_y(0.25 * q.z);
    r * DVec3::new(q.x, q.y, 0.0) + DVec3::new(0.0, 0.0, q.z)
}

struct Scene {
    _dir: tempfile::TempDir,
    root: PathBuf,
    source_glb: PathBuf,
    source_obj: PathBuf,
    target: PathBuf,
    registered: PathBuf,
    corr: PathBuf,
    corr_back: PathBuf,
    n_source: usize,
}

/// source.glb (rigged, textured arm), target.obj (a finer, deformed arm with its own
/// UVs and a gradient texture), and what `register` writes: registered.obj,
/// correspondence.txt, target_to_source.txt.
fn scene() -> Scene {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let source = common::rigged_arm(16, 8);
    let source_glb = root.join("source.glb");
    io::save(&source_glb, &source).unwrap();
    let source_obj = root.join("source.obj");
    io::save(
        &source_obj,
        &Mesh {
            skin: None,
            ..source.clone()
        },
    )
    .unwrap();

    let mut target = common::arm(32, 16);
    target.v = target.v.iter().map(|&p| deform(p)).collect();
    target.texture = Some(common::gradient(128));
    let target_path = root.join("target.obj");
    io::save(&target_path, &target).unwrap();

    let registered = Mesh {
        v: source.v.iter().map(|&p| deform(p)).collect(),
        ..source.clone()
    };
    let registered = Mesh {
        skin: None,
        texture: None,
        ..registered
    };
    let reg_dir = root.join("reg");
    std::fs::create_dir_all(&reg_dir).unwrap();
    let registered_path = reg_dir.join("registered.obj");
    io::save(&registered_path, &registered).unwrap();
    let corr = Correspondence::from_closest_points(&registered.v, &target).unwrap();
    let corr_path = reg_dir.join("correspondence.txt");
    write_correspondence(&corr_path, &corr, "source -> target").unwrap();
    let back = Correspondence::from_closest_points(&target.v, &registered).unwrap();
    let back_path = reg_dir.join("target_to_source.txt");
    write_correspondence(&back_path, &back, "target -> source").unwrap();
    Scene {
        _dir: dir,
        root,
        source_glb,
        source_obj,
        target: target_path,
        registered: registered_path,
        corr: corr_path,
        corr_back: back_path,
        n_source: source.v.len(),
    }
}

fn small_preview() -> Option<PreviewConfig> {
    Some(PreviewConfig {
        tile: 64,
        views: vec![(0.0, 10.0)],
        ..PreviewConfig::default()
    })
}

/// A texture job from the scene's GLB source to its target through `corr` into `out`,
/// baking `size` x `size` texels dilated by `dilate`, without vertex colours or preview.
fn texture_job(
    s: &Scene,
    corr: &Path,
    direction: Direction,
    out: &Path,
    size: u32,
    dilate: u32,
) -> TextureJob {
    TextureJob {
        inputs: Default::default(),
        source: s.source_glb.clone(),
        target: s.target.clone(),
        corr: corr.to_path_buf(),
        direction,
        out: out.to_path_buf(),
        bake: BakeConfig { size, dilate },
        vertex_colors: false,
        preview: None,
    }
}

fn assert_files(files: &[PathBuf]) {
    for f in files {
        assert!(f.exists(), "{} was not written", f.display());
    }
}

#[test]
fn retopo_job_writes_report_and_textured_export() {
    let s = scene();
    let out = s.root.join("retopo");
    // The GLB source has split seam vertices; the job welds it to the registered topology.
    let res = RetopoJob {
        inputs: Default::default(),
        registered: s.registered.clone(),
        source: s.source_glb.clone(),
        target: s.target.clone(),
        out: out.clone(),
        config: RetopoConfig {
            samples: 2000,
            ..RetopoConfig::default()
        },
    }
    .run()
    .unwrap();
    assert_files(&res.files);
    assert!(res.note.is_none());
    assert_eq!(res.report.n_vertices, s.n_source);
    // Registered vertices lie on (a finer tessellation of) the target's surface.
    assert!(
        res.report.chamfer_relative < 5e-3,
        "{}",
        res.report.to_table()
    );
    assert_eq!(res.report.flipped_faces, 0);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("retopo_report.json")).unwrap())
            .unwrap();
    assert_eq!(json["n_faces"].as_u64(), Some(res.report.n_faces as u64));
    let glb = io::load(&out.join("registered.glb")).unwrap();
    assert!(glb.texture.is_some());
    assert!(out.join("registered_textured_texture.png").exists());
}

#[test]
fn texture_jobs_bake_both_ways() {
    let s = scene();
    let out = s.root.join("tex");
    let res = TextureJob {
        preview: small_preview(),
        ..texture_job(&s, &s.corr, Direction::ToSource, &out, 128, 2)
    }
    .run()
    .unwrap();
    assert_files(&res.files);
    assert!(res.texels_covered > 0 && !res.vertex_colors);
    let baked = io::load(&out.join("source_textured.obj")).unwrap();
    assert_eq!(baked.texture.as_ref().unwrap().dimensions(), (128, 128));
    assert!(out.join("source_textured.glb").exists() && out.join("texture_preview.png").exists());
    // Both arms share the (u, v) parametrization, so the target's gradient comes
    // back as a gradient in the source atlas: red grows with u.
    let tex = baked.texture.as_ref().unwrap();
    let (left, right) = (tex.get_pixel(20, 64).0[0], tex.get_pixel(108, 64).0[0]);
    assert!(right as i32 - left as i32 > 100, "{left} {right}");

    let res = texture_job(&s, &s.corr_back, Direction::ToTarget, &out, 64, 2)
        .run()
        .unwrap();
    assert_files(&res.files);
    assert!(out.join("target_textured.glb").exists());
}

#[test]
fn texture_job_errors_name_the_files() {
    let s = scene();
    let out = s.root.join("tex_err");
    let job = |corr: &Path, direction, target: &Path, vertex_colors| TextureJob {
        target: target.to_path_buf(),
        vertex_colors,
        ..texture_job(&s, corr, direction, &out, 32, 1)
    };
    // The wrong correspondence file for the direction.
    let e = job(&s.corr, Direction::ToTarget, &s.target, false)
        .run()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("correspondence.txt") && e.contains("to-target"),
        "{e}"
    );
    // A target without UVs.
    let bare = s.root.join("bare.obj");
    let t = io::load(&s.target).unwrap();
    io::save(&bare, &Mesh::new(t.v.clone(), t.f.clone())).unwrap();
    let e = job(&s.corr_back, Direction::ToTarget, &bare, false)
        .run()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bare.obj") && e.contains("UV") && e.contains("--vertex-colors"),
        "{e}"
    );
    // ... which --vertex-colors turns into per-vertex colours.
    let res = job(&s.corr_back, Direction::ToTarget, &bare, true)
        .run()
        .unwrap();
    assert!(res.vertex_colors);
    let colored = io::load(&out.join("target_colored.ply")).unwrap();
    assert_eq!(colored.color.as_ref().unwrap().len(), t.v.len());
    // A donor without texture or colours.
    let e = job(&s.corr, Direction::ToSource, &bare, false)
        .run()
        .unwrap_err()
        .to_string();
    assert!(e.contains("bare.obj") && e.contains("no texture"), "{e}");
    // A malformed correspondence file.
    let bad = s.root.join("broken.txt");
    std::fs::write(&bad, "# header\n0 0.5 0.5\n").unwrap();
    let e = job(&bad, Direction::ToSource, &s.target, false)
        .run()
        .unwrap_err()
        .to_string();
    assert!(e.contains("broken.txt") && e.contains("line 2"), "{e}");
}

#[test]
fn rig_job_writes_rigged_glbs() {
    let s = scene();
    let out = s.root.join("rig");
    let res = RigJob {
        inputs: Default::default(),
        source: s.source_glb.clone(),
        registered: s.registered.clone(),
        target: Some(s.target.clone()),
        corr_back: Some(s.corr_back.clone()),
        out: out.clone(),
        config: RigTransferConfig::default(),
        preview: small_preview(),
    }
    .run()
    .unwrap();
    assert_files(&res.files);
    let reg = io::load(&out.join("registered_rigged.glb")).unwrap();
    let tgt = io::load(&out.join("target_rigged.glb")).unwrap();
    let (rs, ts) = (reg.skin.as_ref().unwrap(), tgt.skin.as_ref().unwrap());
    assert_eq!(rs.joint_names, ts.joint_names);
    // The skeleton follows the deformation: the wrist sits on the deformed axis.
    let wrist = joint_positions(rs)[2];
    let want = deform(DVec3::new(0.0, 0.0, common::LENGTH));
    assert!((wrist - want).length() < 0.05, "{wrist} vs {want}");
    assert!((joint_positions(ts)[2] - wrist).length() < 1e-5);
    assert_eq!(res.joints.len(), 3);
    assert_eq!(res.target_vertices, Some(common::arm(32, 16).v.len()));
    assert!(out.join("rig_report.json").exists() && out.join("rig_preview.png").exists());
}

#[test]
fn rig_job_errors() {
    let s = scene();
    let job = |source: &Path, target: Option<PathBuf>, corr_back: Option<PathBuf>| RigJob {
        inputs: Default::default(),
        source: source.to_path_buf(),
        registered: s.registered.clone(),
        target,
        corr_back,
        out: s.root.join("rig_err"),
        config: RigTransferConfig::default(),
        preview: None,
    };
    let e = job(&s.source_obj, None, None)
        .run()
        .unwrap_err()
        .to_string();
    assert!(e.contains("source.obj") && e.contains("no skin"), "{e}");
    let e = job(&s.source_glb, Some(s.target.clone()), None)
        .run()
        .unwrap_err()
        .to_string();
    assert!(e.contains("--corr-back"), "{e}");
    // target_to_source.txt must have one line per target vertex.
    let e = job(&s.source_glb, Some(s.target.clone()), Some(s.corr.clone()))
        .run()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("correspondence.txt") && e.contains("vertices"),
        "{e}"
    );
}

#[test]
fn interpolate_job_writes_frames_and_single_blends() {
    let s = scene();
    let a = io::load(&s.registered).unwrap();
    let b = Mesh {
        v: a.v
            .iter()
            .map(|p| DVec3::new(p.x * 0.5, p.y + 0.3, p.z))
            .collect(),
        ..a.clone()
    };
    let b_path = s.root.join("b.obj");
    io::save(&b_path, &b).unwrap();
    let out = s.root.join("interp");
    let res = InterpolateJob {
        inputs: Default::default(),
        a: s.registered.clone(),
        b: b_path.clone(),
        out: out.clone(),
        blend: Blend::Frames(3),
        preview: small_preview(),
    }
    .run()
    .unwrap();
    assert_files(&res.files);
    assert_eq!(res.times, [0.0, 0.5, 1.0]);
    assert_eq!(io::load(&out.join("frame_000.obj")).unwrap().v, a.v);
    assert_eq!(io::load(&out.join("frame_002.obj")).unwrap().v, b.v);
    let res = InterpolateJob {
        inputs: Default::default(),
        a: s.registered.clone(),
        b: b_path.clone(),
        out: out.clone(),
        blend: Blend::At(0.5),
        preview: None,
    }
    .run()
    .unwrap();
    assert_files(&res.files);
    let mid = io::load(&out.join("blend_t0.500.obj")).unwrap();
    for i in 0..a.v.len() {
        assert_eq!(mid.v[i], (a.v[i] + b.v[i]) / 2.0);
    }
    let e = InterpolateJob {
        inputs: Default::default(),
        a: s.registered.clone(),
        b: s.target.clone(),
        out: out.clone(),
        blend: Blend::At(0.5),
        preview: None,
    }
    .run()
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("registered.obj") && e.contains("target.obj") && e.contains("vertices"),
        "{e}"
    );
    let e = InterpolateJob {
        inputs: Default::default(),
        a: s.registered.clone(),
        b: b_path,
        out,
        blend: Blend::At(1.5),
        preview: None,
    }
    .run()
    .unwrap_err()
    .to_string();
    assert!(e.contains("--t"), "{e}");
}
