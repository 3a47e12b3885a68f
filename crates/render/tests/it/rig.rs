//! View rigs and view lists.
#![allow(clippy::needless_range_loop)] // pixel-index loops read best in tests

use crate::common;

use common::uv_sphere;
use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_render::{
    RenderError, RigConfig, RigProjection, ViewRig, default_views, paper_views, parse_views,
    rasterize, view_direction,
};

fn character_like() -> Mesh {
    // An off-centre, anisotropic blob (tall like a character).
    let (v, f) = uv_sphere(DVec3::ZERO, 1.0, 32, 16);
    let v = v
        .into_iter()
        .map(|p| DVec3::new(0.4 * p.x + 0.3, 0.9 * p.y + 1.0, 0.25 * p.z - 0.2))
        .collect();
    Mesh::new(v, f)
}

#[test]
fn default_and_paper_views_are_in_the_paper_range() {
    let d = default_views();
    assert_eq!(d.len(), 8);
    let p = paper_views();
    assert_eq!(p.len(), 30);
    for (az, el) in d.iter().chain(&p) {
        assert!((-30.0..=50.0).contains(el));
        assert!((az / 60.0 - (az / 60.0).round()).abs() < 1e-12);
    }
}

#[test]
fn every_vertex_projects_inside_every_view() {
    let m = character_like();
    let configs = [
        RigConfig::default(),
        RigConfig {
            width: 320,
            height: 200,
            ..Default::default()
        },
        RigConfig {
            width: 200,
            height: 320,
            projection: RigProjection::Perspective { fov_y_deg: 25.0 },
            margin: 1.02,
        },
        RigConfig {
            projection: RigProjection::Orthographic,
            ..Default::default()
        },
        RigConfig {
            width: 180,
            height: 300,
            projection: RigProjection::Orthographic,
            margin: 1.0,
        },
    ];
    for cfg in configs {
        for views in [default_views(), paper_views()] {
            let rig = ViewRig::for_meshes(&[&m], &views, &cfg).unwrap();
            assert_eq!(rig.len(), views.len());
            for cam in &rig.cameras {
                for p in &m.v {
                    let q = cam.project(*p);
                    assert!(
                        cam.contains(q.x, q.y),
                        "{p} -> {q:?} outside {}x{}",
                        cam.width,
                        cam.height
                    );
                    assert!(q.depth > cam.projection.near() && q.depth < cam.projection.far());
                }
                // The whole mesh is drawn and does not touch the border.
                let r = rasterize(&m.v, &m.f, cam);
                assert!(r.n_covered() > 100);
                for x in 0..cam.width {
                    assert!(
                        !r.is_covered(r.index(x, 0)) && !r.is_covered(r.index(x, cam.height - 1))
                    );
                }
            }
        }
    }
}

#[test]
fn rig_conventions_and_shared_cameras() {
    let a = character_like();
    let mut b = character_like();
    for p in &mut b.v {
        *p = *p * 1.3 + DVec3::new(0.5, 0.0, 0.0);
    }
    let views = default_views();
    let cfg = RigConfig::default();
    let ab = ViewRig::for_meshes(&[&a, &b], &views, &cfg).unwrap();
    let ba = ViewRig::for_meshes(&[&b, &a], &views, &cfg).unwrap();
    assert_eq!(ab, ba);
    // Both meshes inside every shared camera.
    for cam in &ab.cameras {
        for p in a.v.iter().chain(&b.v) {
            let q = cam.project(*p);
            assert!(cam.contains(q.x, q.y));
        }
    }
    // Azimuth 0: camera on +Z; azimuth 90: camera on +X (counter-clockwise from above).
    assert!((view_direction(0.0, 0.0) - DVec3::Z).length() < 1e-12);
    assert!((view_direction(90.0, 0.0) - DVec3::X).length() < 1e-12);
    assert!((view_direction(0.0, 90.0) - DVec3::Y).length() < 1e-12);
    let rig = ViewRig::orbit(
        &[(0.0, 0.0), (90.0, 0.0), (0.0, 40.0)],
        DVec3::ZERO,
        1.0,
        &cfg,
    )
    .unwrap();
    let (front, side, above) = (&rig.cameras[0], &rig.cameras[1], &rig.cameras[2]);
    assert!(front.eye.z > 0.0 && front.eye.x.abs() < 1e-12);
    assert!(side.eye.x > 0.0 && side.eye.z.abs() < 1e-12);
    assert!(above.eye.y > 0.0);
    // Front view: world +X is screen right, +Y is screen up.
    let c = front.project(DVec3::ZERO);
    assert!(front.project(DVec3::X * 0.5).x > c.x && front.project(DVec3::Y * 0.5).y < c.y);
    // Side view from +X: the character's front (+Z) is on screen right? No: seen from
    // +X looking at -X with Y up, +Z is to the left.
    assert!(side.project(DVec3::Z * 0.5).x < side.project(DVec3::ZERO).x);
}

#[test]
fn parse_views_accepts_lists_and_presets() {
    assert_eq!(
        parse_views("0:0,60:10").unwrap(),
        vec![(0.0, 0.0), (60.0, 10.0)]
    );
    assert_eq!(
        parse_views(" 0 : -30 , 300:50.5 ").unwrap(),
        vec![(0.0, -30.0), (300.0, 50.5)]
    );
    assert_eq!(parse_views("default").unwrap(), default_views());
    assert_eq!(parse_views("paper").unwrap(), paper_views());
}

#[test]
fn parse_views_errors_name_the_problem() {
    for (input, needle) in [
        ("", "no views"),
        ("   ", "no views"),
        ("0", "azimuth:elevation"),
        ("0:0:0", "azimuth:elevation"),
        ("0:0,", "item 2"),
        ("a:0", "azimuth 'a' is not a number"),
        ("0:x", "elevation 'x' is not a number"),
        ("0:95", "strictly between -90 and 90"),
        ("0:-90", "strictly between -90 and 90"),
        ("inf:0", "not finite"),
        ("0:NaN", "not finite"),
    ] {
        match parse_views(input) {
            Err(e @ RenderError::ParseViews { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains(needle), "'{input}': '{msg}' lacks '{needle}'");
                assert!(
                    msg.contains(&format!("'{input}'")),
                    "'{msg}' should quote the input"
                );
            }
            other => panic!("'{input}': expected ParseViews error, got {other:?}"),
        }
    }
}

#[test]
fn rig_errors() {
    let cfg = RigConfig::default();
    assert!(matches!(
        ViewRig::for_meshes(&[&Mesh::default()], &default_views(), &cfg),
        Err(RenderError::EmptyScene(_))
    ));
    let point = Mesh::new(vec![DVec3::ONE; 3], vec![[0, 1, 2]]);
    assert!(matches!(
        ViewRig::for_meshes(&[&point], &default_views(), &cfg),
        Err(RenderError::EmptyScene(_))
    ));
    assert!(ViewRig::orbit(&[(0.0, 90.0)], DVec3::ZERO, 1.0, &cfg).is_err());
    for bad in [
        RigConfig { width: 0, ..cfg },
        RigConfig { margin: 0.5, ..cfg },
    ] {
        assert!(ViewRig::orbit(&[(0.0, 0.0)], DVec3::ZERO, 1.0, &bad).is_err());
    }
}

/// A vertex no face uses is not rendered, so it must not enlarge the framing sphere.
#[test]
fn bounding_sphere_ignores_vertices_no_face_uses() {
    use stablescore_render::bounding_sphere;
    let v = vec![
        DVec3::new(0.0, 0.0, 0.0),
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(0.0, 1.0, 0.0),
        DVec3::new(100.0, 0.0, 0.0),
    ];
    let m = Mesh::new(v.clone(), vec![[0, 1, 2]]);
    let (c, r) = bounding_sphere(&[&m]).expect("sphere");
    assert!((c - DVec3::new(0.5, 0.5, 0.0)).length() < 1e-12, "{c}");
    assert!((r - 0.5f64.sqrt()).abs() < 1e-12, "{r}");
    // Without faces every vertex counts.
    let cloud = Mesh::new(v, vec![]);
    let (c, r) = bounding_sphere(&[&cloud]).expect("sphere");
    assert!((c.x - 50.0).abs() < 1e-12 && (r - (50.0f64.powi(2) + 0.25).sqrt()).abs() < 1e-9);
}
