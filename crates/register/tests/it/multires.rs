//! Carrying a proxy's Jacobian field to the full source reproduces the proxy's deformation.

use burn::tensor::Device;
use glam::{DMat3, DVec3};
use stablescore_mesh::Mesh;
use stablescore_mesh::decimate::{DecimateOptions, decimate};
use stablescore_register::multires::{ProxyDeformation, carry_over};
use stablescore_register::shapes::icosphere;
use stablescore_register::{JacobianField, RegisterConfig, Registrar};

#[test]
fn carried_linear_map_matches_the_proxy_surface() {
    let (v, f) = icosphere(3);
    let full = Mesh::new(v.iter().map(|p| *p * 2.0 + DVec3::X).collect(), f.clone());
    let d = decimate(
        &full.v,
        &full.f,
        &DecimateOptions {
            target_faces: 300,
            ..Default::default()
        },
    )
    .unwrap();
    let proxy = Mesh::new(d.vertices(&full.v), d.faces.clone());
    let target = Mesh::new(v.clone(), f.clone());
    let cfg = RegisterConfig {
        lambda_normal: 0.0,
        ..Default::default()
    };
    let dev = Device::flex().autodiff();
    let preg = Registrar::new(&proxy, &target, cfg.clone(), dev.clone(), ("p", "t")).unwrap();
    let freg = Registrar::new(&full, &target, cfg, dev, ("f", "t")).unwrap();

    // A linear map A on the proxy (constant Jacobians), plus a translation.
    let a = DMat3::from_cols(
        DVec3::new(1.3, 0.1, 0.0),
        DVec3::new(-0.2, 0.8, 0.1),
        DVec3::new(0.0, 0.3, 1.1),
    );
    let row_major = a.transpose().to_cols_array();
    let nf = preg.source_faces().len();
    let jac: Vec<f64> = (0..nf).flat_map(|_| row_major).collect();
    let t = DVec3::new(0.05, -0.1, 0.2);
    let solved = preg.solver().solve_jacobians(&jac);
    let deformed: Vec<DVec3> = solved
        .chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]) + t)
        .collect();
    let proxy_def = ProxyDeformation {
        vertices: preg.source_vertices().to_vec(),
        faces: preg.source_faces().to_vec(),
        frame: preg.source_frame(),
        field: JacobianField {
            jacobians: jac,
            translations: vec![t],
        },
        deformed: deformed.clone(),
    };
    let field = carry_over(&proxy_def, &freg).unwrap();
    assert_eq!(field.jacobians.len(), 9 * freg.source_faces().len());
    let solved = freg.solver().solve_jacobians(&field.jacobians);
    let carried: Vec<DVec3> = solved
        .chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]) + field.translations[0])
        .collect();
    // The same linear map in world terms: a full vertex at proxy vertex k's position goes where
    // proxy vertex k went.
    let mut worst: f64 = 0.0;
    for (k, &orig) in d.kept.iter().enumerate() {
        let e = (carried[orig as usize] - deformed[k]).length();
        worst = worst.max(e);
    }
    // Exact up to the proxy's approximation of the sphere (its frame's centroid and scale).
    assert!(worst < 0.02, "worst {worst}");
    let identity: f64 = d
        .kept
        .iter()
        .enumerate()
        .map(|(k, &o)| (freg.source_vertices()[o as usize] - deformed[k]).length())
        .fold(0.0, f64::max);
    assert!(identity > 10.0 * worst, "{identity} vs {worst}");
}

/// Two spheres and a small separate part, as a scan of a body and a loose piece: every
/// decimation size leaves a proxy that cleaning keeps whole (no duplicate or degenerate
/// face: a small closed part must not fold into a double-sided triangle), and a proxy
/// registration carries over to the full source even when the proxy had a face that the
/// registrar's cleaning dropped.
#[test]
fn multi_part_sources_decimate_cleanly_and_carry_over_at_every_size() {
    use stablescore_mesh::clean::{CleanOptions, clean};
    use stablescore_register::RunControl;
    let mut v = Vec::new();
    let mut f = Vec::new();
    for (level, centre, scale) in [
        (3, DVec3::ZERO, 1.0),
        (2, DVec3::new(3.0, 0.0, 0.0), 0.6),
        (0, DVec3::new(0.0, 2.5, 0.0), 0.15),
    ] {
        let (pv, pf) = icosphere(level);
        let base = v.len() as u32;
        v.extend(pv.iter().map(|p| *p * scale + centre));
        f.extend(pf.iter().map(|t| t.map(|i| i + base)));
    }
    let full = Mesh::new(v, f);
    let (tv, tf) = icosphere(3);
    let target = Mesh::new(tv, tf);
    let cfg = RegisterConfig {
        lambda_normal: 0.0,
        iterations: 3,
        ..Default::default()
    };
    let dev = Device::flex().autodiff();
    let freg = Registrar::new(&full, &target, cfg.clone(), dev.clone(), ("f", "t")).unwrap();
    for target_faces in [4, 40, 100, 300, 700, 1200] {
        let d = decimate(
            &full.v,
            &full.f,
            &DecimateOptions {
                target_faces,
                ..Default::default()
            },
        )
        .unwrap();
        let proxy = Mesh::new(d.vertices(&full.v), d.faces.clone());
        let cleaned = clean(&proxy, &CleanOptions::default());
        assert_eq!(
            cleaned.mesh.f.len(),
            proxy.f.len(),
            "{target_faces}: cleaning dropped faces of the proxy"
        );
        // A duplicate face, as a dirty proxy could have: the registrar drops it and the
        // carry-over still lines up.
        let mut dirty = proxy.clone();
        dirty.f.push(dirty.f[0]);
        for p in [&proxy, &dirty] {
            let preg = Registrar::new(p, &target, cfg.clone(), dev.clone(), ("p", "t")).unwrap();
            let result = preg.run(&RunControl::default()).unwrap();
            let carry = ProxyDeformation::of(p, &result).unwrap();
            assert_eq!(carry.faces.len(), preg.source_faces().len());
            let field = carry_over(&carry, &freg).unwrap();
            assert_eq!(field.jacobians.len(), 9 * freg.source_faces().len());
            assert!(field.jacobians.iter().all(|x| x.is_finite()));
        }
    }
}
