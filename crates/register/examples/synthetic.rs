//! Quick synthetic registration: a sphere or cylinder onto a bent, stretched copy.
//! `cargo run --release -p stablescore-register --example synthetic -- [sphere|cylinder] ITERS [remesh]`

use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_register::shapes::{bend_stretch, closed_cylinder, icosphere};
use stablescore_register::{RegisterConfig, RunControl, register};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let shape = args.get(1).map(String::as_str).unwrap_or("sphere");
    let iters: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(500);
    let remesh = args.get(3).is_some_and(|s| s == "remesh");
    let (v, f) = match shape {
        "cylinder" => {
            let (v, f) = closed_cylinder(48, 40, 4.0);
            (v, f)
        }
        _ => icosphere(4),
    };
    let (tv, tf) = if remesh {
        match shape {
            "cylinder" => closed_cylinder(41, 33, 4.0),
            _ => {
                let (v, f) = icosphere(3);
                // rotate so vertices do not coincide
                let r = glam::DMat3::from_axis_angle(DVec3::new(0.3, 1.0, 0.2).normalize(), 0.37);
                (v.iter().map(|p| r * *p).collect(), f)
            }
        }
    } else {
        (v.clone(), f.clone())
    };
    let (mut stretch, mut bend) = if shape == "cylinder" {
        (1.3, 0.35)
    } else {
        (1.5, 0.5)
    };
    if let Ok(s) = std::env::var("STRETCH") {
        stretch = s.parse().unwrap();
    }
    if let Ok(s) = std::env::var("BEND") {
        bend = s.parse().unwrap();
    }
    let tv: Vec<DVec3> = tv.iter().map(|p| bend_stretch(*p, stretch, bend)).collect();
    let gt: Vec<DVec3> = v.iter().map(|p| bend_stretch(*p, stretch, bend)).collect();
    let source = Mesh::new(v.clone(), f.clone());
    let target = Mesh::new(tv, tf);
    let mut cfg = RegisterConfig::default();
    if let Ok(s) = std::env::var("CFG") {
        cfg = RegisterConfig::from_toml_str(&s, "CFG").unwrap();
    }
    let res = register(
        &source,
        &target,
        &cfg,
        burn::tensor::Device::flex().autodiff(),
        &RunControl {
            iterations: Some(iters),
            ..Default::default()
        },
    )
    .unwrap();
    let area = target.area().sqrt();
    let err: Vec<f64> = res
        .vertices
        .iter()
        .zip(&gt)
        .map(|(a, b)| (*a - *b).length() / area)
        .collect();
    let mean = err.iter().sum::<f64>() / err.len() as f64;
    let max = err.iter().cloned().fold(0.0, f64::max);
    let init: f64 = v
        .iter()
        .zip(&gt)
        .map(|(a, b)| {
            let a = res.target_frame.from_unit(res.source_frame.to_unit(*a));
            (a - *b).length() / area
        })
        .sum::<f64>()
        / v.len() as f64;
    println!(
        "faces {} iters {} | vertex err x100: init {:.3} mean {:.3} max {:.3}",
        f.len(),
        res.iterations_run,
        100.0 * init,
        100.0 * mean,
        100.0 * max
    );
    let (zlo, zhi) = v
        .iter()
        .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.z), a.1.max(p.z)));
    let mut bins = vec![(0.0, 0usize); 10];
    for (p, e) in v.iter().zip(&err) {
        let b = (((p.z - zlo) / (zhi - zlo + 1e-9)) * 10.0) as usize;
        bins[b.min(9)].0 += e;
        bins[b.min(9)].1 += 1;
    }
    if shape == "cylinder" && !remesh {
        let n = v.len();
        for i in [n - 2, n - 1, 0, 24, (n - 2) / 2] {
            println!(
                "v{i} src {:.3} got {:.3} gt {:.3}",
                v[i], res.vertices[i], gt[i]
            );
        }
    }
    println!(
        "err by z bin: {:?}",
        bins.iter()
            .map(|(s, n)| format!("{:.2}", 100.0 * s / *n as f64))
            .collect::<Vec<_>>()
    );
    for (it, h) in res.history.iter().step_by(5) {
        println!("{it:5} {:?}", h);
    }
    println!("final {:?}", res.final_losses);
    println!("timings {:?}", res.timings);
}
