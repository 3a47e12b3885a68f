//! Times the host parts of the Chamfer term. `--example chamfer_timing -- SEG RINGS SAMPLES`
use glam::DVec3;
use stablescore_mesh::{bvh::Bvh, knn::PointKnn};
use stablescore_register::shapes::{bend_stretch, closed_cylinder};
use std::time::Instant;
fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().unwrap())
        .collect();
    let (v, f) = closed_cylinder(a[0], a[1], 4.0);
    let tv: Vec<DVec3> = v.iter().map(|p| bend_stretch(*p, 1.2, 0.2)).collect();
    let s = stablescore_mesh::sample::sample_surface(&tv, &f, a[2], 1);
    let q = stablescore_mesh::sample::eval_points(&tv, &f, &s);
    let bvh = Bvh::new(&tv, &f).unwrap();
    for _ in 0..3 {
        let t = Instant::now();
        let h = bvh.closest_points(&v);
        let t1 = t.elapsed().as_secs_f64() * 1e3;
        let knn = PointKnn::new(&v).unwrap();
        let t2 = t.elapsed().as_secs_f64() * 1e3;
        let nn = knn.nearest_many(&q);
        let t3 = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "bvh {} queries {:.2} ms, kd build {:.2} ms, {} kd queries {:.2} ms ({} {})",
            v.len(),
            t1,
            t2 - t1,
            q.len(),
            t3 - t2,
            h.len(),
            nn.len()
        );
    }
}
