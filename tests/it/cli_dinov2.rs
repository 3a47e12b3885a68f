//! End to end through the binary with the tiny DINOv2 fixture (random weights in the released
//! checkpoints' format): `train --config` an adapter on the frozen backbone, then `flow` and
//! `register` with `--model ADAPTER --backbone-weights DIR`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::common;
use common::{ok, run, s};

fn weights() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("crates/infer/tests/fixtures/dinov2-tiny")
}

/// A closed latitude-longitude ellipsoid with semi-axes `r` as OBJ text, its vertices bent
/// sideways by `bend * y^2`.
fn ellipsoid_obj(r: [f64; 3], bend: f64) -> String {
    let (rings, segs) = (10usize, 16usize);
    let mut s = String::new();
    let mut put = |x: f64, y: f64, z: f64| {
        writeln!(s, "v {} {} {}", x + bend * y * y, y, z).unwrap();
    };
    put(0.0, r[1], 0.0);
    for i in 1..rings {
        let t = std::f64::consts::PI * i as f64 / rings as f64;
        for j in 0..segs {
            let p = std::f64::consts::TAU * j as f64 / segs as f64;
            put(
                r[0] * t.sin() * p.cos(),
                r[1] * t.cos(),
                r[2] * t.sin() * p.sin(),
            );
        }
    }
    put(0.0, -r[1], 0.0);
    let ring = |i: usize, j: usize| 2 + (i - 1) * segs + j % segs; // 1-based OBJ index
    let bottom = 2 + (rings - 1) * segs;
    for j in 0..segs {
        writeln!(s, "f 1 {} {}", ring(1, j + 1), ring(1, j)).unwrap();
        for i in 1..rings - 1 {
            let (a, b, c, d) = (
                ring(i, j),
                ring(i, j + 1),
                ring(i + 1, j),
                ring(i + 1, j + 1),
            );
            writeln!(s, "f {a} {b} {d}\nf {a} {d} {c}").unwrap();
        }
        writeln!(
            s,
            "f {bottom} {} {}",
            ring(rings - 1, j),
            ring(rings - 1, j + 1)
        )
        .unwrap();
    }
    s
}

fn write_config(dir: &Path) -> PathBuf {
    let path = dir.join("train-dinov2.toml");
    let text = format!(
        "[model]\nbackbone = \"dinov2\"\nbackbone_weights = {:?}\nbackbone_layers = [2, 3]\n\
         input_size = 112\nembed_dim = 16\n\
         [train]\nsteps = 6\nbatch_pairs = 2\npoints_per_pair = 16\nwarmup_steps = 2\n\
         [data]\nsource = \"synthetic\"\n[val]\nevery = 0\npairs = 2\n[checkpoint]\nevery = 0\n",
        weights().display().to_string()
    );
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn train_an_adapter_then_flow_and_register_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let cfg = write_config(dir);
    let run_dir = dir.join("run");
    ok(&run(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        run_dir.to_str().unwrap(),
        "--no-progress",
    ]));
    let adapter = run_dir.join("model.ssc");
    assert!(adapter.exists() && run_dir.join("checkpoint/model.ssc").exists());

    let (src, tgt) = (dir.join("source.obj"), dir.join("target.obj"));
    std::fs::write(&src, ellipsoid_obj([0.3, 1.0, 0.25], 0.0)).unwrap();
    std::fs::write(&tgt, ellipsoid_obj([0.3, 1.0, 0.25], 0.15)).unwrap();
    let w = weights();
    // `COMMAND SRC TGT --out OUT --model ADAPTER EXTRA...`.
    let with_adapter = |command: &str, out: &Path, extra: &[&str]| {
        let mut args = vec![command, s(&src), s(&tgt), "--out", s(out)];
        args.extend(["--model", s(&adapter)]);
        args.extend_from_slice(extra);
        run(&args)
    };
    let flow_out = dir.join("flow");
    ok(&with_adapter(
        "flow",
        &flow_out,
        &[
            "--backbone-weights",
            s(&w),
            "--views",
            "0:0",
            "--size",
            "96",
        ],
    ));
    assert!(flow_out.join("view_00_flow.npy").exists());
    assert!(flow_out.join("flow.json").exists());

    let reg_out = dir.join("reg");
    ok(&with_adapter(
        "register",
        &reg_out,
        &[
            "--quiet",
            "--backbone-weights",
            s(&w),
            "--iters",
            "20",
            "--views",
            "0:0,90:0",
        ],
    ));
    let report: serde_json::Value = common::read_json(&reg_out.join("report.json"));
    assert_eq!(report["plan"]["guidance"], "flow");
    assert!(report["final_losses"]["flow"].as_f64().unwrap().is_finite());

    // The adapter alone is refused with the way to load it.
    let out = with_adapter("flow", &dir.join("flow2"), &[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--backbone-weights"), "{err}");
}
