//! Textured, skinned template characters (need the template assets, see template.rs).

use std::sync::OnceLock;

use glam::{DMat4, DVec3};
use stablescore_apply::rig::{rest_world, skin_vertices};
use stablescore_data_gen::character::{
    CharacterConfig, joint_motions, region_colors, template_character,
};
use stablescore_data_gen::pose::Pose;
use stablescore_data_gen::rig::SkinWeights;
use stablescore_data_gen::shape::{ARCHETYPES, ShapeParams};
use stablescore_data_gen::{TemplateModel, ensure_assets};
use stablescore_mesh::Mesh;

fn model() -> &'static TemplateModel {
    static M: OnceLock<TemplateModel> = OnceLock::new();
    M.get_or_init(|| {
        let paths = ensure_assets().expect("assets (run scripts/fetch_assets.sh)");
        TemplateModel::load_from(&paths).expect("load template")
    })
}

fn max_dist(a: &[DVec3], b: &[DVec3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| p.distance(*q))
        .fold(0.0, f64::max)
}

/// A pose that bends elbows, knees and the spine clearly.
fn bent_pose() -> Pose {
    use rand::SeedableRng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    Pose::sample(&mut rng, &Default::default())
}

fn small(pose: Option<Pose>) -> CharacterConfig {
    CharacterConfig {
        pose,
        texture_size: 512,
        checker_cells: 32,
        ..CharacterConfig::default()
    }
}

/// The average body as a character on the Mixamo rig.
fn default_mixamo_character(cfg: &CharacterConfig) -> anyhow::Result<Mesh> {
    let m = model();
    template_character(m, &ShapeParams::default(), &m.mixamo, cfg)
}

#[test]
fn rest_character_carries_uvs_texture_and_a_normalised_skin() {
    let m = model();
    let shape = ShapeParams::default();
    let c = template_character(m, &shape, &m.mixamo, &small(None)).unwrap();
    let plain = m.skinned_rest_mesh(&shape, &m.mixamo);
    assert_eq!(c.v, plain.v);
    assert_eq!(c.f, m.faces);
    let (uv, f_uv) = m.uv.as_ref().unwrap();
    assert_eq!(c.uv.as_ref(), Some(uv));
    assert_eq!(c.f_uv.as_ref(), Some(f_uv));
    let skin = c.skin.as_ref().unwrap();
    assert_eq!(skin.joint_names.len(), 52);
    assert_eq!(skin.weights.len(), c.v.len());
    for (i, w) in skin.weights.iter().enumerate() {
        let s: f32 = w.iter().sum();
        assert!((s - 1.0).abs() < 1e-5, "vertex {i}: weights sum to {s}");
    }
    // Rest pose: the skin's inverse binds are the rest skin's.
    assert_eq!(skin.inverse_bind, plain.skin.as_ref().unwrap().inverse_bind);

    // Faces whose corners share a region colour: the texel at the UV centroid has that
    // colour, or that colour times the checker's dark factor.
    let tex = c.texture.as_ref().unwrap();
    assert_eq!(tex.dimensions(), (512, 512));
    let colors = region_colors(skin);
    let (mut checked, mut matched) = (0usize, 0usize);
    for (t, tu) in c.f.iter().zip(f_uv).step_by(7) {
        let col = colors[t[0] as usize];
        if t.iter().any(|&k| colors[k as usize] != col) {
            continue;
        }
        let p = (uv[tu[0] as usize] + uv[tu[1] as usize] + uv[tu[2] as usize]) / 3.0;
        let (x, y) = ((p.x * 512.0) as u32, ((1.0 - p.y) * 512.0) as u32);
        let got = tex.get_pixel(x.min(511), y.min(511)).0;
        let dark = col.map(|v| (f32::from(v) * 0.55).round() as u8);
        checked += 1;
        if got[..3] == col || got[..3] == dark {
            matched += 1;
        }
    }
    assert!(checked > 2000, "{checked}");
    // A centroid texel can belong to a neighbouring tiny UV triangle; nearly all match.
    assert!(
        matched as f64 > 0.97 * checked as f64,
        "{matched} / {checked} centroid texels have their region colour"
    );
    // Every region colour is present in the texture.
    let present: std::collections::HashSet<[u8; 3]> = tex
        .pixels()
        .map(|p| [p.0[0], p.0[1], p.0[2]])
        .filter(|c| colors.contains(c))
        .collect();
    assert_eq!(present.len(), 10);
}

#[test]
fn posed_character_matches_the_template_mesh_and_binds_to_it() {
    let m = model();
    let shape = ShapeParams::default();
    let pose = bent_pose();
    let posed_mesh = m.mesh(&shape, &pose);
    for rig in [&m.rig, &m.mixamo] {
        let c = template_character(m, &shape, rig, &small(Some(pose.clone()))).unwrap();
        assert_eq!(c.v, posed_mesh.v, "rig {}", rig.name);
        // Bind pose = this mesh: rest-pose skinning leaves it in place.
        let skin = c.skin.as_ref().unwrap();
        let back = skin_vertices(&c.v, skin, &rest_world(skin));
        assert!(max_dist(&back, &c.v) < 1e-5);
    }
    // Default rig: posing the rest character's skin with G_j = D_j W_j is exactly the
    // template's own skinning with the same four influences per vertex.
    let rest = template_character(m, &shape, &m.rig, &small(None)).unwrap();
    let posed = template_character(m, &shape, &m.rig, &small(Some(pose.clone()))).unwrap();
    let inst = m.instance(&shape, &pose);
    let rest_skin = rest.skin.as_ref().unwrap();
    let g: Vec<DMat4> = rest_world(rest_skin)
        .iter()
        .zip(&inst.deformations)
        .map(|(w, d)| glam::Mat4::from(*d).as_dmat4() * *w)
        .collect();
    let lbs = skin_vertices(&rest.v, rest_skin, &g);
    let mut top4 = m.rig.clone();
    let (joints, weights) = m.rig.weights.top4();
    top4.weights = SkinWeights {
        offsets: (0..=joints.len() as u32).map(|i| 4 * i).collect(),
        bone: joints.iter().flatten().copied().collect(),
        weight: weights.iter().flatten().copied().collect(),
    };
    let rest_f32: Vec<glam::Vec3> = rest.v.iter().map(|p| p.as_vec3()).collect();
    let want: Vec<DVec3> = top4
        .skin(&rest_f32, &inst.deformations)
        .iter()
        .map(|p| p.as_dvec3())
        .collect();
    let d = max_dist(&lbs, &want);
    assert!(
        d < 1e-4,
        "glTF-convention LBS differs from the rig's by {d} m"
    );
    assert!(max_dist(&lbs, &rest.v) > 0.1, "the pose moves the body");
    // The posed character's joints are the rest joints moved by their bones.
    let posed_joints: Vec<DVec3> = rest_world(posed.skin.as_ref().unwrap())
        .iter()
        .map(|w| w.transform_point3(DVec3::ZERO))
        .collect();
    let want: Vec<DVec3> = g.iter().map(|w| w.transform_point3(DVec3::ZERO)).collect();
    assert!(max_dist(&posed_joints, &want) < 1e-5);
}

#[test]
fn mixamo_joints_follow_the_posed_body() {
    let m = model();
    let pose = bent_pose();
    use rand::SeedableRng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let obese = ShapeParams::sample_archetype(&mut rng, ARCHETYPES[2]);
    for shape in [ShapeParams::default(), obese] {
        let base = m.shaped_base(&shape);
        let inst = m.instance(&shape, &pose);
        let mix = m.mixamo.skeleton(&base);
        let heads: Vec<DVec3> = mix.heads.iter().map(|h| h.as_dvec3()).collect();
        let t = joint_motions(m, &m.mixamo, &inst.deformations, &heads).unwrap();
        // Matching joints of the two rigs: their rest distance is kept within 5 mm after
        // posing and their rotations agree within 15 degrees (both follow the same limb).
        let mut worst = 0.0f64;
        for (mixamo, default) in [
            ("mixamorig:LeftForeArm", "lowerarm01.L"),
            ("mixamorig:RightForeArm", "lowerarm01.R"),
            ("mixamorig:LeftHand", "wrist.L"),
            ("mixamorig:RightHand", "wrist.R"),
            ("mixamorig:LeftLeg", "lowerleg01.L"),
            ("mixamorig:RightLeg", "lowerleg01.R"),
            ("mixamorig:LeftFoot", "foot.L"),
            ("mixamorig:Head", "head"),
        ] {
            let j = m.mixamo.bone(mixamo).expect(mixamo);
            let b = m.rig.bone(default).expect(default);
            let rest_gap = heads[j].distance(inst.skeleton.heads[b].as_dvec3());
            let posed_j = t[j].transform_point3(heads[j]);
            let posed_b = inst.deformations[b]
                .transform_point3(inst.skeleton.heads[b])
                .as_dvec3();
            let gap = posed_j.distance(posed_b);
            assert!(
                gap < rest_gap + 0.005,
                "{mixamo}: {gap} m from {default} posed, {rest_gap} m at rest"
            );
            let qj = glam::DQuat::from_mat4(&t[j]).normalize();
            let qb = glam::DQuat::from_mat4(&glam::Mat4::from(inst.deformations[b]).as_dmat4())
                .normalize();
            let angle = qj.angle_between(qb).to_degrees();
            assert!(
                angle < 15.0,
                "{mixamo} turns {angle} degrees away from {default}"
            );
            eprintln!("{mixamo}: rest gap {rest_gap:.4}, posed gap {gap:.4}, {angle:.1} deg");
            worst = worst.max(gap - rest_gap);
        }
        eprintln!("worst joint gap growth: {worst:.4} m");
    }
}

#[test]
fn glb_round_trip_keeps_uvs_texture_and_skin() {
    let c = default_mixamo_character(&small(Some(bent_pose()))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("character.glb");
    stablescore_mesh::io::save(&path, &c).unwrap();
    let back: Mesh = stablescore_mesh::io::load(&path).unwrap();
    let n = c.v.len();
    // UV seams split vertices; the first n keep their numbers and positions (f32).
    assert!(back.v.len() >= n);
    assert!(max_dist(&back.v[..n], &c.v) < 1e-5);
    assert_eq!(back.f.len(), c.f.len());
    assert!(back.uv.is_some() && back.f_uv.is_some());
    let (uv, f_uv) = (c.uv.as_ref().unwrap(), c.f_uv.as_ref().unwrap());
    let (buv, bf_uv) = (back.uv.as_ref().unwrap(), back.f_uv.as_ref().unwrap());
    for (fi, (a, b)) in f_uv.iter().zip(bf_uv).enumerate().step_by(97) {
        for k in 0..3 {
            let d = uv[a[k] as usize].distance(buv[b[k] as usize]);
            assert!(d < 1e-6, "face {fi} corner {k}: UV moved by {d}");
        }
    }
    let (t0, t1) = (c.texture.as_ref().unwrap(), back.texture.as_ref().unwrap());
    assert_eq!(t1.dimensions(), t0.dimensions());
    assert_eq!(t1.as_raw(), t0.as_raw(), "PNG is lossless");
    let (s0, s1) = (c.skin.as_ref().unwrap(), back.skin.as_ref().unwrap());
    assert_eq!(s1.joint_names, s0.joint_names);
    assert_eq!(s1.parents, s0.parents);
    for i in 0..n {
        for k in 0..4 {
            let (a, b) = (s0.weights[i][k], s1.weights[i][k]);
            assert!((a - b).abs() < 1e-6, "vertex {i}: weight {k} {a} -> {b}");
            if a > 0.0 {
                assert_eq!(s0.joints[i][k], s1.joints[i][k], "vertex {i}: joint {k}");
            }
        }
    }
    for (a, b) in s0.inverse_bind.iter().zip(&s1.inverse_bind) {
        let d = (*a - *b)
            .to_cols_array()
            .iter()
            .fold(0.0f64, |x, y| x.max(y.abs()));
        assert!(d < 1e-4, "inverse bind differs by {d}");
    }
}

#[test]
fn bad_texture_size_is_an_error() {
    let e = default_mixamo_character(&CharacterConfig {
        texture_size: 0,
        ..CharacterConfig::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("texture size"), "{e}");
}
