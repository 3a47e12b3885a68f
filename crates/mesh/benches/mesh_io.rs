//! I/O and cleaning throughput on a 1M-triangle grid with UVs and colours.
//! Run: `cargo bench -p stablescore-mesh --bench mesh_io` (prints a markdown table).

use std::time::Instant;

use glam::{DVec3, Vec2, Vec3};
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{self, CleanOptions};
use stablescore_mesh::io;

/// `n x n` quads of a wavy height field, two triangles each, with per-vertex UVs.
fn grid(n: u32) -> Mesh {
    // Unit spacing (positions are the integer grid indices), then scaled and waved.
    let (mut v, f) =
        stablescore_mesh::ops::primitives::grid(n as usize + 1, n as usize + 1, 1.0, 1.0);
    let mut uv = Vec::with_capacity(v.len());
    for p in &mut v {
        let (x, y) = (p.x / n as f64, p.y / n as f64);
        *p = DVec3::new(x, y, 0.05 * (6.0 * x).sin() * (5.0 * y).cos());
        uv.push(Vec2::new(x as f32, y as f32));
    }
    let mut m = Mesh::new(v, f);
    m.color = Some(
        m.v.iter()
            .map(|p| Vec3::new(p.x as f32, p.y as f32, 0.5))
            .collect(),
    );
    m.uv = Some(uv);
    m.f_uv = Some(m.f.clone());
    m
}

/// Best of `reps` runs, in milliseconds.
fn time<T>(reps: usize, mut f: impl FnMut() -> T) -> f64 {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let m = grid(707);
    let dir = std::env::temp_dir().join(format!("stablescore-mesh-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    println!(
        "Mesh: {} vertices, {} triangles, UVs + colours\n",
        m.n_vertices(),
        m.n_faces()
    );
    println!("| operation | file size (MB) | time (ms) |");
    println!("|---|---:|---:|");
    for ext in ["obj", "ply", "glb"] {
        let path = dir.join(format!("grid.{ext}"));
        let write = time(3, || io::save(&path, &m).expect("save"));
        let size = std::fs::metadata(&path).map(|md| md.len()).unwrap_or(0) as f64 / 1e6;
        let read = time(3, || io::load(&path).expect("load"));
        println!("| save {ext} | {size:.1} | {write:.0} |");
        println!("| load {ext} | {size:.1} | {read:.0} |");
    }
    // Split every triangle's corners apart (3 vertices per face), then weld back.
    let mut split = Mesh::new(
        m.f.iter().flatten().map(|&k| m.v[k as usize]).collect(),
        (0..m.n_faces() as u32)
            .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
            .collect(),
    );
    split.uv = m.uv.clone();
    split.f_uv = m.f_uv.clone();
    let weld = time(3, || clean::clean(&split, &CleanOptions::default()));
    let welded = clean::clean(&split, &CleanOptions::default());
    assert_eq!(welded.mesh.n_vertices(), m.n_vertices());
    println!(
        "| clean (weld {} -> {} vertices) | - | {weld:.0} |",
        split.n_vertices(),
        welded.mesh.n_vertices()
    );
    let report = time(3, || clean::topology_report(&m));
    println!("| topology_report | - | {report:.0} |");
    let _ = std::fs::remove_dir_all(&dir);
}
