//! The 2D training sampler on the real template (needs the assets).

use std::sync::OnceLock;

use stablescore_data_gen::sampler2d::{SamplerConfig, TrainingSampler};
use stablescore_data_gen::{TemplateModel, ensure_assets};
use stablescore_render::BACKGROUND;

fn model() -> &'static TemplateModel {
    static M: OnceLock<TemplateModel> = OnceLock::new();
    M.get_or_init(|| TemplateModel::load_from(&ensure_assets().expect("assets")).expect("template"))
}

fn config() -> SamplerConfig {
    SamplerConfig {
        size: 256,
        ..Default::default()
    }
}

#[test]
fn matched_pixels_show_the_same_body_part() {
    let m = model();
    let s = TrainingSampler::new(m, config());
    // Coarse body region of every vertex (head, torso, arm/hand/leg/foot per side).
    let part = m.body_parts();
    let mut total = 0usize;
    let mut agree = 0usize;
    let mut close = 0usize;
    for seed in 0..12 {
        let x = s.sample(seed);
        assert!(!x.matches.is_empty(), "seed {seed}: no matches");
        for mt in &x.matches {
            let v = mt.vertex as usize;
            for (view, p) in [(&x.a, mt.a), (&x.b, mt.b)] {
                let pix = view.raster.index(p[0] as u32, p[1] as u32);
                let face = view.raster.face[pix];
                assert_ne!(face, BACKGROUND, "seed {seed}: match on background");
                assert!(view.mask[pix]);
                // The corner of the seen face with the largest barycentric weight.
                let bary = view.raster.bary[pix];
                let k = (0..3).max_by(|&i, &j| bary[i].total_cmp(&bary[j])).unwrap();
                let corner = m.faces[face as usize][k] as usize;
                total += 1;
                if part[corner] == part[v] {
                    agree += 1;
                }
                // The surface seen at the pixel is the vertex's neighbourhood: within a couple
                // of pixel footprints plus an edge length.
                let verts = if std::ptr::eq(view, &x.a) {
                    &x.vertices_a
                } else {
                    &x.vertices_b
                };
                let seen = view.raster.surface_point(pix, verts, &m.faces).unwrap();
                let footprint = view.camera.project(verts[v]).depth / view.camera.focal_px();
                if seen.distance(verts[v]) < 3.0 * footprint + 0.01 {
                    close += 1;
                }
            }
            // The vertex really projects to the recorded pixels.
            let qa = x.a.camera.project(x.vertices_a[v]);
            assert!((qa.x as f32 - mt.a[0]).abs() < 1e-3 && (qa.y as f32 - mt.a[1]).abs() < 1e-3);
        }
    }
    let frac = agree as f64 / total as f64;
    eprintln!(
        "matched pixels: {total}, same part {frac:.4}, near the vertex {:.4}",
        close as f64 / total as f64
    );
    assert!(
        frac > 0.99,
        "same body part for {frac:.4} of {total} matched pixels"
    );
    let frac = close as f64 / total as f64;
    assert!(
        frac > 0.995,
        "seen surface near the vertex for {frac:.4} of {total} matched pixels"
    );
}

#[test]
fn samples_are_deterministic_and_cameras_follow_the_prior() {
    let m = model();
    let s = TrainingSampler::new(m, config());
    let a = s.sample(42);
    let b = s.sample(42);
    assert_eq!(a.matches, b.matches);
    assert_eq!(a.a.normal, b.a.normal);
    let batch = s.batch(&(0..40).collect::<Vec<u64>>());
    let same = batch.iter().filter(|x| x.same_camera).count();
    assert!((8..=32).contains(&same), "same camera in {same}/40 samples");
    for x in &batch {
        if x.same_camera {
            assert_eq!(x.a.camera, x.b.camera);
        } else {
            assert_ne!(x.a.camera.eye, x.b.camera.eye);
        }
        // Elevation within the prior (-30..50 degrees) seen from the look-at target.
        for cam in [&x.a.camera, &x.b.camera] {
            let f = cam.forward();
            let el = (-f.y).asin().to_degrees();
            assert!((-31.0..=51.0).contains(&el), "elevation {el}");
        }
        // Renders: normals are unit on the mask, zero elsewhere; RGB present.
        for v in [&x.a, &x.b] {
            assert_eq!(v.normal.len(), 256 * 256);
            assert_eq!(v.rgb.len(), 256 * 256);
            let covered = v.mask.iter().filter(|&&b| b).count();
            assert!(covered > 500, "character covers {covered} pixels");
            for (n, &mk) in v.normal.iter().zip(&v.mask) {
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if mk {
                    assert!((l - 1.0).abs() < 1e-3);
                } else {
                    assert_eq!(l, 0.0);
                }
            }
        }
        assert!(x.matches.len() <= s.config.max_matches);
        assert!(
            x.matches
                .iter()
                .all(|m| (m.vertex as usize) < model().n_vertices())
        );
    }
}

#[test]
fn matches_feed_geodesic_lookups() {
    let m = model();
    let table = m
        .geodesic_table(stablescore_data_gen::geodesic_table::DEFAULT_SAMPLES)
        .unwrap();
    let s = TrainingSampler::new(m, config());
    let x = s.sample(3);
    let v0 = x.matches[0].vertex as usize;
    let far = x
        .matches
        .iter()
        .map(|mt| table.distance(v0, mt.vertex as usize))
        .fold(0.0f32, f32::max);
    assert!(far > 0.2, "matches span the body: farthest {far} m");
    assert_eq!(table.distance(v0, v0), 0.0);
}
