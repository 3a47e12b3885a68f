//! Depth-test visibility of points.
#![allow(clippy::needless_range_loop)] // pixel-index loops read best in tests

use crate::common;

use common::{SphereScene, persp_origin, sphere_scene};
use glam::DVec3;
use stablescore_render::{is_visible, rasterize, visible_faces, visible_vertices};

#[test]
fn occluded_points_are_not_visible() {
    let cam = persp_origin(60.0, 64, 64);
    // Occluder: small square at depth 2; back wall: big square at depth 5.
    let v = vec![
        DVec3::new(-0.3, -0.3, -2.0),
        DVec3::new(0.3, -0.3, -2.0),
        DVec3::new(0.3, 0.3, -2.0),
        DVec3::new(-0.3, 0.3, -2.0),
        DVec3::new(-2.0, -2.0, -5.0),
        DVec3::new(2.0, -2.0, -5.0),
        DVec3::new(2.0, 2.0, -5.0),
        DVec3::new(-2.0, 2.0, -5.0),
    ];
    let f = vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]];
    let r = rasterize(&v, &f, &cam);
    let eps = 1e-3;
    for (p, seen, what) in [
        (DVec3::new(0.1, 0.05, -2.0), true, "on the front face"),
        (DVec3::new(0.1, 0.05, -5.0), false, "behind the occluder"),
        (DVec3::new(1.5, 1.0, -5.0), true, "wall beside the occluder"),
        (DVec3::new(1.5, 1.0, -5.5), false, "behind the wall"),
        (DVec3::new(0.0, 0.0, 3.0), false, "behind the camera"),
        (DVec3::new(50.0, 0.0, -5.0), false, "outside the image"),
    ] {
        assert_eq!(is_visible(&r, &cam, p, eps), seen, "{what}");
    }
    // All corners are seen (the wall corners are inside the 60-degree view);
    // points straight behind the occluder are not.
    assert_eq!(visible_vertices(&r, &cam, &v, eps), vec![true; 8]);
    let probes = [
        DVec3::new(0.0, 0.0, -5.0),
        DVec3::new(0.0, 0.0, -2.0),
        DVec3::new(-0.1, 0.1, -4.0),
    ];
    assert_eq!(
        visible_vertices(&r, &cam, &probes, eps),
        vec![false, true, false]
    );
    assert_eq!(visible_faces(&r, 4), vec![true, true, true, true]);
}

#[test]
fn sphere_visible_vertices_are_the_front_hemisphere() {
    let SphereScene { c, v, cam, r, .. } = sphere_scene(48, 24, 256);
    // eps = 0.05 covers the depth change within half a pixel at up to ~70 degrees
    // from the view direction (pixel footprint ~0.011 at depth 4).
    let vis = visible_vertices(&r, &cam, &v, 0.05);
    let n_seen = vis.iter().filter(|&&b| b).count();
    assert!(
        n_seen > v.len() / 3 && n_seen < 2 * v.len() / 3,
        "{n_seen} of {}",
        v.len()
    );
    for (p, &seen) in v.iter().zip(&vis) {
        // Visible from the eye iff the outward normal faces it: (p - c) . (eye - p) > 0.
        let facing = (*p - c).normalize().dot((-*p).normalize());
        if facing > 0.35 {
            assert!(seen, "{p} should be visible");
        } else if facing < -0.1 {
            assert!(!seen, "{p} should be hidden");
        }
    }
}
