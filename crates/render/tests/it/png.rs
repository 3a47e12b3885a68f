//! Image encodings and atomic PNG writes.
#![allow(clippy::needless_range_loop)] // pixel-index loops read best in tests

use crate::common;

use common::ortho_front;
use glam::DVec3;
use stablescore_render::{
    Background, RenderError, normal_map, rasterize, save_depth_png, save_mask_png, save_normal_png,
    save_rgb_png,
};

#[test]
fn pngs_round_trip_with_expected_values() {
    let dir = tempfile::tempdir().unwrap();
    let cam = ortho_front(1.0, 16, 12);
    let v = vec![
        DVec3::new(-0.5, -0.5, 0.0),
        DVec3::new(0.5, -0.5, 0.0),
        DVec3::new(0.5, 0.5, 0.0),
        DVec3::new(-0.5, 0.5, 0.0),
    ];
    let f = vec![[0, 1, 2], [0, 2, 3]];
    let r = rasterize(&v, &f, &cam);
    let n = normal_map(&r, &v, &f, &cam, false);
    let (inside, outside) = ((8u32, 6u32), (0u32, 0u32));

    for (bg, bg_px) in [
        (Background::Black, [0u8; 3]),
        (Background::White, [255u8; 3]),
    ] {
        let p = dir.path().join("normal.png");
        save_normal_png(&p, &r, &n, bg).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (16, 12));
        assert_eq!(img.get_pixel(inside.0, inside.1).0, [128, 128, 255]); // (0,0,1)
        assert_eq!(img.get_pixel(outside.0, outside.1).0, bg_px);
    }
    let p = dir.path().join("mask.png");
    save_mask_png(&p, &r).unwrap();
    let img = image::open(&p).unwrap().to_luma8();
    assert_eq!(img.get_pixel(inside.0, inside.1).0, [255]);
    assert_eq!(img.get_pixel(outside.0, outside.1).0, [0]);
    assert_eq!(
        img.pixels().filter(|p| p.0[0] == 255).count(),
        r.n_covered()
    );

    let p = dir.path().join("depth.png");
    save_depth_png(&p, &r).unwrap();
    let img = image::open(&p).unwrap().to_luma8();
    assert_eq!(img.get_pixel(inside.0, inside.1).0, [255]); // constant depth: all nearest
    assert_eq!(img.get_pixel(outside.0, outside.1).0, [0]);

    let p = dir.path().join("rgb.png");
    let col = vec![[0.5f32, 0.0, 1.0]; r.len()];
    save_rgb_png(&p, &r, &col, Background::White).unwrap();
    let img = image::open(&p).unwrap().to_rgb8();
    assert_eq!(img.get_pixel(inside.0, inside.1).0, [188, 0, 255]); // sRGB(0.5) = 0.735
    assert_eq!(img.get_pixel(outside.0, outside.1).0, [255; 3]);

    // Only the final files remain (temporaries were renamed away).
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["depth.png", "mask.png", "normal.png", "rgb.png"]);
}

#[test]
fn write_errors_name_the_path_and_sizes_are_checked() {
    let cam = ortho_front(1.0, 4, 4);
    let r = rasterize(&[], &[], &cam);
    let p = std::path::Path::new("/nonexistent-dir-for-render-test/x.png");
    match save_mask_png(p, &r) {
        Err(e @ RenderError::Write { .. }) => assert!(
            e.to_string()
                .contains("/nonexistent-dir-for-render-test/x.png")
        ),
        other => panic!("expected a write error, got {other:?}"),
    }
    let dir = tempfile::tempdir().unwrap();
    let short = vec![[0.0f32; 3]; 3];
    assert!(matches!(
        save_normal_png(&dir.path().join("n.png"), &r, &short, Background::Black),
        Err(RenderError::SizeMismatch(_))
    ));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
