//! Fuzzing of the landmark readers (`landmarks::Landmarks::parse_sides` and `parse_pairs`):
//! mutations of valid Wrap JSON (unnamed and named), JSON 3D points, a `--landmarks` JSON
//! of both sides, MeshLab `.pp`, CSV and `source target` vertex lines (truncation, bit
//! flips, duplicated / deleted lines, numbers replaced by huge / negative / NaN values), and
//! random bytes. Every input is `Ok` or an error naming the file, never a panic, and every
//! accepted landmark is a valid surface point of its mesh. Long runs:
//! `STABLESCORE_FUZZ_CASES=100000 cargo test --release -p stablescore-pipeline --test it fuzz_landmarks -- --nocapture`.

use crate::fuzz_common;

use fuzz_common::{Rng, Tally, cases_and_seed, mutate};
use stablescore_mesh::Mesh;
use stablescore_pipeline::landmarks::{Landmarks, SideFormat};

/// An `n` x `n` grid of squares of side `scale / n` in z = 0, two triangles each.
fn grid(n: usize, scale: f64) -> Mesh {
    let (v, f) =
        stablescore_mesh::ops::primitives::grid(n + 1, n + 1, scale / n as f64, scale / n as f64);
    Mesh::new(v, f)
}

/// Every landmark is a face of its mesh with finite barycentrics >= 0 summing to 1.
fn valid(l: &Landmarks, source: &Mesh, target: &Mesh) -> Result<(), String> {
    for p in &l.pairs {
        for ((face, b), m) in [(p.source, source), (p.target, target)] {
            let sum: f64 = b.iter().sum();
            if face as usize >= m.f.len()
                || b.iter().any(|x| !x.is_finite() || *x < 0.0)
                || (sum - 1.0).abs() > 1e-6
            {
                return Err(format!(
                    "landmark {:?}: bad surface point ({face}, {b:?})",
                    p.name
                ));
            }
        }
    }
    Ok(())
}

#[test]
fn fuzz_landmark_files() {
    let (cases, seed) = cases_and_seed(3000, 29);
    let (source, target) = (grid(6, 1.0), grid(5, 2.0));
    let wrap = "[[0, 0.2, 0.5], [17, 0.0, 1.0], [40, 0.3, 0.3]]";
    let named = r#"{"hand_l": [3, 0.25, 0.25], "foot": [12, 1, 0], "head": [45, 0.1, 0.8]}"#;
    let points = r#"{"points": {"hand_l": [0.5, 0.25, 0.001], "foot": [1.5, 1.0, 0.0], "head": [0.2, 1.8, 0.0]}}"#;
    let both = r#"{"source": [[0, 0.2, 0.5], [5, 0.5, 0.5]], "target": {"points": [[1.0, 0.5, 0.0], [0.5, 1.5, 0.0]]}}"#;
    let pp = "<!DOCTYPE PickedPoints>\n<PickedPoints>\n <point x=\"0.9\" y=\"0.1\" z=\"0\" active=\"1\" name=\"hand_l\"/>\n <point name='foot' x='0.1' y='0.8' z='0'/>\n <point x=\"0.5\" y=\"0.5\" z=\"0\" name=\"head\"/>\n</PickedPoints>\n";
    let csv = "name,x,y,z\nhand_l,0.9,0.1,0\nfoot,0.1,0.8,0\nhead,0.5,0.5,0\n";
    let pairs_txt = "# source target\n0 3\n12 7\n40 35\n";
    // The other side of a one-side case: valid, three points named like the seeds.
    let other = r#"{"hand_l": [1, 0.2, 0.2], "foot": [2, 0.5, 0.5], "head": [3, 0.1, 0.1]}"#;
    let seeds: [(&str, Option<SideFormat>); 7] = [
        (wrap, Some(SideFormat::Json)),
        (named, Some(SideFormat::Json)),
        (points, Some(SideFormat::Json)),
        (pp, Some(SideFormat::MeshLab)),
        (csv, Some(SideFormat::Csv)),
        (both, None),
        (pairs_txt, None),
    ];
    let mut rng = Rng::new(seed);
    let mut tally = Tally::new();
    let file = "lm.file";
    for i in 0..cases {
        let (seed_text, format) = seeds[i % seeds.len()];
        let (data, what) = if i % 11 == 10 {
            let n = rng.below(300);
            (
                (0..n).map(|_| rng.next() as u8).collect(),
                "random bytes".to_string(),
            )
        } else {
            mutate(&mut rng, seed_text.as_bytes(), true)
        };
        let text = String::from_utf8_lossy(&data).into_owned();
        let label = format!("case {i} ({what})");
        let accepted = tally.case(
            &label,
            file,
            || text.clone(),
            || {
                let r = match format {
                    Some(f) if i % 2 == 0 => Landmarks::parse_sides(
                        (&text, file, f),
                        (other, "other.json", SideFormat::Json),
                        &source,
                        &target,
                    ),
                    Some(f) => Landmarks::parse_sides(
                        (other, "other.json", SideFormat::Json),
                        (&text, file, f),
                        &source,
                        &target,
                    ),
                    None => Landmarks::parse_pairs(&text, file, i % 7 == 5, &source, &target),
                };
                r.map_err(|e| format!("{e:#}"))
            },
        );
        if let Some(l) = accepted
            && let Err(why) = valid(&l, &source, &target)
        {
            tally.failures.push(format!("{label}: {why}"));
        }
    }
    tally.finish("fuzz_landmark_files", cases);
    assert!(
        tally.n_ok > cases / 40,
        "only {} files accepted: the mutations are too coarse",
        tally.n_ok
    );
}
