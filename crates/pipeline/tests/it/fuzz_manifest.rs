//! Fuzzing of the batch manifest reader (`batch_pairs::read_manifest`), JSON and TOML:
//! mutations of a valid manifest, `out`, `source` and `target` values replaced by hostile
//! paths (absolute, `..`, percent-encoded, devices, symlinks that leave OUT), and random
//! bytes. Every input is `Ok` or an error naming the manifest, never a panic, and every
//! accepted pair's folder lies inside OUT, also after symlinks are resolved. Long runs:
//! `STABLESCORE_FUZZ_CASES=100000 cargo test --release -p stablescore-pipeline --test it fuzz_manifest -- --nocapture`.

use crate::fuzz_common;

use std::path::Path;

use fuzz_common::{Rng, Tally, cases_and_seed, hostile_path, mutate, mutate_toml};
use stablescore_pipeline::batch_pairs::read_manifest;

/// Whether `dir` lies inside `out`: lexically, and for its deepest existing ancestor
/// once symlinks are resolved.
fn inside(dir: &Path, out: &Path) -> bool {
    if !dir.starts_with(out)
        || dir
            .components()
            .any(|c| matches!(c, std::path::Component::ParentDir))
    {
        return false;
    }
    let real_out = out.canonicalize().expect("OUT exists");
    let mut probe = dir.to_path_buf();
    while !probe.exists() {
        if !probe.pop() {
            return true;
        }
    }
    probe
        .canonicalize()
        .map(|p| p.starts_with(&real_out))
        .unwrap_or(true)
}

#[test]
fn fuzz_batch_manifests() {
    let (cases, seed) = cases_and_seed(3000, 13);
    let tmp = tempfile::tempdir().expect("temp dir");
    let root = tmp.path();
    let out = root.join("out");
    let elsewhere = root.join("elsewhere");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::create_dir_all(&elsewhere).unwrap();
    // Symlinks inside OUT that lead out of it.
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(&elsewhere, out.join("link_out_dir")).unwrap();
        std::os::unix::fs::symlink(&elsewhere, out.join("link_out.png")).unwrap();
    }
    let abs = elsewhere.join("secret").display().to_string();
    let json = r#"[
  {"source": "a/source.obj", "target": "b/t0.obj", "gt": "gt.txt", "out": "pair_a"},
  {"source": "a/source.obj", "target": "b/t1.obj"},
  {"source": "a/source.obj", "target": "b/t2.obj", "out": "nested/pair_c"}
]
"#;
    let toml = "[[pairs]]\nsource = \"a/source.obj\"\ntarget = \"b/t0.obj\"\nout = \"pair_a\"\n\n[[pairs]]\nsource = \"a/source.obj\"\ntarget = \"b/t1.obj\"\n";
    let mut rng = Rng::new(seed);
    let mut tally = Tally::new();
    for i in 0..cases {
        let toml_case = i % 2 == 1;
        let seed_text = if toml_case { toml } else { json };
        let (data, what) = match i % 5 {
            // The structure-aware part: hostile values in the path fields.
            0..=2 => {
                let mut text = seed_text.to_string();
                let n = 1 + rng.below(3);
                let mut what = Vec::new();
                for _ in 0..n {
                    let field = *rng.pick(&["out", "source", "target", "gt", "name"]);
                    let value = hostile_path(&mut rng, &abs);
                    let quoted = serde_json::to_string(&value).unwrap();
                    text = if toml_case {
                        format!("{text}\n[[pairs]]\nsource = \"s.obj\"\ntarget = \"t.obj\"\n{field} = {quoted}\n")
                            .replacen("out = \"pair_a\"", &format!("{field} = {quoted}"), rng.below(2))
                    } else {
                        text.replacen("\"out\": \"pair_a\"", &format!("\"{field}\": {quoted}"), 1)
                            .replacen(
                                "\"b/t1.obj\"",
                                &format!("\"b/t1.obj\", \"out\": {quoted}"),
                                rng.below(2),
                            )
                    };
                    what.push(format!("{field} = {value:?}"));
                }
                (text.into_bytes(), what.join(", "))
            }
            3 if toml_case => mutate_toml(&mut rng, seed_text.as_bytes()),
            _ => mutate(&mut rng, seed_text.as_bytes(), true),
        };
        let path = root.join(if toml_case { "m.toml" } else { "m.json" });
        std::fs::write(&path, &data).unwrap();
        let label = format!("case {i} ({what})");
        let accepted = tally.case(
            &label,
            &path.display().to_string(),
            || String::from_utf8_lossy(&data).into_owned(),
            || read_manifest(&path, &out).map_err(|e| format!("{e:#}")),
        );
        for p in accepted.iter().flatten() {
            if !inside(&p.dir, &out) {
                tally.failures.push(format!(
                    "{label}: pair folder {} outside OUT",
                    p.dir.display()
                ));
            }
        }
    }
    tally.finish("fuzz_batch_manifests", cases);
    let n_ok = tally.n_ok;
    assert!(
        n_ok > cases / 20,
        "only {n_ok} manifests accepted: the mutations are too coarse"
    );
}
