//! Writes a synthetic registration pair with ground truth:
//! `cargo run --release -p stablescore-register --example make_pair -- OUT_DIR [sphere|cylinder] [remesh] [STRETCH BEND]`
//! creates OUT_DIR/source.obj, OUT_DIR/target.obj and OUT_DIR/gt.txt (per source vertex,
//! the target vertex nearest to its known deformed position).

use std::path::PathBuf;

use glam::{DMat3, DVec3};
use stablescore_mesh::Mesh;
use stablescore_mesh::knn::PointKnn;
use stablescore_register::shapes::{bend_stretch, closed_cylinder, icosphere};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(args.get(1).map(String::as_str).unwrap_or("pair"));
    let shape = args.get(2).map(String::as_str).unwrap_or("cylinder");
    let remesh = args.get(3).is_some_and(|s| s == "remesh");
    let stretch: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1.2);
    let bend: f64 = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(0.2);
    let (v, f, tv, tf) = match shape {
        "sphere" => {
            let (v, f) = icosphere(4);
            let (tv, tf) = if remesh {
                let r = DMat3::from_axis_angle(DVec3::new(0.3, 1.0, 0.2).normalize(), 0.37);
                let (tv, tf) = icosphere(3);
                (tv.iter().map(|p| r * *p).collect(), tf)
            } else {
                (v.clone(), f.clone())
            };
            (v, f, tv, tf)
        }
        _ => {
            let (v, f) = closed_cylinder(48, 40, 4.0);
            let (tv, tf) = if remesh {
                closed_cylinder(41, 33, 4.0)
            } else {
                (v.clone(), f.clone())
            };
            (v, f, tv, tf)
        }
    };
    let tv: Vec<DVec3> = tv.iter().map(|p| bend_stretch(*p, stretch, bend)).collect();
    let knn = PointKnn::new(&tv)?;
    let gt: Vec<String> = v
        .iter()
        .map(|p| knn.nearest(bend_stretch(*p, stretch, bend)).0.to_string())
        .collect();
    std::fs::create_dir_all(&out)?;
    stablescore_mesh::io::save(&out.join("source.obj"), &Mesh::new(v, f))?;
    stablescore_mesh::io::save(&out.join("target.obj"), &Mesh::new(tv, tf))?;
    std::fs::write(out.join("gt.txt"), gt.join("\n") + "\n")?;
    println!("wrote {}", out.display());
    Ok(())
}
