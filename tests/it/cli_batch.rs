//! End-to-end tests of `stablescore batch`: failures recorded, resume, shards, jobs.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use stablescore_mesh::Mesh;
use stablescore_register::shapes::{bend_stretch, closed_cylinder};

use crate::common;
use common::{ok, read_json, run, s};

const FAST: [&str; 5] = ["--guidance", "none", "--iters", "60", "--quiet"];

/// `dir/source.obj`, `dir/targets/t{k}.obj` (bent, stretched copies; same vertex order)
/// and `dir/gt.txt` (identity).
fn write_meshes(dir: &Path, n_targets: usize) -> (PathBuf, PathBuf) {
    let (v, f) = closed_cylinder(16, 8, 2.0);
    let src = Mesh::new(v.clone(), f.clone());
    stablescore_mesh::io::save(&dir.join("source.obj"), &src).unwrap();
    let tdir = dir.join("targets");
    std::fs::create_dir_all(&tdir).unwrap();
    for k in 0..n_targets {
        let s = 1.1 + 0.05 * k as f64;
        let tgt = Mesh::new(
            v.iter().map(|&p| bend_stretch(p, s, 0.15)).collect(),
            f.clone(),
        );
        stablescore_mesh::io::save(&tdir.join(format!("t{k}.obj")), &tgt).unwrap();
    }
    let gt: String = (0..v.len()).map(|i| format!("{i}\n")).collect();
    std::fs::write(dir.join("gt.txt"), gt).unwrap();
    (dir.join("source.obj"), tdir)
}

fn summary(path: &Path) -> serde_json::Value {
    read_json(path)
}

/// name -> status of a summary's pairs.
fn statuses(j: &serde_json::Value) -> Vec<(String, String)> {
    j["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["name"].as_str().unwrap().to_string(),
                p["status"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

/// Names of the pair folders under `out` that hold a `done.json`.
fn done_set(out: &Path) -> BTreeSet<String> {
    std::fs::read_dir(out)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            p.join("done.json")
                .is_file()
                .then(|| p.file_name().unwrap().to_string_lossy().into_owned())
        })
        .collect()
}

/// A manifest of three pairs: two good ones with ground truth and a bad target file.
fn write_manifest(dir: &Path) -> PathBuf {
    write_meshes(dir, 2);
    std::fs::write(dir.join("targets/broken.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let m = serde_json::json!([
        {"source": "source.obj", "target": "targets/t0.obj", "gt": "gt.txt", "out": "a"},
        {"source": "source.obj", "target": "targets/t1.obj", "gt": "gt.txt", "out": "b"},
        {"source": "source.obj", "target": "targets/broken.obj", "out": "c"},
    ]);
    let path = dir.join("manifest.json");
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    path
}

#[test]
fn a_bad_pair_is_recorded_and_the_batch_goes_on_then_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let manifest = write_manifest(dir);
    let out = dir.join("out");
    let mut args = vec!["batch", s(&manifest), "--out", s(&out)];
    args.extend_from_slice(&FAST);
    let stdout = ok(&run(&args));
    assert!(stdout.contains("| c | failed |"), "{stdout}");

    let j = summary(&out.join("batch_summary.json"));
    assert_eq!(
        statuses(&j),
        [("a", "ok"), ("b", "ok"), ("c", "failed")].map(|(a, b)| (a.to_string(), b.to_string()))
    );
    assert_eq!((j["ok"].as_u64(), j["failed"].as_u64()), (Some(2), Some(1)));
    let pairs = j["pairs"].as_array().unwrap();
    for p in &pairs[..2] {
        let e = &p["errors"];
        let mean = e["mean"].as_f64().unwrap();
        assert!((0.0..50.0).contains(&mean), "{e}");
        assert!(e["pck10"].as_f64().unwrap() > 0.0, "{e}");
        assert_eq!(p["iterations"].as_u64(), Some(60));
        assert!(p["final_losses"]["chamfer"].as_f64().unwrap().is_finite());
        assert!(p["seconds"].as_f64().unwrap() > 0.0);
    }
    let err = pairs[2]["error"].as_str().unwrap();
    assert!(
        err.contains("broken.obj"),
        "error should name the file: {err}"
    );
    assert!(pairs[2]["errors"].is_null());
    for name in ["a", "b"] {
        for f in common::REGISTER_OUTPUTS.iter().chain(&["done.json"]) {
            assert!(out.join(name).join(f).is_file(), "{name}/{f} missing");
        }
    }
    assert!(!out.join("c/done.json").exists());
    assert_eq!(done_set(&out), BTreeSet::from(["a".into(), "b".into()]));

    // Re-run: the two done pairs are skipped (outputs untouched), the bad one retried.
    let mtime = |p: &Path| std::fs::metadata(p).unwrap().modified().unwrap();
    let before = mtime(&out.join("a/registered.obj"));
    ok(&run(&args));
    let j2 = summary(&out.join("batch_summary.json"));
    assert_eq!(
        statuses(&j2),
        [("a", "skipped"), ("b", "skipped"), ("c", "failed")]
            .map(|(a, b)| (a.to_string(), b.to_string()))
    );
    assert_eq!(mtime(&out.join("a/registered.obj")), before);
    // A skipped pair keeps the figures of the run that did it.
    assert_eq!(
        j2["pairs"][0]["errors"]["mean"], j["pairs"][0]["errors"]["mean"],
        "skipped pair lost its errors"
    );

    // --force re-runs them.
    let mut forced = args.clone();
    forced.push("--force");
    ok(&run(&forced));
    let j3 = summary(&out.join("batch_summary.json"));
    assert_eq!(j3["ok"].as_u64(), Some(2));
    assert_ne!(mtime(&out.join("a/registered.obj")), before);

    // Other settings are not "the same outputs": the pairs are redone.
    let mut other = vec!["batch", s(&manifest), "--out", s(&out)];
    other.extend_from_slice(&["--guidance", "none", "--iters", "30", "--quiet"]);
    ok(&run(&other));
    let j4 = summary(&out.join("batch_summary.json"));
    assert_eq!(j4["ok"].as_u64(), Some(2));
    assert_eq!(j4["pairs"][0]["iterations"].as_u64(), Some(30));
}

/// The stderr of `batch MANIFEST --out OUT` (fast settings) with `text` written to
/// `manifest`, which must fail.
fn refused(manifest: &Path, text: &str, out: &Path) -> String {
    std::fs::write(manifest, text).unwrap();
    let mut a = vec!["batch", s(manifest), "--out", s(out)];
    a.extend_from_slice(&FAST);
    let r = run(&a);
    let name = manifest.file_name().unwrap().to_string_lossy();
    assert!(!r.status.success(), "{name} accepted");
    String::from_utf8_lossy(&r.stderr).into_owned()
}

#[test]
fn all_pairs_failing_or_a_bad_manifest_exit_nonzero() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    write_meshes(dir, 1);
    // TOML manifest whose only pair has a missing target.
    let toml = dir.join("m.toml");
    std::fs::write(
        &toml,
        "[[pairs]]\nsource = \"source.obj\"\ntarget = \"targets/missing.obj\"\n",
    )
    .unwrap();
    let out = dir.join("out");
    let mut args = vec!["batch", s(&toml), "--out", s(&out)];
    args.extend_from_slice(&FAST);
    let r = run(&args);
    assert!(!r.status.success(), "all pairs failed: must exit nonzero");
    assert!(String::from_utf8_lossy(&r.stderr).contains("all 1 pairs failed"));
    let j = summary(&out.join("batch_summary.json"));
    assert_eq!(
        statuses(&j),
        [("missing".to_string(), "failed".to_string())]
    );

    // The same TOML with a good pair added succeeds.
    std::fs::write(
        &toml,
        "[[pairs]]\nsource = \"source.obj\"\ntarget = \"targets/missing.obj\"\n\n\
         [[pairs]]\nsource = \"source.obj\"\ntarget = \"targets/t0.obj\"\n",
    )
    .unwrap();
    ok(&run(&args));
    assert_eq!(done_set(&out), BTreeSet::from(["t0".to_string()]));

    // Bad manifests: not parseable, empty, an unknown key, an escaping `out`.
    for (name, text) in [
        ("bad.json", "[{\"source\": \"source.obj\""),
        ("empty.json", "[]"),
        (
            "typo.json",
            "[{\"source\": \"source.obj\", \"traget\": \"targets/t0.obj\"}]",
        ),
        (
            "escape.json",
            "[{\"source\": \"source.obj\", \"target\": \"targets/t0.obj\", \"out\": \"../x\"}]",
        ),
    ] {
        let err = refused(&dir.join(name), text, &out);
        assert!(err.contains("error:"), "{name}: {err}");
    }
    // A manifest's `out` must stay inside --out: absolute or escaping folders, in JSON
    // and TOML, are refused with the manifest line, and nothing is written there.
    let outside = dir.join("outside");
    let abs = outside.display().to_string();
    for (name, text, line) in [
        (
            "abs.json",
            format!(
                "[\n  {{\"source\": \"source.obj\", \"target\": \"targets/t0.obj\"}},\n  {{\"source\": \"source.obj\", \"target\": \"targets/t0.obj\", \"out\": {abs:?}}}\n]"
            ),
            3,
        ),
        (
            "abs.toml",
            format!("[[pairs]]\nsource = \"source.obj\"\ntarget = \"targets/t0.obj\"\nout = {abs:?}\n"),
            4,
        ),
        (
            "escape.toml",
            "[[pairs]]\nsource = \"source.obj\"\ntarget = \"targets/t0.obj\"\nout = \"a/../../outside\"\n".to_string(),
            4,
        ),
    ] {
        let err = refused(&dir.join(name), &text, &out);
        assert!(
            err.contains(name) && err.contains(&format!("line {line}")) && err.contains("inside --out"),
            "{name}: {err}"
        );
        assert!(!outside.exists(), "{name} wrote outside --out");
    }
    let missing = dir.join("nope.json");
    let r = run(&["batch", s(&missing), "--out", s(&out)]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("nope.json"));
}

#[test]
fn shards_as_separate_processes_cover_a_single_run_and_jobs_2_matches() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (src, tdir) = write_meshes(dir, 5);
    let base = |out: &Path| -> Vec<String> {
        let mut a: Vec<String> = ["batch", "--source", s(&src), "--targets", s(&tdir), "--out"]
            .iter()
            .map(|x| x.to_string())
            .collect();
        a.push(s(out).to_string());
        a.extend(FAST.iter().map(|x| x.to_string()));
        a
    };
    // Single run, one job.
    let single = dir.join("single");
    let a = base(&single);
    ok(&run(&a.iter().map(String::as_str).collect::<Vec<_>>()));
    let expected: BTreeSet<String> = (0..5).map(|k| format!("t{k}")).collect();
    assert_eq!(done_set(&single), expected);
    assert!(
        !single.join("source").exists(),
        "the source is not its own target"
    );

    // Three shards at once, as an array job would, into one shared folder.
    let sharded = dir.join("sharded");
    let children: Vec<_> = (0..3)
        .map(|i| {
            let mut a = base(&sharded);
            a.push("--shard".into());
            a.push(format!("{i}/3"));
            Command::new(env!("CARGO_BIN_EXE_stablescore"))
                .args(&a)
                .output()
        })
        .collect();
    let mut seen = BTreeSet::new();
    for (i, c) in children.into_iter().enumerate() {
        ok(&c.unwrap());
        let j = summary(&sharded.join(format!("batch_summary_shard_{i}_of_3.json")));
        for (name, status) in statuses(&j) {
            assert_eq!(status, "ok");
            // Pair k (sorted t0..t4) belongs to shard k % 3.
            let k: usize = name[1..].parse().unwrap();
            assert_eq!(k % 3, i, "{name} in shard {i}");
            assert!(seen.insert(name), "a pair ran in two shards");
        }
    }
    assert_eq!(seen, expected);
    assert_eq!(done_set(&sharded), done_set(&single));
    // An unsharded pass over the shards' folder finds everything done.
    let a = base(&sharded);
    ok(&run(&a.iter().map(String::as_str).collect::<Vec<_>>()));
    let j = summary(&sharded.join("batch_summary.json"));
    assert_eq!(j["skipped"].as_u64(), Some(5));

    // --jobs 2: same pairs, same outputs (line counts).
    let two = dir.join("two");
    let mut a = base(&two);
    a.extend(["--jobs".to_string(), "2".to_string()]);
    ok(&run(&a.iter().map(String::as_str).collect::<Vec<_>>()));
    assert_eq!(done_set(&two), expected);
    let j = summary(&two.join("batch_summary.json"));
    assert_eq!(j["jobs"].as_u64(), Some(2));
    let losses = |j: &serde_json::Value| -> Vec<f64> {
        j["pairs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["final_losses"]["chamfer"].as_f64().unwrap())
            .collect()
    };
    let j1 = summary(&single.join("batch_summary.json"));
    // The pipeline gives the same numbers on a 1-thread pool as on the 2-thread one.
    for (a, b) in losses(&j1).iter().zip(losses(&j)) {
        assert!(
            (a - b).abs() <= 1e-6 * a.abs().max(1e-12),
            "chamfer {a} vs {b}"
        );
    }
    for name in &expected {
        for f in ["correspondence.txt", "target_to_source.txt"] {
            let n = |o: &Path| {
                std::fs::read_to_string(o.join(name).join(f))
                    .unwrap()
                    .lines()
                    .count()
            };
            assert_eq!(n(&single), n(&two), "{name}/{f}");
        }
    }
}
