//! Camera projection and its Jacobian.
#![allow(clippy::needless_range_loop)] // pixel-index loops read best in tests

use crate::common;

use common::Rng;
use glam::DVec3;
use stablescore_render::{Camera, Projection, RenderError};

fn cameras() -> Vec<Camera> {
    let eye = DVec3::new(1.3, 0.7, 4.0);
    let target = DVec3::new(-0.2, 0.1, 0.3);
    vec![
        Camera::look_at(
            eye,
            target,
            DVec3::Y,
            Projection::Perspective {
                fov_y_deg: 50.0,
                near: 0.1,
                far: 50.0,
            },
            320,
            240,
        )
        .unwrap(),
        Camera::look_at(
            eye,
            target,
            DVec3::Y,
            Projection::Orthographic {
                half_height: 1.7,
                near: 0.1,
                far: 50.0,
            },
            200,
            300,
        )
        .unwrap(),
    ]
}

#[test]
fn look_at_conventions() {
    for cam in cameras() {
        let fwd = cam.forward();
        let want = (DVec3::new(-0.2, 0.1, 0.3) - cam.eye).normalize();
        assert!((fwd - want).length() < 1e-12);
        // The target projects to the image centre, in front of the camera.
        let q = cam.project(DVec3::new(-0.2, 0.1, 0.3));
        let (cx, cy) = cam.principal_point();
        assert!((q.x - cx).abs() < 1e-9 && (q.y - cy).abs() < 1e-9);
        assert!((q.depth - (cam.eye - DVec3::new(-0.2, 0.1, 0.3)).length()).abs() < 1e-9);
        // The view is rigid.
        let r = cam.rotation();
        assert!((r * r.transpose() - glam::DMat3::IDENTITY).abs_diff_eq(glam::DMat3::ZERO, 1e-12));
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        assert!(cam.world_to_camera(cam.eye).length() < 1e-12);
    }
    // Simple front camera: world +X is screen right, world +Y is screen up.
    let cam = common::persp_origin(90.0, 100, 100);
    let q = cam.project(DVec3::new(1.0, 2.0, -4.0));
    assert!((q.x - (50.0 + 50.0 * 1.0 / 4.0)).abs() < 1e-12);
    assert!((q.y - (50.0 - 50.0 * 2.0 / 4.0)).abs() < 1e-12);
    assert!((q.depth - 4.0).abs() < 1e-12);
}

#[test]
fn ray_through_projection_hits_the_point() {
    for cam in cameras() {
        let p = DVec3::new(0.3, -0.4, 0.5);
        let q = cam.project(p);
        let (o, d) = cam.ray(q.x, q.y);
        assert!((p - o).cross(d).length() < 1e-9);
        assert!((p - o).dot(d) > 0.0);
        assert!(
            ((p - o).dot(d) * d.dot(cam.forward()) - q.depth).abs() < 1e-9
                || !cam.projection.is_perspective()
        );
    }
}

#[test]
fn project_jacobian_matches_finite_differences() {
    let mut rng = Rng(12345);
    for cam in cameras() {
        for _ in 0..20 {
            let p = DVec3::new(rng.next() - 0.5, rng.next() - 0.5, rng.next() - 0.5) * 2.0;
            let j = cam.project_jacobian(p);
            let h = 1e-6;
            for (c, e) in [DVec3::X, DVec3::Y, DVec3::Z].into_iter().enumerate() {
                let qp = cam.project(p + e * h);
                let qm = cam.project(p - e * h);
                let fd = [(qp.x - qm.x) / (2.0 * h), (qp.y - qm.y) / (2.0 * h)];
                for r in 0..2 {
                    let scale = 1.0 + j[r][c].abs();
                    assert!(
                        (fd[r] - j[r][c]).abs() < 1e-5 * scale,
                        "J[{r}][{c}] = {} vs fd {}",
                        j[r][c],
                        fd[r]
                    );
                }
            }
        }
    }
}

#[test]
fn invalid_cameras_are_errors() {
    // A camera at +Z looking at the origin, 10x10 pixels, with projection `proj`.
    let front = |proj| Camera::look_at(DVec3::Z, DVec3::ZERO, DVec3::Y, proj, 10, 10);
    let persp = |fov_y_deg, near| Projection::Perspective {
        fov_y_deg,
        near,
        far: 10.0,
    };
    let ortho = |half_height, near, far| Projection::Orthographic {
        half_height,
        near,
        far,
    };
    let p = persp(45.0, 0.1);
    let bad = [
        Camera::look_at(DVec3::Z, DVec3::ZERO, DVec3::Y, p, 0, 10),
        Camera::look_at(DVec3::Z, DVec3::Z, DVec3::Y, p, 10, 10),
        Camera::look_at(DVec3::Y, DVec3::ZERO, DVec3::Y, p, 10, 10),
        front(persp(180.0, 0.1)),
        front(persp(45.0, 0.0)),
        front(ortho(1.0, 1.0, 1.0)),
        front(ortho(-1.0, 0.0, 1.0)),
    ];
    for (k, b) in bad.into_iter().enumerate() {
        match b {
            Err(RenderError::InvalidCamera(msg)) => assert!(!msg.is_empty()),
            other => panic!("case {k}: expected InvalidCamera, got {other:?}"),
        }
    }
}
