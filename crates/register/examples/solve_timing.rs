//! Times the Poisson factor/solve alone. `--example solve_timing -- SEG RINGS`
use stablescore_register::PoissonSolver;
use stablescore_register::shapes::closed_cylinder;
use std::time::Instant;
fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().unwrap())
        .collect();
    let (v, f) = closed_cylinder(a[0], a[1], 4.0);
    let t = Instant::now();
    let s = PoissonSolver::new(&v, &f, "cyl").unwrap();
    println!(
        "faces {} setup {:.1} ms",
        f.len(),
        t.elapsed().as_secs_f64() * 1e3
    );
    let j = s.identity_jacobians();
    for _ in 0..3 {
        let t = Instant::now();
        let r = s.rhs(&j);
        let t1 = t.elapsed().as_secs_f64() * 1e3;
        let _ = s.solve_jacobians(&j);
        let t2 = t.elapsed().as_secs_f64() * 1e3;
        let _ = s.jacobians_adjoint(&r);
        println!(
            "rhs {:.2} ms, forward {:.2} ms, adjoint {:.2} ms",
            t1,
            t2,
            t.elapsed().as_secs_f64() * 1e3 - t2
        );
    }
}
