//! `register` with landmarks, end to end: the files are read, the landmarks are reported
//! with their residuals, a wrong one is found (and refused with `--strict-landmarks`), and
//! a bad file is an error naming it.

use std::path::Path;

use stablescore_mesh::Mesh;
use stablescore_register::shapes::{bend_stretch, closed_cylinder};

use crate::common;
use common::{ok, run};

/// A closed cylinder and a bent, stretched copy (same vertex order: the identity is the
/// truth), in `dir`; returns the source.
fn write_pair(dir: &Path) -> Mesh {
    let (v, f) = closed_cylinder(24, 12, 2.0);
    let src = Mesh::new(v.clone(), f.clone());
    let tgt = Mesh::new(v.iter().map(|&p| bend_stretch(p, 1.2, 0.2)).collect(), f);
    stablescore_mesh::io::save(&dir.join("source.obj"), &src).unwrap();
    stablescore_mesh::io::save(&dir.join("target.obj"), &tgt).unwrap();
    src
}

/// A temporary folder holding the pair of [`write_pair`], and the source.
fn pair_in_tmp() -> (tempfile::TempDir, Mesh) {
    let tmp = tempfile::tempdir().unwrap();
    let src = write_pair(tmp.path());
    (tmp, src)
}

/// Six landmarks spread over the source (indices), each paired with itself.
fn spread(src: &Mesh) -> Vec<(usize, usize)> {
    let n = src.v.len();
    (0..6).map(|k| k * (n - 1) / 5).map(|i| (i, i)).collect()
}

fn register(dir: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let (s, t) = (dir.join("source.obj"), dir.join("target.obj"));
    let mut args = vec![
        "register",
        common::s(&s),
        common::s(&t),
        "--out",
        common::s(out),
        "--quiet",
        "--orientation",
        "off",
        "--guidance",
        "none",
        "--iters",
        "150",
    ];
    args.extend_from_slice(extra);
    run(&args)
}

/// Asserts that the run failed and that its stderr says all of `wants`.
fn refused(o: &std::process::Output, wants: &[&str]) {
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted: {stderr}");
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    for w in wants {
        assert!(stderr.contains(w), "no {w:?} in: {stderr}");
    }
}

fn write_pairs(path: &Path, pairs: &[(usize, usize)]) {
    let text: String = pairs.iter().map(|(a, b)| format!("{a} {b}\n")).collect();
    std::fs::write(path, text).unwrap();
}

#[test]
fn landmarks_are_pulled_reported_and_a_wrong_one_found() {
    let (tmp, src) = pair_in_tmp();
    let dir = tmp.path();
    let good = spread(&src);
    let file = dir.join("pairs.txt");
    write_pairs(&file, &good);
    let out = dir.join("good");
    ok(&register(dir, &out, &["--landmarks", common::s(&file)]));
    let r: serde_json::Value = common::read_json(&out.join("report.json"));
    let res = r["landmarks"]["residuals"].as_array().expect("residuals");
    assert_eq!(res.len(), 6);
    assert_eq!(res[0]["name"], "1");
    for x in res {
        let d = x["distance_x100"].as_f64().unwrap();
        assert!(d < 5.0, "residual {d} x100 of a right landmark: {x}");
    }
    assert_eq!(
        r["landmarks"]["check"]["wrong"].as_array().unwrap().len(),
        0
    );
    assert_eq!(r["plan"]["landmarks"]["weight"], 20.0);
    assert!(out.join("preview.png").is_file());
    // The landmarks used, written back as Wrap JSON and MeshLab .pp, read back the same.
    let again = |a: &str, b: &str| {
        let (a, b) = (out.join(a), out.join(b));
        let s = stablescore_mesh::io::load(&dir.join("source.obj")).unwrap();
        let t = stablescore_mesh::io::load(&dir.join("target.obj")).unwrap();
        stablescore_pipeline::landmarks::Landmarks::load_sides(&a, &b, &s, &t).unwrap()
    };
    let wrap = again("landmarks_source.json", "landmarks_target.json");
    let pp = again("landmarks_source.pp", "landmarks_target.pp");
    assert_eq!(wrap.len(), 6);
    assert_eq!(pp.len(), 6);
    assert_eq!(wrap.pairs[0].name, "1");

    // Landmark 3 (a third of the way along the cylinder) sent to landmark 1's place at
    // one end: its distances along the cylinder to the others no longer agree.
    let far = good[0].0;
    let mut bad = good.clone();
    bad[2].1 = far;
    write_pairs(&file, &bad);
    let out = dir.join("bad");
    let o = register(dir, &out, &["--landmarks", common::s(&file)]);
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("landmark \"3\" disagrees"), "{stderr}");
    let r: serde_json::Value = common::read_json(&out.join("report.json"));
    let wrong = r["landmarks"]["check"]["wrong"].as_array().unwrap();
    assert_eq!(wrong.len(), 1, "{wrong:?}");
    assert_eq!(wrong[0]["name"], "3");
    assert!(r["landmarks"]["residuals"][2]["weight"].as_f64().unwrap() < 1.0);

    let o = register(
        dir,
        &dir.join("strict"),
        &["--landmarks", common::s(&file), "--strict-landmarks"],
    );
    refused(&o, &["landmark \"3\"", "strict"]);
}

#[test]
fn a_bad_landmark_file_is_an_error_naming_it_and_the_line() {
    let (tmp, src) = pair_in_tmp();
    let dir = tmp.path();
    let file = dir.join("lm.txt");
    std::fs::write(&file, format!("0 0\n{} 1\n", src.v.len() + 5)).unwrap();
    let o = register(dir, &dir.join("out"), &["--landmarks", common::s(&file)]);
    refused(&o, &["lm.txt: line 2", "out of range"]);
    // Two files, one per mesh: a Wrap JSON on the source and CSV points on the target.
    let (s, t) = (dir.join("s.json"), dir.join("t.csv"));
    std::fs::write(&s, "[[0, 0.2, 0.3]]").unwrap();
    std::fs::write(&t, "99,99,99\n").unwrap();
    let o = register(
        dir,
        &dir.join("out2"),
        &[
            "--source-landmarks",
            common::s(&s),
            "--target-landmarks",
            common::s(&t),
        ],
    );
    refused(&o, &["t.csv: line 1", "from the mesh"]);
}

#[test]
fn batch_reads_each_pairs_landmarks_from_its_manifest() {
    let (tmp, src) = pair_in_tmp();
    let dir = tmp.path();
    write_pairs(&dir.join("lm.txt"), &spread(&src));
    let manifest = dir.join("m.json");
    std::fs::write(
        &manifest,
        r#"[{"source": "source.obj", "target": "target.obj", "out": "with", "landmarks": "lm.txt"},
            {"source": "source.obj", "target": "target.obj", "out": "without"}]"#,
    )
    .unwrap();
    let out = dir.join("out");
    ok(&run(&[
        "batch",
        common::s(&manifest),
        "--out",
        common::s(&out),
        "--guidance",
        "none",
        "--iters",
        "40",
        "--quiet",
    ]));
    let with: serde_json::Value = common::read_json(&out.join("with/report.json"));
    assert_eq!(with["landmarks"]["residuals"].as_array().unwrap().len(), 6);
    let done: serde_json::Value = common::read_json(&out.join("with/done.json"));
    assert!(
        done["landmarks"].as_str().unwrap().ends_with("lm.txt"),
        "{done}"
    );
    let without: serde_json::Value = common::read_json(&out.join("without/report.json"));
    assert!(without["landmarks"].is_null(), "{}", without["landmarks"]);
    // Both forms at once are refused, naming the manifest and the pair.
    std::fs::write(
        &manifest,
        r#"[{"source": "source.obj", "target": "target.obj", "landmarks": "lm.txt", "source_landmarks": "a.json", "target_landmarks": "b.json"}]"#,
    )
    .unwrap();
    let o = run(&[
        "batch",
        common::s(&manifest),
        "--out",
        common::s(&out),
        "--quiet",
    ]);
    refused(&o, &["m.json: pair 0", "not both"]);
}

#[test]
fn the_landmarks_guidance_registers_with_no_model_and_needs_landmarks() {
    let (tmp, src) = pair_in_tmp();
    let dir = tmp.path();
    // Without landmarks: refused, saying what is missing.
    let o = run(&[
        "register",
        common::s(&dir.join("source.obj")),
        common::s(&dir.join("target.obj")),
        "--out",
        common::s(&dir.join("none")),
        "--guidance",
        "landmarks",
        "--quiet",
    ]);
    refused(&o, &["landmarks guidance needs landmarks"]);
    let lm = dir.join("pairs.txt");
    write_pairs(&lm, &spread(&src));
    let out = dir.join("out");
    let o = run(&[
        "register",
        common::s(&dir.join("source.obj")),
        common::s(&dir.join("target.obj")),
        "--out",
        common::s(&out),
        "--guidance",
        "landmarks",
        "--landmarks",
        common::s(&lm),
        "--iters",
        "150",
        "--quiet",
    ]);
    ok(&o);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("orientation from the landmarks"),
        "{stderr}"
    );
    let report: serde_json::Value = common::read_json(&out.join("report.json"));
    assert_eq!(report["plan"]["guidance"], "landmarks");
    // The cylinder and its bent copy face the same way: the fit's turn is small, kept as
    // aligned.
    assert_eq!(report["orientation"]["path"], "landmarks: aligned");
    let orient = report["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["stage"] == "orient")
        .unwrap();
    assert_eq!(orient["metrics"]["landmarks_used"], 6.0);
    let residuals = report["landmarks"]["residuals"].as_array().unwrap();
    assert_eq!(residuals.len(), 6);
    for r in residuals {
        assert!(r["distance_x100"].as_f64().unwrap() < 5.0, "{r}");
    }
}

#[test]
fn landmarks_suggest_puts_the_template_tips_on_a_body() {
    let tmp = tempfile::tempdir().unwrap();
    let pairs = tmp.path().join("pairs");
    ok(&run(&[
        "gen-pairs",
        "--out",
        common::s(&pairs),
        "--n",
        "1",
        "--seed",
        "4242",
        "--tier",
        "noniso",
    ]));
    let target = pairs.join("pair_000/target.obj");
    let out = tmp.path().join("lm/suggested.json");
    let o = run(&[
        "landmarks",
        "suggest",
        common::s(&target),
        "--out",
        common::s(&out),
        "--extra",
        "2",
        "--quiet",
    ]);
    let stdout = ok(&o);
    for name in [
        "head",
        "hand_left",
        "hand_right",
        "foot_left",
        "foot_right",
        "point_7",
    ] {
        assert!(stdout.contains(name), "{name} missing: {stdout}");
    }
    assert!(out.with_extension("pp").is_file());
    assert!(tmp.path().join("lm/suggested.json.png").is_file());
    // The target is the template posed and reshaped (its vertex i is the template's):
    // each tip lands near its true vertex.
    let mesh = stablescore_mesh::io::load(&target).unwrap();
    let template = stablescore_data_gen::TemplateModel::load().unwrap();
    let rest = template.mesh(
        &stablescore_data_gen::ShapeParams::default(),
        &stablescore_data_gen::Pose::rest(),
    );
    let truth =
        stablescore_data_gen::landmarks::template_landmarks(&rest, &template.body_parts(), 2)
            .unwrap();
    let pp = std::fs::read_to_string(out.with_extension("pp")).unwrap();
    let scale = mesh.area().sqrt();
    for (name, i) in &truth[..5] {
        let line = pp
            .lines()
            .find(|l| l.contains(&format!("name=\"{name}\"")))
            .unwrap_or_else(|| panic!("{name} not in {pp}"));
        let num = |key: &str| -> f64 {
            let rest = line.split(&format!("{key}=\"")).nth(1).unwrap();
            rest.split('"').next().unwrap().parse().unwrap()
        };
        let p = glam::DVec3::new(num("x"), num("y"), num("z"));
        let miss = p.distance(mesh.v[*i as usize]) / scale;
        assert!(
            miss < 0.1,
            "{name}: {miss:.3} of sqrt(area) from its true vertex"
        );
    }
    // The file is one that register reads, paired by name with itself.
    let back =
        stablescore_pipeline::landmarks::Landmarks::load_sides(&out, &out, &mesh, &mesh).unwrap();
    assert_eq!(back.len(), 7);
}
