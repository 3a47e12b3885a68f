//! Texture baking and rig refit timings on a dense synthetic arm:
//! `cargo bench -p stablescore-apply --bench bake` (prints a markdown table).

#[path = "../tests/it/common/mod.rs"]
mod common;

use std::time::Instant;

use stablescore_apply::Correspondence;
use stablescore_apply::rig::{RigTransferConfig, rig_registered};
use stablescore_apply::texture::{BakeConfig, bake_texture};
use stablescore_mesh::Mesh;

fn main() {
    println!("| case | faces (receiver / donor) | size | time (s) | texels covered |");
    println!("|---|---|---|---|---|");
    let receiver = common::arm(256, 64);
    let mut donor = common::arm(320, 96);
    for p in &mut donor.v {
        p.z *= 1.2;
    }
    donor.texture = Some(common::checker(1024, 32));
    let deformed: Vec<_> = receiver
        .v
        .iter()
        .map(|p| glam::DVec3::new(p.x, p.y, 1.2 * p.z))
        .collect();
    let corr = Correspondence::from_closest_points(&deformed, &donor).expect("donor BVH");
    for size in [512, 1024, 2048] {
        let t = Instant::now();
        let baked =
            bake_texture(&receiver, &donor, &corr, &BakeConfig { size, dilate: 4 }).expect("bake");
        println!(
            "| bake | {} / {} | {size} | {:.3} | {} |",
            receiver.f.len(),
            donor.f.len(),
            t.elapsed().as_secs_f64(),
            baked.n_covered()
        );
    }
    let source = Mesh {
        skin: Some(common::arm_skin(&receiver.v)),
        ..receiver.clone()
    };
    let registered = Mesh::new(deformed, receiver.f.clone());
    let t = Instant::now();
    rig_registered(&source, &registered, &RigTransferConfig::default()).expect("refit");
    println!(
        "| rig refit (3 joints) | {} / - | - | {:.4} | - |",
        receiver.f.len(),
        t.elapsed().as_secs_f64()
    );
}
