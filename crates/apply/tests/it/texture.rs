use crate::common;

use glam::{DVec3, Vec3};
use stablescore_apply::texture::{
    BakeConfig, bake_texture, rasterize_uv, transfer_vertex_colors, with_source_appearance,
};
use stablescore_apply::{ApplyError, Correspondence, Role};
use stablescore_mesh::Mesh;
use stablescore_mesh::io;

/// Texels whose centre is covered and whose 8 neighbours are covered too.
fn interior(coverage: &[bool], w: usize, h: usize) -> Vec<usize> {
    (0..w * h)
        .filter(|&i| {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            (-1..=1).all(|dy| {
                (-1..=1).all(|dx| {
                    let (nx, ny) = (x + dx, y + dy);
                    nx >= 0
                        && ny >= 0
                        && nx < w as i64
                        && ny < h as i64
                        && coverage[(ny * w as i64 + nx) as usize]
                })
            })
        })
        .collect()
}

fn mean_abs_error(a: &image::RgbaImage, b: &image::RgbaImage, texels: &[usize]) -> f64 {
    let w = a.width() as usize;
    let mut acc = 0.0;
    for &i in texels {
        let (x, y) = ((i % w) as u32, (i / w) as u32);
        let (p, q) = (a.get_pixel(x, y).0, b.get_pixel(x, y).0);
        acc += (0..3)
            .map(|k| (f64::from(p[k]) - f64::from(q[k])).abs())
            .sum::<f64>()
            / 3.0;
    }
    acc / texels.len().max(1) as f64
}

/// [`bake_texture`] into a `size` x `size` texture dilated by `dilate` texels; must succeed.
fn bake(
    receiver: &Mesh,
    donor: &Mesh,
    corr: &Correspondence,
    size: u32,
    dilate: u32,
) -> stablescore_apply::texture::BakeResult {
    bake_texture(receiver, donor, corr, &BakeConfig { size, dilate }).unwrap()
}

#[test]
fn re_export_reproduces_source_texels_exactly() {
    let source = common::rigged_arm(12, 4);
    // A known deformation: scale and bend-free shear.
    let registered = Mesh::new(
        source
            .v
            .iter()
            .map(|p| DVec3::new(1.2 * p.x + 0.1 * p.z, 0.9 * p.y, 1.1 * p.z))
            .collect(),
        source.f.clone(),
    );
    let out = with_source_appearance(&registered, &source).unwrap();
    assert_eq!(out.v, registered.v);
    assert!(out.skin.is_none());
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("registered_textured.obj");
    let glb = dir.path().join("registered.glb");
    io::save(&obj, &out).unwrap();
    io::save(&glb, &out).unwrap();
    assert!(dir.path().join("registered_textured_texture.png").exists());
    assert!(dir.path().join("registered_textured.mtl").exists());
    let src_tex = source.texture.as_ref().unwrap();
    for path in [&obj, &glb] {
        let back = io::load(path).unwrap();
        let tex = back
            .texture
            .as_ref()
            .unwrap_or_else(|| panic!("{} lost its texture", path.display()));
        assert_eq!(tex.dimensions(), src_tex.dimensions());
        assert_eq!(
            tex.as_raw(),
            src_tex.as_raw(),
            "{}: texels differ",
            path.display()
        );
        // The UV of every corner survives (the GLB splits seam vertices but keeps
        // positions and UVs per corner).
        let (uv, f_uv) = (back.uv.as_ref().unwrap(), back.f_uv.as_ref().unwrap());
        let (suv, sfuv) = (source.uv.as_ref().unwrap(), source.f_uv.as_ref().unwrap());
        assert_eq!(back.f.len(), source.f.len());
        for fi in 0..source.f.len() {
            for k in 0..3 {
                let a = uv[f_uv[fi][k] as usize];
                let b = suv[sfuv[fi][k] as usize];
                assert!(
                    (a - b).abs().max_element() < 1e-6,
                    "{}: face {fi} corner {k}",
                    path.display()
                );
                let pa = back.v[back.f[fi][k] as usize];
                let pb = registered.v[registered.f[fi][k] as usize];
                assert!((pa - pb).abs().max_element() < 1e-6);
            }
        }
    }
}

#[test]
fn baking_from_same_mesh_with_other_texture_reproduces_it() {
    let receiver = common::rigged_arm(16, 6); // checker texture
    let mut donor = common::arm(16, 6);
    let donor_tex = common::gradient(128);
    donor.texture = Some(donor_tex.clone());
    // Identity correspondence: corners map to different donor faces, so every texel
    // takes the projection path.
    let corr = Correspondence::identity(&receiver);
    let baked = bake(&receiver, &donor, &corr, 128, 3);
    assert!(
        baked.n_covered() > 128 * 128 / 2,
        "covered {}",
        baked.n_covered()
    );
    let inside = interior(&baked.coverage, 128, 128);
    assert!(inside.len() > 128 * 128 / 2);
    let err = mean_abs_error(&baked.image, &donor_tex, &inside);
    eprintln!("same-mesh gradient bake: mean abs error {err}");
    assert!(err < 0.05, "mean abs error {err}");

    // With the exact path: corner correspondences on the receiver's own faces.
    let checker = common::checker(128, 8);
    donor.texture = Some(checker.clone());
    let baked = bake(&receiver, &donor, &corr, 128, 3);
    let err = mean_abs_error(&baked.image, &checker, &inside);
    eprintln!("same-mesh checker bake: mean abs error {err}");
    assert!(err < 0.5, "checker mean abs error {err}");
}

#[test]
fn baking_through_a_deformation_and_a_different_topology() {
    // Receiver: coarse arm. Donor: a finer arm (other topology) scaled by 1.5 along
    // z, with a smooth texture in the same (u, v) parametrization. The registration
    // is the known scale, its correspondence the closest donor points.
    let receiver = common::arm(24, 8);
    let mut donor = common::arm(48, 20);
    for p in &mut donor.v {
        p.z *= 1.5;
    }
    let tex = common::gradient(256);
    donor.texture = Some(tex.clone());
    let deformed: Vec<DVec3> = receiver
        .v
        .iter()
        .map(|p| DVec3::new(p.x, p.y, 1.5 * p.z))
        .collect();
    let corr = Correspondence::from_closest_points(&deformed, &donor).unwrap();
    let baked = bake(&receiver, &donor, &corr, 256, 4);
    let inside = interior(&baked.coverage, 256, 256);
    let err = mean_abs_error(&baked.image, &tex, &inside);
    // The facets differ (24 vs 48 segments), so u shifts slightly between them.
    eprintln!(
        "deformed bake: mean abs error {err}, {} same-face, {} projected",
        baked.n_same_face, baked.n_projected
    );
    assert!(err < 0.5, "mean abs error {err}");
    assert!(baked.n_same_face + baked.n_projected == baked.n_covered());

    // Dilation filled texels just outside the islands with island colours.
    let border: Vec<usize> = (0..256 * 256)
        .filter(|&i| {
            !baked.coverage[i] && {
                let (x, y) = (i % 256, i / 256);
                x > 0 && baked.coverage[i - 1] && y > 0 && y < 255
            }
        })
        .collect();
    assert!(!border.is_empty());
    for &i in &border {
        let (x, y) = ((i % 256) as u32, (i / 256) as u32);
        let (p, q) = (
            baked.image.get_pixel(x, y).0,
            baked.image.get_pixel(x - 1, y).0,
        );
        assert!(
            (i32::from(p[1]) - i32::from(q[1])).abs() <= 8,
            "dilated texel ({x},{y}) {p:?} vs {q:?}"
        );
    }
}

#[test]
fn uv_raster_covers_a_full_square_once() {
    // Two triangles covering [0,1]^2 cover every texel centre.
    let uv = vec![
        glam::Vec2::new(0.0, 0.0),
        glam::Vec2::new(1.0, 0.0),
        glam::Vec2::new(1.0, 1.0),
        glam::Vec2::new(0.0, 1.0),
    ];
    let map = rasterize_uv(&uv, &[[0, 1, 2], [0, 2, 3]], 16, 8);
    assert!(map.face.iter().all(|&f| f != u32::MAX));
    for (i, (&f, b)) in map.face.iter().zip(&map.bary).enumerate() {
        let (x, y) = ((i % 16) as f64 + 0.5, (i / 16) as f64 + 0.5);
        let (u, v) = (x / 16.0, 1.0 - y / 8.0);
        let t = if f == 0 { [0, 1, 2] } else { [0, 2, 3] };
        let p: glam::DVec2 = (0..3).map(|k| uv[t[k]].as_dvec2() * b[k]).sum();
        assert!((p.x - u).abs() < 1e-9 && (p.y - v).abs() < 1e-9);
    }
}

#[test]
fn vertex_colours_transfer_through_identity() {
    let mut donor = common::arm(8, 3);
    let colors: Vec<Vec3> = donor
        .v
        .iter()
        .map(|p| Vec3::new(0.2, (p.z / 2.0) as f32, 0.7))
        .collect();
    donor.color = Some(colors.clone());
    let receiver = Mesh::new(donor.v.clone(), donor.f.clone());
    let got =
        transfer_vertex_colors(&receiver, &donor, &Correspondence::identity(&receiver)).unwrap();
    for (a, b) in got.iter().zip(&colors) {
        assert!((*a - *b).abs().max_element() < 1e-3, "{a} vs {b}");
    }
}

/// Asserts that `e` says that the input of `role` lacks something.
fn assert_missing(e: &ApplyError, role: Role) {
    assert!(
        matches!(e, ApplyError::Missing { role: r, .. } if *r == role),
        "{e}"
    );
}

#[test]
fn bad_inputs_say_what_is_missing() {
    let receiver = common::arm(8, 3);
    let donor = common::arm(8, 3); // no texture, no colours
    let corr = Correspondence::identity(&receiver);
    let e = bake_texture(&receiver, &donor, &corr, &BakeConfig::default()).unwrap_err();
    assert_missing(&e, Role::Donor);
    let e = e
        .name_file(Role::Donor, std::path::Path::new("t.obj"))
        .to_string();
    assert!(e.starts_with("t.obj: donor mesh has no texture"), "{e}");

    let no_uv = Mesh::new(receiver.v.clone(), receiver.f.clone());
    let mut textured = common::arm(8, 3);
    textured.texture = Some(common::checker(16, 4));
    let e = bake_texture(&no_uv, &textured, &corr, &BakeConfig::default()).unwrap_err();
    assert_missing(&e, Role::Receiver);
    assert!(e.to_string().contains("UV coordinates"));

    let short = Correspondence {
        face: corr.face[..5].to_vec(),
        bary: corr.bary[..5].to_vec(),
    };
    let e = bake_texture(&receiver, &textured, &short, &BakeConfig::default()).unwrap_err();
    assert!(matches!(e, ApplyError::Mismatch(_)), "{e}");

    let e = with_source_appearance(&receiver, &no_uv).unwrap_err();
    assert!(e.to_string().contains("source mesh has no texture"), "{e}");
    let e = bake_texture(
        &receiver,
        &textured,
        &corr,
        &BakeConfig { size: 0, dilate: 0 },
    )
    .unwrap_err();
    assert!(e.to_string().contains("texture size"), "{e}");
}

#[test]
fn corners_on_one_donor_face_use_exact_barycentrics() {
    // Receiver: the unit square (UV = xy). Donor: one big triangle around it whose
    // UVs are ((x + 1) / 4, (y + 1) / 4), textured with the gradient r = 255 u.
    let mut receiver = Mesh::new(
        vec![
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    receiver.uv = Some(
        receiver
            .v
            .iter()
            .map(|p| glam::Vec2::new(p.x as f32, p.y as f32))
            .collect(),
    );
    receiver.f_uv = Some(receiver.f.clone());
    let mut donor = Mesh::new(
        vec![
            DVec3::new(-1.0, -1.0, 0.0),
            DVec3::new(3.0, -1.0, 0.0),
            DVec3::new(-1.0, 3.0, 0.0),
        ],
        vec![[0, 1, 2]],
    );
    donor.uv = Some(
        donor
            .v
            .iter()
            .map(|p| glam::Vec2::new(((p.x + 1.0) / 4.0) as f32, ((p.y + 1.0) / 4.0) as f32))
            .collect(),
    );
    donor.f_uv = Some(donor.f.clone());
    let tex = common::gradient(256);
    donor.texture = Some(tex.clone());
    let corr = Correspondence::from_closest_points(&receiver.v, &donor).unwrap();
    let baked = bake(&receiver, &donor, &corr, 32, 0);
    assert_eq!(baked.n_covered(), 32 * 32);
    assert_eq!(baked.n_same_face, 32 * 32);
    let mut worst = 0.0f64;
    for (x, y, p) in baked.image.enumerate_pixels() {
        let u = (f64::from(x) + 0.5) / 32.0;
        let v = 1.0 - (f64::from(y) + 0.5) / 32.0;
        // Donor UV ((u + 1) / 4, (v + 1) / 4) on the gradient: r = 255 u', g = 255 v'.
        let (er, eg) = (255.0 * (u + 1.0) / 4.0, 255.0 * (v + 1.0) / 4.0);
        worst = worst
            .max((f64::from(p.0[0]) - er).abs())
            .max((f64::from(p.0[1]) - eg).abs());
    }
    assert!(worst <= 1.0, "worst channel error {worst}");
}

/// `transfer texture` (the job the CLI runs) with a donor whose texture is a JPEG
/// (`map_Kd donor.jpg`): the donor's appearance is baked into the receiver's UVs.
#[test]
fn texture_job_with_a_jpeg_donor() {
    use stablescore_apply::correspondence::write_correspondence;
    use stablescore_apply::jobs::{Direction, TextureJob};

    let dir = tempfile::tempdir().unwrap();
    let mesh = common::arm(16, 6);
    let donor_tex = common::gradient(128);
    let mut jpeg = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageRgba8(donor_tex.clone())
        .to_rgb8()
        .write_to(&mut jpeg, image::ImageFormat::Jpeg)
        .unwrap();
    std::fs::write(dir.path().join("donor.jpg"), jpeg.into_inner()).unwrap();
    std::fs::write(
        dir.path().join("donor.mtl"),
        "newmtl material0\nKd 1 1 1\nmap_Kd donor.jpg\n",
    )
    .unwrap();
    let donor = dir.path().join("donor.obj");
    std::fs::write(&donor, io::obj_to_string(&mesh, Some("donor.mtl"))).unwrap();
    let receiver = dir.path().join("receiver.obj");
    io::save(&receiver, &mesh).unwrap();
    let corr = dir.path().join("correspondence.txt");
    write_correspondence(&corr, &Correspondence::identity(&mesh), "identity").unwrap();
    let out = dir.path().join("out");
    let result = TextureJob {
        inputs: Default::default(),
        source: receiver,
        target: donor,
        corr,
        direction: Direction::ToSource,
        out: out.clone(),
        bake: BakeConfig {
            size: 128,
            dilate: 3,
        },
        vertex_colors: false,
        preview: None,
    }
    .run()
    .unwrap();
    assert!(
        result.texels_covered > 128 * 128 / 2,
        "{}",
        result.texels_covered
    );
    let baked = io::load(&out.join("source_textured.obj")).unwrap();
    let tex = baked.texture.expect("baked texture missing");
    assert_eq!(tex.dimensions(), (128, 128));
    let uv = baked.uv.as_ref().unwrap();
    let map = rasterize_uv(uv, baked.f_uv.as_ref().unwrap(), 128, 128);
    let coverage: Vec<bool> = map.face.iter().map(|&f| f != u32::MAX).collect();
    let inside = interior(&coverage, 128, 128);
    assert!(inside.len() > 128 * 128 / 2);
    let err = mean_abs_error(&tex, &donor_tex, &inside);
    eprintln!("JPEG donor bake: mean abs error {err} (of 255)");
    assert!(err < 3.0, "mean abs error {err}");
}
