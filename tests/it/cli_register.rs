//! End-to-end tests of `register`, `eval` and `demo` through the binary.

use std::path::Path;

use stablescore_mesh::Mesh;
use stablescore_register::shapes::{bend_stretch, closed_cylinder};

use crate::common;
use common::{ok, run};

/// A temporary folder with `source.obj`, a closed cylinder, `target.obj`, a bent,
/// stretched copy (same vertex order), and `gt.txt`, the identity.
fn pair_dir() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (v, f) = closed_cylinder(24, 12, 2.0);
    let src = Mesh::new(v.clone(), f.clone());
    let tgt = Mesh::new(v.iter().map(|&p| bend_stretch(p, 1.2, 0.2)).collect(), f);
    stablescore_mesh::io::save(&dir.join("source.obj"), &src).unwrap();
    stablescore_mesh::io::save(&dir.join("target.obj"), &tgt).unwrap();
    let gt: String = (0..v.len()).map(|i| format!("{i}\n")).collect();
    std::fs::write(dir.join("gt.txt"), gt).unwrap();
    tmp
}

fn eval_mean(dir: &Path, out: &Path) -> f64 {
    let s = ok(&run(&[
        "eval",
        "--source",
        dir.join("source.obj").to_str().unwrap(),
        "--target",
        dir.join("target.obj").to_str().unwrap(),
        "--pred",
        out.join("correspondence.txt").to_str().unwrap(),
        "--gt",
        dir.join("gt.txt").to_str().unwrap(),
        "--json",
    ]));
    let j: serde_json::Value = serde_json::from_str(&s).unwrap();
    j["mean"].as_f64().unwrap()
}

/// `register DIR/source.obj DIR/target.obj --out OUT --quiet --orientation off EXTRA...`,
/// which must succeed (the pair faces the same way; orientation has tests of its own).
fn register_with(dir: &Path, out: &Path, extra: &[&str]) {
    let (src, tgt) = (dir.join("source.obj"), dir.join("target.obj"));
    let mut args = vec![
        "register",
        src.to_str().unwrap(),
        tgt.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--orientation",
        "off",
    ];
    args.extend_from_slice(extra);
    ok(&run(&args));
}

/// The error of the starting point, registered into `DIR/start`: one iteration, the
/// rigid unit-frame alignment only (without the patch fit, which would already refine it).
fn start_error(dir: &Path) -> f64 {
    let start = dir.join("start");
    register_with(
        dir,
        &start,
        &["--guidance", "none", "--iters", "1", "--no-patch-fit"],
    );
    eval_mean(dir, &start)
}

fn register_none(dir: &Path, out: &Path, iters: &str) {
    register_with(dir, out, &["--guidance", "none", "--iters", iters]);
}

fn report(out: &Path) -> serde_json::Value {
    common::read_json(&out.join("report.json"))
}

#[test]
fn geometry_only_registration_writes_outputs_and_reduces_the_error() {
    let tmp = pair_dir();
    let dir = tmp.path();
    let before = start_error(dir);
    let out = dir.join("out");
    register_none(dir, &out, "600");
    for f in common::REGISTER_OUTPUTS {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let n = stablescore_mesh::io::load(&dir.join("source.obj"))
        .unwrap()
        .v
        .len();
    let corr = std::fs::read_to_string(out.join("correspondence.txt")).unwrap();
    assert_eq!(corr.lines().filter(|l| !l.starts_with('#')).count(), n);
    let after = eval_mean(dir, &out);
    assert!(
        after < 0.6 * before && after < 3.0,
        "error x100 before {before}, after {after}"
    );
}

#[test]
fn flow_guided_registration_runs_with_the_embedded_model() {
    let tmp = pair_dir();
    let dir = tmp.path();
    let out = dir.join("out");
    register_with(dir, &out, &["--iters", "50", "--views", "0:0,90:0"]);
    let report = report(&out);
    assert_eq!(report["plan"]["guidance"], "flow");
    assert!(report["final_losses"]["flow"].as_f64().unwrap().is_finite());
    assert!(out.join("flow/view_00_matches.png").exists());
    assert!(out.join("flow/view_01_flow.png").exists());
    // The layout prior placed the source from the filter's anchors, unless switched off.
    let timings = &report["timings"]["pipeline_s"];
    assert!(
        timings["prior_matches"].as_f64().unwrap() > 0.0,
        "{timings}"
    );
    let off = dir.join("off");
    register_with(
        dir,
        &off,
        &["--iters", "50", "--views", "0:0,90:0", "--no-layout-prior"],
    );
    let report = self::report(&off);
    assert!(
        report["timings"]["pipeline_s"]
            .get("prior_matches")
            .is_none()
    );
}

#[test]
fn ablation_variants_vertex_deform_and_corr3d_guidance_run() {
    let tmp = pair_dir();
    let dir = tmp.path();
    // Without the patch fit, so that the deformation alone is measured.
    let before = start_error(dir);
    // Per-vertex displacement baseline (geometry only): reduces the error too.
    let vert = dir.join("vertex");
    register_with(
        dir,
        &vert,
        &[
            "--guidance",
            "none",
            "--deform",
            "vertex",
            "--iters",
            "400",
            "--no-patch-fit",
        ],
    );
    let r = report(&vert);
    assert_eq!(r["plan"]["register"]["deform"], "vertex");
    assert!(r["final_losses"]["laplacian"].as_f64().unwrap().is_finite());
    assert!(r["final_losses"].get("shear").is_none());
    let after = eval_mean(dir, &vert);
    assert!(after < 0.8 * before, "vertex mode: {before} -> {after}");

    // 3D-correspondence guidance without the shear term.
    let c3 = dir.join("corr3d");
    register_with(
        dir,
        &c3,
        &[
            "--guidance",
            "corr3d",
            "--no-shear",
            "--iters",
            "30",
            "--views",
            "0:0,90:0,180:0",
        ],
    );
    let r = report(&c3);
    assert_eq!(r["plan"]["guidance"], "corr3d");
    assert_eq!(r["plan"]["register"]["lambda_shear"], 0.0);
    assert!(r["corr3d_matches"].as_u64().unwrap() > 0);
    assert!(r["final_losses"]["corr3d"].as_f64().unwrap().is_finite());
}

#[test]
fn a_printed_plan_runs_as_printed_and_bad_plans_are_refused_naming_the_file() {
    let tmp = pair_dir();
    let dir = tmp.path();
    // The same flags print the same plan in every command.
    let flags = [
        "--print-plan",
        "--guidance",
        "none",
        "--iters",
        "40",
        "--no-retry",
        "--no-patch-fit",
    ];
    let printed = ok(&run(&[&["register"][..], &flags].concat()));
    for cmd in [
        vec!["batch", "--out", "unused"],
        vec!["demo", "--out", "unused"],
        vec!["bench-accuracy"],
    ] {
        let other = ok(&run(&[&cmd[..], &flags].concat()));
        assert_eq!(other, printed, "{cmd:?}");
    }
    let plan = dir.join("plan.toml");
    std::fs::write(&plan, &printed).unwrap();
    let out = dir.join("out");
    register_with(dir, &out, &["--plan", plan.to_str().unwrap()]);
    let r = report(&out);
    let names: Vec<&str> = r["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    // `--orientation off` (register_with) dropped the orientation stage; the rest as printed.
    assert_eq!(names, ["frame", "register_proxy", "register_fine"]);
    assert_eq!(r["plan"]["register"]["iterations"], 40);
    assert_eq!(r["iterations_run"], 40);

    for (text, expect) in [
        ("guidance = \"flow\"\nbogus = 1\n", "unknown field `bogus`"),
        (
            "[[stages]]\nstage = \"patch_fit\"\n[[stages]]\nstage = \"register\"\nresolution = \"full\"\n",
            "cannot come after",
        ),
        (
            "[[stages]]\nstage = \"frame\"\nup = \"sideways\"\n",
            "unknown up axis",
        ),
    ] {
        std::fs::write(&plan, text).unwrap();
        let o = run(&["register", "--print-plan", "--plan", plan.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{text}");
        assert!(
            err.contains("plan.toml") && err.contains(expect),
            "{text}: {err}"
        );
    }
}

#[test]
fn register_rejects_bad_input_naming_the_file() {
    let tmp = pair_dir();
    let dir = tmp.path();
    std::fs::write(dir.join("bad.obj"), "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n").unwrap();
    let out = run(&[
        "register",
        dir.join("source.obj").to_str().unwrap(),
        dir.join("bad.obj").to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.obj"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn demo_makes_scores_and_writes_a_template_pair() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let s = ok(&run(&[
        "demo",
        "--out",
        out.to_str().unwrap(),
        // Enough for the shipped coarse-to-fine schedule (proxy, then 300 fine iterations)
        // on this real-size pair (26.7k faces).
        "--iters",
        "620",
        "--quiet",
    ]));
    assert!(s.contains("mean geodesic error x100"), "{s}");
    for f in [
        "source.obj",
        "target.obj",
        "gt.txt",
        "registered.obj",
        "preview.png",
        "report.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let report = self::report(&out);
    let ran: Vec<&str> = report["stages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s.get("note").is_none() || s["stage"] == "frame")
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(
        ran,
        [
            "frame",
            "orient",
            "register_proxy",
            "retry",
            "register_fine",
            "patch_fit"
        ],
        "{}",
        report["stages"]
    );
    // Against the no-op baseline, measured once: one iteration without the patch fit is
    // the rough alignment alone, 12.46 on this pair (`stablescore demo --out D --iters 1
    // --no-patch-fit --orientation off`; 150 iterations at full resolution give 1.75).
    let before = 12.46;
    let after = report["geodesic_error_x100"]["mean"].as_f64().unwrap();
    assert!(
        after.is_finite() && after > 0.0 && after < 0.25 * before,
        "error x100 from the rough alignment {before} to {after}"
    );
}

#[test]
fn bench_accuracy_prints_a_table_and_writes_json() {
    let tmp = tempfile::tempdir().unwrap();
    let pairs = tmp.path().join("pairs");
    ok(&run(&[
        "gen-pairs",
        "--out",
        pairs.to_str().unwrap(),
        "--n",
        "1",
        "--seed",
        "5",
    ]));
    let json = tmp.path().join("bench.json");
    let table = ok(&run(&[
        "bench-accuracy",
        "--pairs",
        pairs.to_str().unwrap(),
        "--variants",
        "none,vertex",
        "--iters",
        "20",
        "--json",
        json.to_str().unwrap(),
    ]));
    assert!(table.contains("| variant | tier |"), "{table}");
    let rows: Vec<&str> = table
        .lines()
        .filter(|l| l.starts_with("| none") || l.starts_with("| vertex"))
        .collect();
    assert_eq!(rows.len(), 2, "{table}");
    let j: serde_json::Value = common::read_json(&json);
    let rows = j["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for r in rows {
        let mean = r["mean"].as_f64().unwrap();
        assert!(mean.is_finite() && mean > 0.0, "{r}");
        let opposed = r["opposed"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&opposed), "{r}");
    }
    assert_eq!(rows[1]["variant"], "vertex");
}

#[test]
fn bench_accuracy_scores_a_scan_set_on_its_sparse_vts_truth() {
    // A scan-set layout (shapes/*.off, corres/*.vts, pairs.txt) made of the cylinder pair:
    // same vertex order, so every third vertex's .vts line is its own 1-based index.
    let tmp = pair_dir();
    let dir = tmp.path();
    let set = dir.join("scans");
    std::fs::create_dir_all(set.join("shapes")).unwrap();
    std::fs::create_dir_all(set.join("corres")).unwrap();
    for name in ["source", "target"] {
        let m = stablescore_mesh::io::load(&dir.join(format!("{name}.obj"))).unwrap();
        let mut off = format!("OFF\n{} {} 0\n", m.v.len(), m.f.len());
        for p in &m.v {
            off += &format!("{} {} {}\n", p.x, p.y, p.z);
        }
        for t in &m.f {
            off += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
        }
        std::fs::write(set.join(format!("shapes/{name}.off")), off).unwrap();
        let vts: String = (0..m.v.len())
            .step_by(3)
            .map(|i| format!("{}\n", i + 1))
            .collect();
        std::fs::write(set.join(format!("corres/{name}.vts")), vts).unwrap();
    }
    std::fs::write(set.join("pairs.txt"), "source target\n").unwrap();
    let json = dir.join("bench.json");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    ok(&run(&[
        "bench-accuracy",
        "--scape",
        &s(&set),
        "--variants",
        "none",
        "--iters",
        "200",
        "--json",
        &s(&json),
    ]));
    let j: serde_json::Value = common::read_json(&json);
    let row = &j["rows"][0];
    assert_eq!(row["tier"], "scape");
    assert_eq!(row["pair"], "source-target");
    let mean = row["mean"].as_f64().unwrap();
    // Geometry only on this pair: well below the unregistered start (about 4, see
    // `geometry_only_registration_writes_outputs_and_reduces_the_error`).
    assert!(mean.is_finite() && mean < 3.0, "{mean}");
    // A pair line naming a mesh that is not there is an error naming the list and line.
    std::fs::write(set.join("pairs.txt"), "source target\nsource ghost\n").unwrap();
    let o = run(&[
        "bench-accuracy",
        "--scape",
        &s(&set),
        "--variants",
        "none",
        "--iters",
        "5",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("ghost"), "{err}");
}
