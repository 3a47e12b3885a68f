//! End-to-end tests of the `stablescore` binary: `info`, `render` and error handling.

use std::path::Path;

use crate::common;
use common::{ok, run, s};

/// A unit cube as OBJ with quads (8 vertices, 12 triangles once split).
const CUBE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n";

const CUBE_OFF: &str = "OFF\n8 6 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n\
4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 1 2 6 5\n4 2 3 7 6\n4 3 0 4 7\n";

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `info --json PATH`, which must succeed and report the unit cube: 12 faces, one
/// component, area 6 within `tol`. Returns the report.
fn info_cube(path: &Path, what: &str, tol: f64) -> serde_json::Value {
    let j: serde_json::Value =
        serde_json::from_str(&ok(&run(&["info", "--json", s(path)]))).unwrap();
    assert_eq!(j["faces"], 12, "{what}");
    assert_eq!(j["components"], 1, "{what}");
    assert!((j["area"].as_f64().unwrap() - 6.0).abs() < tol, "{what}");
    j
}

#[test]
fn info_reports_cube_topology_for_obj_and_off() {
    let dir = tempfile::tempdir().unwrap();
    for (name, text) in [("cube.obj", CUBE_OBJ), ("cube.off", CUBE_OFF)] {
        let p = write(dir.path(), name, text);
        let j = info_cube(&p, name, 1e-9);
        assert_eq!(j["vertices"], 8, "{name}");
        assert_eq!(j["boundary_loops"].as_array().unwrap().len(), 0, "{name}");
        assert_eq!(j["non_manifold_edges"], 0, "{name}");
    }
}

#[test]
fn info_converts_through_ply_and_glb() {
    // Write the cube through the library as PLY and GLB, then inspect with the CLI.
    let dir = tempfile::tempdir().unwrap();
    let obj = write(dir.path(), "cube.obj", CUBE_OBJ);
    let mesh = stablescore_mesh::io::load(&obj).unwrap();
    for ext in ["ply", "glb"] {
        let p = dir.path().join(format!("cube.{ext}"));
        stablescore_mesh::io::save(&p, &mesh).unwrap();
        info_cube(&p, ext, 1e-5);
    }
}

#[test]
fn render_writes_one_png_per_view_with_the_object_centred() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "cube.obj", CUBE_OBJ);
    let out_dir = dir.path().join("renders");
    for mode in ["normal", "mask", "depth", "rgb"] {
        let out = run(&[
            "render",
            s(&p),
            "--out",
            s(&out_dir),
            "--size",
            "64",
            "--views",
            "0:0,90:0,45:30",
            "--mode",
            mode,
        ]);
        ok(&out);
        for i in 0..3 {
            let png = out_dir.join(format!("view_{i:02}_{mode}.png"));
            let img = image::open(&png).unwrap().to_luma8();
            assert_eq!(img.dimensions(), (64, 64));
            if mode == "mask" {
                // The cube fills the image centre and leaves the corners empty.
                assert!(img.get_pixel(32, 32)[0] > 128, "{mode} view {i} centre");
                assert_eq!(img.get_pixel(0, 0)[0], 0, "{mode} view {i} corner");
            }
        }
    }
}

#[test]
fn bad_inputs_fail_with_a_message_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("empty.obj", ""),
        ("nan.obj", "v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n"),
        ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"),
        ("trunc.off", "OFF\n8 6 0\n0 0 0\n1 0 0\n"),
        ("cube.xyz", CUBE_OBJ),
    ];
    for (name, text) in cases {
        let p = write(dir.path(), name, text);
        let out = run(&["info", s(&p)]);
        assert!(!out.status.success(), "{name} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(name),
            "{name}: error does not name the file: {err}"
        );
        assert!(!err.contains("panicked"), "{name}: panicked: {err}");
    }
    let out = run(&["info", s(&dir.path().join("missing.obj"))]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.obj"));
    let p = write(dir.path(), "ok.obj", CUBE_OBJ);
    let out = run(&["render", s(&p), "--out", s(dir.path()), "--views", "0:zz"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("0:zz"));
}

/// A textured triangle pair of quads (a square) as OBJ naming `mtllib`.
fn square_obj(mtllib: &str) -> String {
    format!(
        "mtllib {mtllib}\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
         usemtl m\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    )
}

/// A file outside the mesh's folder, named by the mesh, is never read: `info` returns at
/// once with an error (a glTF buffer) or a warning (a texture) naming the reference, and
/// `transfer retopo` does not embed an outside texture in the GLB it writes.
#[test]
fn references_that_leave_the_folder_are_refused_and_never_reach_the_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let asset = tmp.path().join("asset");
    let private = tmp.path().join("private");
    std::fs::create_dir_all(&asset).unwrap();
    std::fs::create_dir_all(&private).unwrap();
    // /dev/zero as a glTF buffer, absolute and by climbing out.
    for uri in ["/dev/zero", "../../../../../../../../../dev/zero"] {
        let g = write(
            &asset,
            "zero.gltf",
            &format!(
                r#"{{"asset": {{"version": "2.0"}}, "buffers": [{{"byteLength": 36, "uri": "{uri}"}}]}}"#
            ),
        );
        let out = run(&["info", s(&g)]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success());
        assert!(
            err.contains("zero.gltf") && err.contains(uri) && err.contains("refused"),
            "{err}"
        );
        // Allowed outside references still refuse a device.
        let out = run(&["info", "--allow-external-refs", s(&g)]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("not a regular file"),
            "{err}"
        );
    }
    // A private image beside the folder, named by the source's material library.
    let secret = image::RgbaImage::from_pixel(4, 4, image::Rgba([201, 7, 99, 255]));
    secret.save(private.join("secret.png")).unwrap();
    write(&asset, "m.mtl", "newmtl m\nmap_Kd ../private/secret.png\n");
    let src = write(&asset, "source.obj", &square_obj("m.mtl"));
    let out = run(&["info", s(&src)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning:")
            && err.contains("source.obj")
            && err.contains("../private/secret.png"),
        "{err}"
    );
    let plain = write(&asset, "plain.obj", &square_obj("none.mtl"));
    // `transfer retopo` of the plain square with the source's appearance into `dir`.
    let retopo = |dir: &Path, extra: &[&str]| {
        let mut args = vec!["transfer", "retopo"];
        args.extend_from_slice(extra);
        args.extend(["--registered", s(&plain), "--source", s(&src)]);
        args.extend(["--target", s(&plain), "--out", s(dir)]);
        ok(&run(&args));
    };
    let dir = tmp.path().join("retopo");
    retopo(&dir, &[]);
    let glb = std::fs::read(dir.join("registered.glb")).unwrap();
    let secret_png = std::fs::read(private.join("secret.png")).unwrap();
    assert!(
        !glb.windows(secret_png.len())
            .any(|w| w == secret_png.as_slice()),
        "the outside texture was embedded"
    );
    let m = stablescore_mesh::io::load(&dir.join("registered.glb")).unwrap();
    assert!(m.texture.is_none(), "the outside texture was embedded");
    // With the opt-in it is read, so the check above would see it.
    let dir2 = tmp.path().join("retopo_allowed");
    retopo(&dir2, &["--allow-external-refs"]);
    let m = stablescore_mesh::io::load(&dir2.join("registered.glb")).unwrap();
    let color = m.texture.as_ref().map(|t| t.get_pixel(0, 0).0);
    assert_eq!(color, Some([201, 7, 99, 255]));
}
