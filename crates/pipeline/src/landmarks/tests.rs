//! The parsers on hand-written files: each format, each error.

use super::*;

/// A unit square of two triangles in z = 0: corners 0 (0,0), 1 (1,0), 2 (1,1), 3 (0,1).
fn square(scale: f64) -> Mesh {
    Mesh::new(
        vec![
            DVec3::new(0.0, 0.0, 0.0) * scale,
            DVec3::new(1.0, 0.0, 0.0) * scale,
            DVec3::new(1.0, 1.0, 0.0) * scale,
            DVec3::new(0.0, 1.0, 0.0) * scale,
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )
}

fn sides(s: (&str, SideFormat), t: (&str, SideFormat)) -> anyhow::Result<Landmarks> {
    Landmarks::parse_sides(
        (s.0, "s.file", s.1),
        (t.0, "t.file", t.1),
        &square(1.0),
        &square(2.0),
    )
}

fn err(r: anyhow::Result<Landmarks>) -> String {
    format!("{:#}", r.expect_err("the file is refused"))
}

/// The error of a file of pairs (`json` or vertex lines) on `(source, target)`.
fn pairs_err(text: &str, what: &str, json: bool, (s, t): (&Mesh, &Mesh)) -> String {
    err(Landmarks::parse_pairs(text, what, json, s, t))
}

#[test]
fn wrap_point_is_a_u_plus_b_v_plus_c_rest_on_the_face_corners() {
    // Face 0 = (A, B, C) = ((0,0,0), (1,0,0), (1,1,0)); u = 0.2, v = 0.5:
    // P = 0.2 A + 0.5 B + 0.3 C = (0.8, 0.3, 0).
    let m = square(1.0);
    let p = wrap_point(0.0, 0.2, 0.5, m.f.len()).unwrap();
    assert_eq!(p.0, 0);
    assert!((p.1[0] - 0.2).abs() < 1e-12 && (p.1[1] - 0.5).abs() < 1e-12);
    assert!((p.1[2] - 0.3).abs() < 1e-12);
    let x = eval(&m, p);
    assert!(x.distance(DVec3::new(0.8, 0.3, 0.0)) < 1e-12, "{x}");
}

#[test]
fn wrap_json_unnamed_pairs_by_order_and_named_by_name() {
    let l = sides(
        ("[[0, 0.2, 0.5], [1, 0.0, 1.0]]", SideFormat::Json),
        ("[[1, 0.1, 0.1], [0, 1.0, 0.0]]", SideFormat::Json),
    )
    .unwrap();
    assert_eq!(l.len(), 2);
    assert_eq!(
        (l.pairs[0].name.as_str(), l.pairs[1].name.as_str()),
        ("1", "2")
    );
    assert_eq!(l.pairs[1].target, (0, [1.0, 0.0, 0.0]));
    // Named: the target file lists them in another order; pairing follows the names.
    let l = sides(
        (
            r#"{"hand": [0, 0.2, 0.5], "foot": [1, 0.0, 1.0]}"#,
            SideFormat::Json,
        ),
        (
            r#"{"foot": [0, 1.0, 0.0], "hand": [1, 0.1, 0.1]}"#,
            SideFormat::Json,
        ),
    )
    .unwrap();
    assert_eq!(l.pairs[0].name, "hand");
    assert_eq!(l.pairs[0].target.0, 1);
    assert_eq!(l.pairs[1].name, "foot");
    assert_eq!(l.pairs[1].target, (0, [1.0, 0.0, 0.0]));
}

#[test]
fn wrap_json_errors_name_the_point_and_why() {
    let ok = ("[[0, 0.2, 0.5]]", SideFormat::Json);
    let e = err(sides(("[[2, 0.2, 0.5]]", SideFormat::Json), ok));
    assert!(
        e.contains("s.file") && e.contains("point 1") && e.contains("out of range"),
        "{e}"
    );
    let e = err(sides(("[[0, 0.7, 0.5]]", SideFormat::Json), ok));
    assert!(e.contains("u + v = 1.2") && e.contains("> 1"), "{e}");
    let e = err(sides((r#"{"a": [0, -0.5, 0.5]}"#, SideFormat::Json), ok));
    assert!(
        e.contains("point \"a\"") && e.contains("not in [0, 1]"),
        "{e}"
    );
    let e = err(sides(("[[0.5, 0.2, 0.5]]", SideFormat::Json), ok));
    assert!(e.contains("not a whole number"), "{e}");
    let e = err(sides(("[[0, 0.2]]", SideFormat::Json), ok));
    assert!(e.contains("expected [face, u, v]"), "{e}");
    let e = err(sides(("[[0, 0.2, 0.5", SideFormat::Json), ok));
    assert!(e.contains("not JSON"), "{e}");
    let e = err(sides(("[]", SideFormat::Json), ok));
    assert!(e.contains("no landmarks"), "{e}");
    // JSON has no NaN literal; a huge exponent is infinite.
    let e = err(sides(("[[0, 1e999, 0.5]]", SideFormat::Json), ok));
    assert!(e.contains("not JSON") || e.contains("not finite"), "{e}");
}

#[test]
fn names_without_partner_duplicates_and_count_mismatch_are_errors() {
    let e = err(sides(
        (
            r#"{"hand": [0, 0.2, 0.5], "foot": [1, 0, 1]}"#,
            SideFormat::Json,
        ),
        (
            r#"{"hand": [0, 0.2, 0.5], "knee": [1, 0, 1]}"#,
            SideFormat::Json,
        ),
    ));
    assert!(e.contains("\"knee\"") && e.contains("no partner"), "{e}");
    let e = err(sides(
        (
            r#"{"hand": [0, 0.2, 0.5], "hand": [1, 0, 1]}"#,
            SideFormat::Json,
        ),
        (r#"{"hand": [0, 0.2, 0.5]}"#, SideFormat::Json),
    ));
    assert!(e.contains("also used"), "{e}");
    let e = err(sides(
        ("[[0, 0.2, 0.5], [1, 0, 1]]", SideFormat::Json),
        ("[[0, 0.2, 0.5]]", SideFormat::Json),
    ));
    assert!(e.contains("s.file has 2 points, t.file has 1"), "{e}");
}

#[test]
fn json_3d_points_are_projected_and_far_points_refused() {
    // (0.5, 0.25, 0.001) is 0.001 above face 0; the target square is twice as large.
    let l = sides(
        (r#"{"points": {"a": [0.5, 0.25, 0.001]}}"#, SideFormat::Json),
        (r#"{"points": {"a": [1.0, 0.5, 0.0]}}"#, SideFormat::Json),
    )
    .unwrap();
    let x = eval(&square(1.0), l.pairs[0].source);
    assert!(x.distance(DVec3::new(0.5, 0.25, 0.0)) < 1e-9, "{x}");
    let y = eval(&square(2.0), l.pairs[0].target);
    assert!(y.distance(DVec3::new(1.0, 0.5, 0.0)) < 1e-9, "{y}");
    // 0.1 from a square of diagonal sqrt(2): more than 2% of it.
    let e = err(sides(
        (r#"{"points": [[0.5, 0.25, 0.1]]}"#, SideFormat::Json),
        (r#"{"points": [[1.0, 0.5, 0.0]]}"#, SideFormat::Json),
    ));
    assert!(e.contains("point 1") && e.contains("from the mesh"), "{e}");
}

#[test]
fn meshlab_pp_points_are_read_projected_and_checked() {
    let pp = |pts: &str| {
        format!(
            "<!DOCTYPE PickedPoints>\n<PickedPoints>\n <DocumentData>\n  <DataFileName name=\"a.ply\"/>\n </DocumentData>\n{pts}</PickedPoints>\n"
        )
    };
    let s = pp(
        " <point x=\"0.9\" y=\"0.1\" z=\"0\" active=\"1\" name=\"tip\"/>\n <point x=\"0.1\" y=\"0.9\" z=\"0\" active=\"0\" name=\"off\"/>\n <point name='heel' x='0.1' y='0.8' z='0'/>\n",
    );
    let t = pp(
        " <point x=\"0.2\" y=\"1.6\" z=\"0\" name=\"heel\"/>\n <point x=\"1.8\" y=\"0.2\" z=\"0\" name=\"tip\"/>\n",
    );
    let l = sides((&s, SideFormat::MeshLab), (&t, SideFormat::MeshLab)).unwrap();
    let names: Vec<&str> = l.pairs.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["tip", "heel"], "the inactive point is skipped");
    let y = eval(&square(2.0), l.pairs[0].target);
    assert!(y.distance(DVec3::new(1.8, 0.2, 0.0)) < 1e-9, "{y}");
    let e = err(sides(
        (
            &pp(" <point x=\"0.5\" y=\"nan\" z=\"0\" name=\"a\"/>\n"),
            SideFormat::MeshLab,
        ),
        (&t, SideFormat::MeshLab),
    ));
    assert!(e.contains("line 6") && e.contains("not finite"), "{e}");
    let e = err(sides(
        (
            &pp(" <point x=\"0.5\" y=\"abc\" z=\"0\"/>\n"),
            SideFormat::MeshLab,
        ),
        (&t, SideFormat::MeshLab),
    ));
    assert!(e.contains("line 6") && e.contains("not a number"), "{e}");
    let e = err(sides(
        (
            &pp(" <point x=\"0.5\" z=\"0\" name=\"a\"/>\n"),
            SideFormat::MeshLab,
        ),
        (&t, SideFormat::MeshLab),
    ));
    assert!(e.contains("has no y="), "{e}");
    let e = err(sides(
        (
            &pp(" <point x=\"0.5\" y=\"0.5\" z=\"3\" name=\"a\"/>\n"),
            SideFormat::MeshLab,
        ),
        (&t, SideFormat::MeshLab),
    ));
    assert!(e.contains("line 6") && e.contains("from the mesh"), "{e}");
}

#[test]
fn csv_points_with_and_without_names_and_header() {
    let l = sides(
        (
            "name,x,y,z\nwrist,0.9,0.1,0\n\nankle,0.1,0.8,0 # heel\n",
            SideFormat::Csv,
        ),
        ("1.8,0.2,0\n0.2,1.6,0\n", SideFormat::Csv),
    )
    .unwrap();
    assert_eq!(l.pairs[0].name, "wrist");
    assert_eq!(l.pairs[1].name, "ankle");
    let x = eval(&square(1.0), l.pairs[1].source);
    assert!(x.distance(DVec3::new(0.1, 0.8, 0.0)) < 1e-9, "{x}");
    let e = err(sides(
        ("0.1,0.2\n", SideFormat::Csv),
        ("1,1,0\n", SideFormat::Csv),
    ));
    assert!(e.contains("line 1") && e.contains("expected x,y,z"), "{e}");
    let e = err(sides(
        ("0.1,0.2,0\n0.1,inf,0\n", SideFormat::Csv),
        ("1,1,0\n1,1,0\n", SideFormat::Csv),
    ));
    assert!(e.contains("line 2") && e.contains("not finite"), "{e}");
}

#[test]
fn vertex_pair_lines_and_their_errors() {
    let (s, t) = (square(1.0), square(2.0));
    let l = Landmarks::parse_pairs("# src tgt\n0 2\n3\t1\n", "p.txt", false, &s, &t).unwrap();
    assert_eq!(l.len(), 2);
    assert!(eval(&s, l.pairs[1].source).distance(s.v[3]) < 1e-12);
    assert!(eval(&t, l.pairs[0].target).distance(t.v[2]) < 1e-12);
    let e = pairs_err("0 2\n4 1\n", "p.txt", false, (&s, &t));
    assert!(
        e.contains("p.txt: line 2") && e.contains("source vertex 4 is out of range"),
        "{e}"
    );
    let e = pairs_err("0 -1\n", "p.txt", false, (&s, &t));
    assert!(
        e.contains("line 1") && e.contains("not a whole number"),
        "{e}"
    );
    let e = pairs_err("0 1 2\n", "p.txt", false, (&s, &t));
    assert!(e.contains("expected `source_vertex target_vertex`"), "{e}");
    // A vertex no face uses has no surface point.
    let mut stray = s.clone();
    stray.v.push(DVec3::splat(9.0));
    let e = pairs_err("4 0\n", "p.txt", false, (&stray, &t));
    assert!(e.contains("used by no face"), "{e}");
}

#[test]
fn one_json_file_holds_both_sides() {
    let (s, t) = (square(1.0), square(2.0));
    let text = r#"{"source": {"a": [0, 0.2, 0.5]}, "target": {"points": {"a": [1.0, 0.5, 0.0]}}}"#;
    let l = Landmarks::parse_pairs(text, "both.json", true, &s, &t).unwrap();
    assert_eq!(l.pairs[0].name, "a");
    assert!(eval(&t, l.pairs[0].target).distance(DVec3::new(1.0, 0.5, 0.0)) < 1e-9);
    let e = pairs_err(
        r#"{"source": [[5, 0, 0]], "target": [[0, 0, 0]]}"#,
        "both.json",
        true,
        (&s, &t),
    );
    assert!(
        e.contains("both.json (source): point 1") && e.contains("out of range"),
        "{e}"
    );
    let e = pairs_err(r#"{"source": []}"#, "both.json", true, (&s, &t));
    assert!(e.contains("both.json") && e.contains("target"), "{e}");
}

#[test]
fn files_are_read_bounded_and_formats_come_from_the_ending() {
    let dir = tempfile::tempdir().unwrap();
    let (s, t) = (square(1.0), square(2.0));
    let sp = dir.path().join("s.json");
    let tp = dir.path().join("t.csv");
    std::fs::write(&sp, "[[0, 0.2, 0.5]]").unwrap();
    std::fs::write(&tp, "1.0,0.5,0\n").unwrap();
    let l = Landmarks::load_sides(&sp, &tp, &s, &t).unwrap();
    assert_eq!(l.len(), 1);
    let e = format!(
        "{:#}",
        Landmarks::load_sides(&sp, &dir.path().join("t.xyz"), &s, &t).unwrap_err()
    );
    assert!(e.contains("unknown landmark format"), "{e}");
    let e = format!("{:#}", Landmarks::load(dir.path(), &s, &t).unwrap_err());
    assert!(e.contains("cannot read landmarks"), "{e}");
}

#[test]
fn written_wrap_json_and_pp_read_back_as_the_same_landmarks() {
    let (s, t) = (square(1.0), square(2.0));
    let l = sides(
        (
            r#"{"a \"quoted\" <name>": [0, 0.2, 0.5], "b": [1, 0.0, 1.0]}"#,
            SideFormat::Json,
        ),
        (
            r#"{"b": [0, 1.0, 0.0], "a \"quoted\" <name>": [1, 0.1, 0.1]}"#,
            SideFormat::Json,
        ),
    )
    .unwrap();
    let wrap = |target: bool| {
        wrap_json(
            l.pairs
                .iter()
                .map(|p| (p.name.as_str(), if target { p.target } else { p.source })),
        )
    };
    let pp = |target: bool, m: &Mesh| {
        meshlab_pp(l.pairs.iter().map(|p| {
            let x = eval(m, if target { p.target } else { p.source });
            (p.name.as_str(), x.to_array())
        }))
    };
    let again = sides(
        (&wrap(false), SideFormat::Json),
        (&wrap(true), SideFormat::Json),
    )
    .unwrap();
    assert_eq!(again, l);
    let from_pp = sides(
        (&pp(false, &s), SideFormat::MeshLab),
        (&pp(true, &t), SideFormat::MeshLab),
    )
    .unwrap();
    for (a, b) in from_pp.pairs.iter().zip(&l.pairs) {
        assert_eq!(a.name, b.name);
        assert!(eval(&s, a.source).distance(eval(&s, b.source)) < 1e-12);
        assert!(eval(&t, a.target).distance(eval(&t, b.target)) < 1e-12);
    }
}
