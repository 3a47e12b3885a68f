//! Normal maps, masks, depth and colour.
#![allow(clippy::needless_range_loop)] // pixel-index loops read best in tests

use crate::common;

use common::{SphereScene, ortho_front, sphere_scene};
use glam::{DVec3, Vec2, Vec3};
use stablescore_mesh::Mesh;
use stablescore_render::{
    Light, RigConfig, ViewRig, face_camera, mask, normal_map, normalized_depth, rasterize, rgb,
};

fn quad(center: DVec3, normal: DVec3, half: f64) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let n = normal.normalize();
    let a = n.any_orthonormal_vector();
    let b = n.cross(a);
    let v = vec![
        center + (-a - b) * half,
        center + (a - b) * half,
        center + (a + b) * half,
        center + (-a + b) * half,
    ];
    (v, vec![[0, 1, 2], [0, 2, 3]])
}

#[test]
fn flat_face_towards_camera_has_normal_001() {
    // Front camera and an oblique rig camera, each looking at a quad facing it.
    let rig = ViewRig::orbit(
        &[(37.0, 20.0), (0.0, 0.0)],
        DVec3::ZERO,
        1.0,
        &RigConfig {
            width: 64,
            height: 64,
            ..Default::default()
        },
    )
    .unwrap();
    for cam in &rig.cameras {
        let (v, f) = quad(DVec3::ZERO, -cam.forward(), 0.5);
        let r = rasterize(&v, &f, cam);
        assert!(r.n_covered() > 100);
        for smooth in [false, true] {
            let n = normal_map(&r, &v, &f, cam, smooth);
            for i in 0..r.len() {
                if r.is_covered(i) {
                    assert!(r.front[i]);
                    let e = (n[i][0].powi(2) + n[i][1].powi(2) + (n[i][2] - 1.0).powi(2)).sqrt();
                    assert!(e < 1e-5, "{:?}", n[i]);
                } else {
                    assert_eq!(n[i], [0.0; 3]);
                }
            }
        }
        // Seen from behind: geometric normal (0,0,-1); two-sided gives (0,0,1).
        let back: Vec<[u32; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
        let r = rasterize(&v, &back, cam);
        let mut n = normal_map(&r, &v, &back, cam, false);
        let i = r.index(32, 32);
        assert!(!r.front[i] && (n[i][2] + 1.0).abs() < 1e-5);
        face_camera(&mut n, &r);
        assert!((n[i][2] - 1.0).abs() < 1e-5);
    }
}

#[test]
fn sphere_normal_map_points_outward() {
    let SphereScene { c, v, f, cam, r } = sphere_scene(64, 32, 96);
    let n = normal_map(&r, &v, &f, &cam, true);
    for i in 0..r.len() {
        let Some(p) = r.surface_point(i, &v, &f) else {
            continue;
        };
        // Camera axes equal world axes here, so the camera-space normal is (p - c)/|p - c|.
        let want = (p - c).normalize();
        let got = DVec3::new(n[i][0] as f64, n[i][1] as f64, n[i][2] as f64);
        assert!((got.length() - 1.0).abs() < 1e-5);
        assert!(got.dot(want) > 0.999, "{got} vs {want}");
    }
}

#[test]
fn mask_and_normalized_depth() {
    let cam = ortho_front(1.0, 16, 16);
    // Tilted quad: depth varies linearly across the image.
    let v = vec![
        DVec3::new(-0.5, -0.5, 0.0),
        DVec3::new(0.5, -0.5, -1.0),
        DVec3::new(0.5, 0.5, -1.0),
        DVec3::new(-0.5, 0.5, 0.0),
    ];
    let f = vec![[0, 1, 2], [0, 2, 3]];
    let r = rasterize(&v, &f, &cam);
    let m = mask(&r);
    assert_eq!(m.iter().filter(|&&b| b).count(), 8 * 8);
    let d = normalized_depth(&r);
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for i in 0..r.len() {
        if m[i] {
            lo = lo.min(d[i]);
            hi = hi.max(d[i]);
            // Depth grows with x: 5 + (X + 0.5); normalized over x centres 4.5..11.5.
            let x = (i % 16) as f32 + 0.5;
            assert!((d[i] - (x - 4.5) / 7.0).abs() < 1e-4, "{} at {x}", d[i]);
        } else {
            assert!(d[i].is_nan());
        }
    }
    assert_eq!((lo, hi), (0.0, 1.0));
}

fn facing_square() -> Mesh {
    let (v, f) = quad(DVec3::ZERO, DVec3::Z, 0.5);
    Mesh::new(v, f)
}

#[test]
fn rgb_vertex_colours_texture_and_fallback() {
    let cam = ortho_front(1.0, 32, 32);
    let headlight = Light {
        direction: Vec3::Z,
        ambient: 0.25,
        diffuse: 0.75,
    };
    let centre = |img: &[[f32; 3]]| img[16 * 32 + 16];

    // Fallback grey, fully lit by the headlight: albedo * (0.25 + 0.75).
    let mut mesh = facing_square();
    let r = rasterize(&mesh.v, &mesh.f, &cam);
    let c = centre(&rgb(&r, &mesh, &cam, &headlight));
    assert!(
        c.iter()
            .all(|&x| (x - stablescore_render::shade::DEFAULT_ALBEDO[0]).abs() < 1e-5),
        "{c:?}"
    );

    // Vertex colours, lit at 45 degrees: albedo * (0.25 + 0.75 cos 45).
    mesh.color = Some(vec![
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(1.0, 1.0, 1.0),
    ]);
    let light45 = Light {
        direction: Vec3::new(1.0, 0.0, 1.0),
        ..headlight
    };
    let img = rgb(&r, &mesh, &cam, &light45);
    let k = 0.25 + 0.75 * std::f32::consts::FRAC_1_SQRT_2;
    for i in 0..r.len() {
        if let Some(h) = r.hit((i % 32) as u32, (i / 32) as u32) {
            let t = mesh.f[h.face as usize];
            let col: Vec3 = (0..3)
                .map(|j| mesh.color.as_ref().unwrap()[t[j] as usize] * h.bary[j])
                .sum();
            for ch in 0..3 {
                assert!((img[i][ch] - col[ch] * k).abs() < 1e-5);
            }
        } else {
            assert_eq!(img[i], [0.0; 3]);
        }
    }

    // Texture (wins over vertex colours): 2x2 sRGB texture, every corner's UV at
    // the centre of the top-right texel (u = 0.75, v = 0.75 with v up).
    let mut tex = image::RgbaImage::new(2, 2);
    tex.put_pixel(0, 0, image::Rgba([255, 0, 0, 255]));
    tex.put_pixel(1, 0, image::Rgba([188, 55, 0, 255]));
    tex.put_pixel(0, 1, image::Rgba([0, 0, 255, 255]));
    tex.put_pixel(1, 1, image::Rgba([0, 255, 0, 255]));
    mesh.texture = Some(tex);
    mesh.uv = Some(vec![Vec2::new(0.75, 0.75)]);
    mesh.f_uv = Some(vec![[0; 3]; 2]);
    let c = centre(&rgb(&r, &mesh, &cam, &headlight));
    let lin = |b: f32| {
        let c = b / 255.0;
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    assert!(
        (c[0] - lin(188.0)).abs() < 1e-4 && (c[1] - lin(55.0)).abs() < 1e-4 && c[2].abs() < 1e-6,
        "{c:?}"
    );

    // Halfway between two texel centres, bilinear filtering averages them (in linear).
    mesh.uv = Some(vec![Vec2::new(0.5, 0.75)]);
    let c = centre(&rgb(&r, &mesh, &cam, &headlight));
    assert!((c[0] - 0.5 * (1.0 + lin(188.0))).abs() < 1e-4, "{c:?}");
}
