//! End-to-end tests of the applications on a template-made character: `gen-pairs
//! --character` (textured, skinned `source_character.glb`), a short `register`, then
//! `transfer texture` (to the target) and `transfer rig`, through the binary. Every GLB
//! written is re-imported. Needs the template assets (fetched once, then cached).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::common;
use common::{fresh_tmp_dir, gen_character_pair, ok, read_json, run, s};

use glam::{DMat3, DMat4, DVec3};
use stablescore_apply::rig::{pose_with_rotations, rest_world, skin_vertices};
use stablescore_apply::texture::rasterize_uv;
use stablescore_apply::{Correspondence, write_correspondence};
use stablescore_data_gen::pairs::PairsIndex;
use stablescore_data_gen::{CharacterConfig, TemplateModel, ensure_assets, template_character};
use stablescore_mesh::{Mesh, Skin, io};

const TEXTURE: u32 = 512;
const TILE: u32 = 128;

/// One iso pair with `--character` and its 100-iteration geometry-only registration,
/// made once for all tests of this file.
struct Fixture {
    pair: PathBuf,
    reg: PathBuf,
    index: PairsIndex,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = fresh_tmp_dir("cli_apply");
        let pairs = root.join("pairs");
        let pair = gen_character_pair(&pairs, &TEXTURE.to_string());
        let reg = root.join("reg");
        ok(&run(&[
            "register",
            s(&pair.join("source.obj")),
            s(&pair.join("target.obj")),
            "--out",
            s(&reg),
            "--guidance",
            "none",
            "--iters",
            "100",
            "--quiet",
        ]));
        let index: PairsIndex = read_json(&pairs.join("pairs.json"));
        Fixture { pair, reg, index }
    })
}

fn model() -> &'static TemplateModel {
    static M: OnceLock<TemplateModel> = OnceLock::new();
    M.get_or_init(|| TemplateModel::load_from(&ensure_assets().expect("assets")).expect("model"))
}

/// The character data_gen makes for the fixture pair's recorded source (or `target`) shape
/// and pose, with the Mixamo rig and a `texture_size` texture.
fn recorded_character(target: bool, texture_size: u32) -> Mesh {
    let rec = &fixture().index.pairs[0];
    let (shape, pose) = if target {
        (&rec.target_shape, &rec.target_pose)
    } else {
        (&rec.source_shape, &rec.source_pose)
    };
    let m = model();
    template_character(
        m,
        shape,
        &m.mixamo,
        &CharacterConfig {
            pose: Some(pose.clone()),
            texture_size,
            ..CharacterConfig::default()
        },
    )
    .unwrap()
}

fn max_dist(a: &[DVec3], b: &[DVec3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| p.distance(*q))
        .fold(0.0, f64::max)
}

fn mean_dist(a: &[DVec3], b: &[DVec3]) -> f64 {
    a.iter().zip(b).map(|(p, q)| p.distance(*q)).sum::<f64>() / a.len().max(1) as f64
}

fn png_size(path: &Path) -> (u32, u32) {
    image::image_dimensions(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn skin_of(mesh: &Mesh, what: &str) -> Skin {
    mesh.skin
        .clone()
        .unwrap_or_else(|| panic!("{what} has no skin after re-import"))
}

/// The first `n` vertices of a re-imported GLB (seam copies come after them).
fn head(mesh: &Mesh, n: usize) -> &[DVec3] {
    assert!(mesh.v.len() >= n, "{} < {n} vertices", mesh.v.len());
    &mesh.v[..n]
}

/// `transfer texture` from the fixture's character to its target through `corr` into
/// `out` (a `TEXTURE`-sized bake) with `extra` arguments; must succeed. Returns stdout.
fn transfer_texture(corr: &Path, out: &Path, extra: &[&str]) -> String {
    let fx = fixture();
    let (character, target) = (
        fx.pair.join("source_character.glb"),
        fx.pair.join("target.obj"),
    );
    let size = TEXTURE.to_string();
    let mut args = vec!["transfer", "texture", "--source", s(&character)];
    args.extend(["--target", s(&target), "--corr", s(corr)]);
    args.extend(["--direction", "to-target", "--out", s(out), "--size", &size]);
    args.extend_from_slice(extra);
    ok(&run(&args))
}

/// `transfer rig --source SOURCE --registered REGISTERED --out OUT` (more may follow).
fn rig_args<'a>(source: &'a Path, registered: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "transfer",
        "rig",
        "--source",
        s(source),
        "--registered",
        s(registered),
        "--out",
        s(out),
    ]
}

/// `transfer retopo` of `registered` with `source`'s appearance onto the fixture's
/// target into `out` (5000 samples); must succeed. Returns stdout.
fn retopo(registered: &Path, source: &Path, out: &Path) -> String {
    let target = fixture().pair.join("target.obj");
    ok(&run(&[
        "transfer",
        "retopo",
        "--registered",
        s(registered),
        "--source",
        s(source),
        "--target",
        s(&target),
        "--out",
        s(out),
        "--samples",
        "5000",
    ]))
}

/// Writes the identity correspondence of `mesh` (the ground truth of a pair that shares
/// the template's topology) to `path`, which it returns.
fn write_identity(path: &Path, mesh: &Mesh) -> PathBuf {
    write_correspondence(path, &Correspondence::identity(mesh), "# ground truth").unwrap();
    path.to_path_buf()
}

#[test]
fn source_character_glb_matches_source_obj_and_round_trips() {
    let fx = fixture();
    let source = io::load(&fx.pair.join("source.obj")).unwrap();
    let c = io::load(&fx.pair.join("source_character.glb")).unwrap();
    let n = source.v.len();
    assert!(max_dist(head(&c, n), &source.v) < 1e-5);
    assert_eq!(c.f.len(), source.f.len());
    assert!(c.uv.is_some() && c.f_uv.is_some());
    assert_eq!(c.texture.as_ref().unwrap().dimensions(), (TEXTURE, TEXTURE));
    let skin = skin_of(&c, "source_character.glb");
    assert_eq!(skin.joint_names.len(), 52);
    assert!(skin.joint_names.iter().all(|j| j.starts_with("mixamorig:")));
    for (i, w) in skin.weights.iter().enumerate() {
        let t: f32 = w.iter().sum();
        assert!((t - 1.0).abs() < 1e-4, "vertex {i}: weights sum to {t}");
    }
    // Bound in the source pose: rest-pose skinning leaves the body where it is.
    let back = skin_vertices(&c.v, &skin, &rest_world(&skin));
    assert!(max_dist(&back, &c.v) < 1e-5);
    // It is the character data_gen makes for the recorded shape and pose.
    let want = recorded_character(false, TEXTURE);
    assert_eq!(
        c.texture.as_ref().unwrap().as_raw(),
        want.texture.as_ref().unwrap().as_raw()
    );
}

#[test]
fn texture_transfer_to_the_target_on_a_template_character() {
    let fx = fixture();
    let out = fx.reg.join("texture");
    let tile = TILE.to_string();
    let stdout = transfer_texture(
        &fx.reg.join("target_to_source.txt"),
        &out,
        &["--preview-size", &tile],
    );
    assert!(stdout.contains("baked"), "{stdout}");
    let target = io::load(&fx.pair.join("target.obj")).unwrap();
    for f in [
        "target_textured.obj",
        "target_textured.mtl",
        "target_textured_texture.png",
        "target_textured.glb",
        "texture_preview.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // Re-imports: the target's geometry and UVs with the baked texture.
    for f in ["target_textured.glb", "target_textured.obj"] {
        let m = io::load(&out.join(f)).unwrap();
        assert!(max_dist(head(&m, target.v.len()), &target.v) < 1e-5, "{f}");
        assert_eq!(m.f.len(), target.f.len(), "{f}");
        assert!(m.uv.is_some(), "{f}");
        assert_eq!(
            m.texture.as_ref().map(|t| t.dimensions()),
            Some((TEXTURE, TEXTURE)),
            "{f}"
        );
    }
    // donor | result, front and back rows.
    assert_eq!(
        png_size(&out.join("texture_preview.png")),
        (2 * TILE, 2 * TILE)
    );

    // With the true correspondence (the pair shares the template topology and UVs: target
    // vertex i is source vertex i), the baked texture reproduces the source's texture.
    let identity = write_identity(&fx.reg.join("identity.txt"), &target);
    let exact = fx.reg.join("texture_gt");
    transfer_texture(&identity, &exact, &["--no-preview"]);
    let baked = io::load(&exact.join("target_textured.glb")).unwrap();
    let source = io::load(&fx.pair.join("source_character.glb")).unwrap();
    let (a, b) = (baked.texture.unwrap(), source.texture.unwrap());
    // Texels inside the target's UV triangles (the rest is padding / mean colour).
    let covered: Vec<usize> = rasterize_uv(
        target.uv.as_ref().unwrap(),
        target.f_uv.as_ref().unwrap(),
        TEXTURE,
        TEXTURE,
    )
    .face
    .iter()
    .enumerate()
    .filter(|(_, f)| **f != u32::MAX)
    .map(|(i, _)| i)
    .collect();
    assert!(covered.len() > (TEXTURE * TEXTURE / 3) as usize);
    let agreement = |x: &image::RgbaImage| {
        let (px, pb) = (x.as_raw(), b.as_raw());
        covered
            .iter()
            .filter(|&&i| (0..3).all(|k| px[4 * i + k].abs_diff(pb[4 * i + k]) <= 2))
            .count() as f64
            / covered.len() as f64
    };
    let frac = agreement(&a);
    eprintln!(
        "ground-truth bake: {:.2}% of covered texels within 2 levels",
        100.0 * frac
    );
    assert!(
        frac > 0.97,
        "only {frac} of the texels reproduce the source texture"
    );
    // Through the 100-iteration geometry-only registration: reported, not a target.
    let regbake = io::load(&out.join("target_textured.glb"))
        .unwrap()
        .texture
        .unwrap();
    eprintln!(
        "registered bake: {:.2}% of covered texels within 2 levels",
        100.0 * agreement(&regbake)
    );
}

/// Rotate joint `j` by `r` about its own origin; the hand-computed LBS of `v`: vertices
/// move by `M = W_j R W_j^{-1}` for the weight on `j`'s subtree and stay for the rest.
fn hand_pose(skin: &Skin, v: &[DVec3], j: usize, r: DMat3) -> Vec<DVec3> {
    let w = rest_world(skin);
    let m = w[j] * DMat4::from_mat3(r) * w[j].inverse();
    let in_subtree = |mut k: usize| loop {
        if k == j {
            return true;
        }
        match skin.parents[k] {
            Some(p) => k = p,
            None => return false,
        }
    };
    v.iter()
        .enumerate()
        .map(|(i, &p)| {
            let mut moved = 0.0;
            for k in 0..4 {
                if in_subtree(skin.joints[i][k] as usize) {
                    moved += f64::from(skin.weights[i][k]);
                }
            }
            p * (1.0 - moved) + m.transform_point3(p) * moved
        })
        .collect()
}

#[test]
fn rig_transfer_on_a_template_character() {
    let fx = fixture();
    let out = fx.reg.join("rig");
    let tile = TILE.to_string();
    let (character, registered, target) = (
        fx.pair.join("source_character.glb"),
        fx.reg.join("registered.obj"),
        fx.pair.join("target.obj"),
    );
    let mut args = rig_args(&character, &registered, &out);
    let corr_back = fx.reg.join("target_to_source.txt");
    args.extend(["--target", s(&target), "--corr-back", s(&corr_back)]);
    args.extend(["--preview-size", &tile]);
    let stdout = ok(&run(&args));
    assert!(stdout.contains("mixamorig:LeftForeArm"), "{stdout}");
    for f in [
        "registered_rigged.glb",
        "target_rigged.glb",
        "rig_report.json",
        "rig_preview.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // source | registered | target, front and back rows.
    assert_eq!(png_size(&out.join("rig_preview.png")), (3 * TILE, 2 * TILE));
    let report: serde_json::Value = read_json(&out.join("rig_report.json"));
    assert_eq!(report["joints"].as_array().map(Vec::len), Some(52));

    let registered = io::load(&fx.reg.join("registered.obj")).unwrap();
    let target = io::load(&fx.pair.join("target.obj")).unwrap();
    let source_skin = skin_of(
        &io::load(&fx.pair.join("source_character.glb")).unwrap(),
        "source_character.glb",
    );
    for (f, shape) in [
        ("registered_rigged.glb", &registered),
        ("target_rigged.glb", &target),
    ] {
        let m = io::load(&out.join(f)).unwrap();
        let n = shape.v.len();
        assert!(max_dist(head(&m, n), &shape.v) < 1e-5, "{f}: positions");
        assert!(m.uv.is_some(), "{f}: UVs");
        let skin = skin_of(&m, f);
        assert_eq!(skin.joint_names, source_skin.joint_names, "{f}");
        assert_eq!(skin.parents, source_skin.parents, "{f}");
        for (i, w) in skin.weights.iter().enumerate().take(n) {
            let t: f32 = w.iter().sum();
            assert!((t - 1.0).abs() < 1e-4, "{f}: vertex {i} weights sum to {t}");
        }
        // Bind pose is the mesh itself.
        let rest = skin_vertices(head(&m, n), &skin, &rest_world(&skin));
        assert!(max_dist(&rest, head(&m, n)) < 1e-6, "{f}: bind pose");
        // Posing one joint (left forearm, 60 degrees about its X axis) is the
        // hand-computed LBS, and it really moves the forearm.
        let j = skin
            .joint_names
            .iter()
            .position(|x| x == "mixamorig:LeftForeArm")
            .unwrap();
        let r = DMat3::from_rotation_x(60f64.to_radians());
        let posed = pose_with_rotations(&skin, &[(j, r)]).unwrap();
        let got = skin_vertices(head(&m, n), &skin, &posed);
        let want = hand_pose(&skin, head(&m, n), j, r);
        let err = max_dist(&got, &want);
        assert!(
            err < 1e-6,
            "{f}: posed LBS differs from the hand computation by {err}"
        );
        assert!(max_dist(&got, head(&m, n)) > 0.1, "{f}: the forearm moved");
    }
}

#[test]
fn rig_transfer_through_the_true_map_recovers_the_target_skeleton() {
    let fx = fixture();
    // The target shares the source's topology: rig it as if it were the registration.
    let target_path = fx.pair.join("target.obj");
    let target = io::load(&target_path).unwrap();
    let identity = write_identity(&fx.reg.join("identity_rig.txt"), &target);
    let out = fx.reg.join("rig_gt");
    let character = fx.pair.join("source_character.glb");
    let mut args = rig_args(&character, &target_path, &out);
    args.extend(["--target", s(&target_path), "--corr-back", s(&identity)]);
    args.push("--no-preview");
    ok(&run(&args));
    let rigged = io::load(&out.join("target_rigged.glb")).unwrap();
    let skin = skin_of(&rigged, "target_rigged.glb");
    // The true target skeleton: the same rig bound in the target's shape and pose.
    let truth = recorded_character(true, 16);
    let true_skin = truth.skin.as_ref().unwrap();
    let joints = |s: &Skin| -> Vec<DVec3> {
        rest_world(s)
            .iter()
            .map(|w| w.transform_point3(DVec3::ZERO))
            .collect()
    };
    let source = io::load(&fx.pair.join("source_character.glb")).unwrap();
    let source_skin = skin_of(&source, "source_character.glb");
    let (refit, want, before) = (joints(&skin), joints(true_skin), joints(&source_skin));
    let (err, moved) = (mean_dist(&refit, &want), mean_dist(&before, &want));
    eprintln!("refit joints: mean error {err:.4} m (source joints were {moved:.4} m away)");
    assert!(moved > 0.05, "the target pose differs from the source's");
    assert!(err < 0.2 * moved && err < 0.02, "mean joint error {err} m");

    // Posing the transferred rig with the source's joint matrices brings the target body
    // back onto the source body (LBS of a known pose: target pose -> source pose).
    let n = target.v.len();
    let back = skin_vertices(head(&rigged, n), &skin, &rest_world(&source_skin));
    let source_v = head(&source, n);
    let (after, start) = (mean_dist(&back, source_v), mean_dist(&target.v, source_v));
    eprintln!("posed back onto the source: mean {after:.4} m (from {start:.4} m)");
    assert!(
        after < 0.15 * start && after < 0.02,
        "mean {after} m from the source"
    );
}

#[test]
fn rig_transfer_from_a_source_without_skin_says_the_skin_is_missing() {
    let fx = fixture();
    let out = run(&rig_args(
        &fx.pair.join("source.obj"),
        &fx.reg.join("registered.obj"),
        &fx.reg.join("rig_bad"),
    ));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("source.obj"), "{err}");
    assert!(err.contains("no skin"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// `demo` writes the textured, skinned source and runs both applications on it (a short
/// registration is enough for the files; `--remesh` bakes vertex colours instead).
#[test]
fn demo_writes_the_character_and_the_application_outputs() {
    let root = fresh_tmp_dir("cli_apply_demo");
    for remesh in [false, true] {
        let out = root.join(if remesh { "remesh" } else { "plain" });
        let mut args = vec!["demo", "--out", s(&out), "--iters", "20", "--quiet"];
        if remesh {
            args.push("--remesh");
        }
        let stdout = ok(&run(&args));
        assert!(stdout.contains("texture transfer:"), "{stdout}");
        assert!(stdout.contains("rig transfer: 52 joints"), "{stdout}");
        let source = io::load(&out.join("source.obj")).unwrap();
        let target = io::load(&out.join("target.obj")).unwrap();
        let c = io::load(&out.join("source_character.glb")).unwrap();
        assert!(max_dist(head(&c, source.v.len()), &source.v) < 1e-5);
        assert_eq!(
            c.texture.as_ref().map(|t| t.dimensions()),
            Some((1024, 1024))
        );
        assert_eq!(skin_of(&c, "source_character.glb").joint_names.len(), 52);
        let tex = out.join("texture");
        if remesh {
            let m = io::load(&tex.join("target_colored.ply")).unwrap();
            assert_eq!(m.v.len(), target.v.len());
            assert_eq!(m.color.as_ref().map(Vec::len), Some(target.v.len()));
        } else {
            let m = io::load(&tex.join("target_textured.glb")).unwrap();
            assert!(max_dist(head(&m, target.v.len()), &target.v) < 1e-5);
            assert_eq!(
                m.texture.as_ref().map(|t| t.dimensions()),
                Some((1024, 1024))
            );
        }
        assert_eq!(png_size(&tex.join("texture_preview.png")), (768, 768));
        let rig = out.join("rig");
        for f in ["registered_rigged.glb", "target_rigged.glb"] {
            let m = io::load(&rig.join(f)).unwrap();
            assert_eq!(skin_of(&m, f).joint_names.len(), 52, "{f}");
        }
        let t = io::load(&rig.join("target_rigged.glb")).unwrap();
        assert!(max_dist(head(&t, target.v.len()), &target.v) < 1e-5);
        assert_eq!(png_size(&rig.join("rig_preview.png")), (3 * 384, 768));
    }
}

#[test]
fn retopo_and_interpolation_on_a_template_character() {
    let fx = fixture();
    let out = fx.reg.parent().unwrap().join("retopo");
    let text = retopo(
        &fx.reg.join("registered.obj"),
        &fx.pair.join("source_character.glb"),
        &out,
    );
    assert!(!text.is_empty());
    // The re-export carries the source's topology, UVs and texture on the registered shape.
    let glb = io::load(&out.join("registered.glb")).unwrap();
    let reg = io::load(&fx.reg.join("registered.obj")).unwrap();
    assert_eq!(glb.f.len(), reg.f.len());
    assert!(max_dist(head(&glb, reg.v.len()), &reg.v) < 1e-4);
    assert!(glb.uv.is_some() && glb.texture.is_some());
    let report: serde_json::Value = read_json(&out.join("retopo_report.json"));
    // Even a short registration lies much closer to the target than the source itself.
    let rel = report["chamfer_relative"].as_f64().unwrap();
    let base = fx.reg.parent().unwrap().join("retopo_unregistered");
    retopo(
        &fx.pair.join("source.obj"),
        &fx.pair.join("source.obj"),
        &base,
    );
    let unreg: serde_json::Value = read_json(&base.join("retopo_report.json"));
    let rel0 = unreg["chamfer_relative"].as_f64().unwrap();
    assert!(
        rel > 0.0 && rel < 0.75 * rel0,
        "chamfer / diagonal {rel} vs unregistered {rel0}"
    );
    assert!(report["flipped_fraction"].as_f64().unwrap() < 0.5);

    // Interpolation from the source (t = 0) to its registration (t = 1).
    let frames = fx.reg.parent().unwrap().join("interp");
    ok(&run(&[
        "interpolate",
        "--a",
        s(&fx.pair.join("source.obj")),
        "--b",
        s(&fx.reg.join("registered.obj")),
        "--out",
        s(&frames),
        "--frames",
        "3",
        "--preview-size",
        "96",
    ]));
    let source = io::load(&fx.pair.join("source.obj")).unwrap();
    let f0 = io::load(&frames.join("frame_000.obj")).unwrap();
    let f1 = io::load(&frames.join("frame_001.obj")).unwrap();
    let f2 = io::load(&frames.join("frame_002.obj")).unwrap();
    assert!(max_dist(&f0.v, &source.v) < 1e-5);
    assert!(max_dist(&f2.v, &reg.v) < 1e-5);
    let mid: Vec<DVec3> = source
        .v
        .iter()
        .zip(&reg.v)
        .map(|(a, b)| 0.5 * (*a + *b))
        .collect();
    assert!(max_dist(&f1.v, &mid) < 1e-5);
    let (w, h) = png_size(&frames.join("interpolation_preview.png"));
    assert_eq!((w, h), (3 * 96, 2 * 96));
}
