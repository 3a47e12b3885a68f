use crate::common;

use std::path::Path;

use stablescore_apply::{
    ApplyError, Correspondence, load_correspondence, parse_correspondence, write_correspondence,
};

#[test]
fn write_then_load_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("correspondence.txt");
    let corr = Correspondence {
        face: vec![3, 0, 17],
        bary: vec![
            [0.1, 0.2, 0.7],
            [1.0, 0.0, 0.0],
            [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
        ],
    };
    write_correspondence(&path, &corr, "source: a.obj\ntarget: b.obj").unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.starts_with("# source: a.obj\n# target: b.obj\n"),
        "{text}"
    );
    let back = load_correspondence(&path, Some(3)).unwrap();
    assert_eq!(back, corr);
}

#[test]
fn identity_maps_every_vertex_to_itself() {
    let mesh = common::arm(8, 3);
    let corr = Correspondence::identity(&mesh);
    assert_eq!(corr.len(), mesh.v.len());
    corr.check_faces(mesh.f.len(), "identity").unwrap();
    assert_eq!(corr.points(&mesh), mesh.v);
}

#[test]
fn closest_points_on_the_same_mesh_reproduce_vertices() {
    let mesh = common::arm(8, 3);
    let corr = Correspondence::from_closest_points(&mesh.v, &mesh).unwrap();
    assert!(common::max_abs_diff(&corr.points(&mesh), &mesh.v) < 1e-12);
}

fn parse_err(text: &str, n: Option<usize>) -> String {
    let e = parse_correspondence(text, Path::new("dir/corr.txt"), n).unwrap_err();
    e.to_string()
}

#[test]
fn malformed_files_name_file_and_line() {
    let e = parse_err("# header\n0 0.5 0.5 0\n1 0.5 0.5\n", None);
    assert!(
        e.contains("dir/corr.txt") && e.contains("line 3") && e.contains("4 fields"),
        "{e}"
    );
    let e = parse_err("x 0.5 0.5 0\n", None);
    assert!(e.contains("line 1") && e.contains("face index 'x'"), "{e}");
    let e = parse_err("0 0.5 abc 0\n", None);
    assert!(e.contains("barycentric 'abc'"), "{e}");
    let e = parse_err("0 0.5 0.9 0\n", None);
    assert!(e.contains("not a point of the triangle"), "{e}");
    let e = parse_err("0 -0.5 1.5 0\n", None);
    assert!(e.contains("not a point of the triangle"), "{e}");
    let e = parse_err("0 NaN 0.5 0.5\n", None);
    assert!(e.contains("line 1"), "{e}");
    let e = parse_err("# only a header\n\n", None);
    assert!(e.contains("no correspondence lines"), "{e}");
    let e = parse_err("0 1 0 0\n0 0 1 0\n", Some(3));
    assert!(
        e.contains("dir/corr.txt")
            && e.contains("2 correspondence lines")
            && e.contains("3 vertices"),
        "{e}"
    );
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let e = load_correspondence(Path::new("/nonexistent/corr.txt"), None).unwrap_err();
    assert!(matches!(e, ApplyError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/corr.txt"));
}

#[test]
fn face_out_of_range_is_reported() {
    let corr = parse_correspondence("5 1 0 0\n", Path::new("c.txt"), None).unwrap();
    let e = corr.check_faces(5, "c.txt").unwrap_err().to_string();
    assert!(
        e.contains("c.txt") && e.contains("face 5") && e.contains("only 5 faces"),
        "{e}"
    );
}

/// A map file that is not a regular file (a folder; a device on Unix) is an error naming
/// it, never a read without end.
#[test]
fn a_map_path_that_is_not_a_regular_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut paths = vec![dir.path().to_path_buf()];
    if cfg!(unix) {
        paths.push(Path::new("/dev/zero").to_path_buf());
    }
    for p in paths {
        let err = load_correspondence(&p, None).unwrap_err().to_string();
        assert!(
            err.contains("not a regular file") && err.contains(&p.display().to_string()),
            "{err}"
        );
    }
}
