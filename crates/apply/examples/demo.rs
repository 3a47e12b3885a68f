//! Runs every application on the synthetic rigged arm of the tests and writes the
//! outputs (meshes, reports, preview PNGs) to a directory:
//! `cargo run --release -p stablescore-apply --example demo -- OUT_DIR`.

#[path = "../tests/it/common/mod.rs"]
mod common;

use std::path::PathBuf;

use glam::{DMat3, DVec3};
use stablescore_apply::jobs::{Blend, Direction, InterpolateJob, RetopoJob, RigJob, TextureJob};
use stablescore_apply::preview::PreviewConfig;
use stablescore_apply::retopo::RetopoConfig;
use stablescore_apply::rig::RigTransferConfig;
use stablescore_apply::texture::BakeConfig;
use stablescore_apply::{Correspondence, write_correspondence};
use stablescore_mesh::{Mesh, io};

fn deform(p: DVec3) -> DVec3 {
    let q = DVec3::new(1.2 * p.x, 0.9 * p.y, 1.1 * p.z);
    let r = DMat3::from_rotation_y(0.5 * q.z);
    r * DVec3::new(q.x, q.y, 0.0) + DVec3::new(0.0, 0.0, q.z)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "apply_demo".into()),
    );
    std::fs::create_dir_all(&root)?;
    let source = common::rigged_arm(24, 12);
    let source_path = root.join("source.glb");
    io::save(&source_path, &source)?;
    let mut target = common::arm(40, 20);
    target.v = target.v.iter().map(|&p| deform(p)).collect();
    target.texture = Some(common::gradient(256));
    let target_path = root.join("target.obj");
    io::save(&target_path, &target)?;
    let registered = Mesh {
        v: source.v.iter().map(|&p| deform(p)).collect(),
        skin: None,
        texture: None,
        ..source.clone()
    };
    let reg = root.join("reg");
    std::fs::create_dir_all(&reg)?;
    io::save(&reg.join("registered.obj"), &registered)?;
    write_correspondence(
        &reg.join("correspondence.txt"),
        &Correspondence::from_closest_points(&registered.v, &target)?,
        "demo",
    )?;
    write_correspondence(
        &reg.join("target_to_source.txt"),
        &Correspondence::from_closest_points(&target.v, &registered)?,
        "demo",
    )?;
    let preview = Some(PreviewConfig {
        views: vec![(90.0, 10.0), (0.0, 10.0)],
        ..PreviewConfig::default()
    });
    let r = RetopoJob {
        inputs: Default::default(),
        registered: reg.join("registered.obj"),
        source: source_path.clone(),
        target: target_path.clone(),
        out: root.join("retopo"),
        config: RetopoConfig::default(),
    }
    .run()?;
    println!("{}", r.report.to_table());
    for direction in [Direction::ToSource, Direction::ToTarget] {
        let t = TextureJob {
            inputs: Default::default(),
            source: source_path.clone(),
            target: target_path.clone(),
            corr: reg.join(if direction == Direction::ToSource {
                "correspondence.txt"
            } else {
                "target_to_source.txt"
            }),
            direction,
            out: root.join(format!("texture_{direction:?}")),
            bake: BakeConfig::default(),
            vertex_colors: false,
            preview: preview.clone(),
        }
        .run()?;
        println!("texture {direction:?}: {:?}", t.files);
    }
    let rig = RigJob {
        inputs: Default::default(),
        source: source_path.clone(),
        registered: reg.join("registered.obj"),
        target: Some(target_path.clone()),
        corr_back: Some(reg.join("target_to_source.txt")),
        out: root.join("rig"),
        config: RigTransferConfig::default(),
        preview: preview.clone(),
    }
    .run()?;
    println!("rig: {:?}", rig.files);
    let b = Mesh {
        v: source.v.clone(),
        ..registered.clone()
    };
    io::save(&root.join("b.obj"), &b)?;
    let i = InterpolateJob {
        inputs: Default::default(),
        a: reg.join("registered.obj"),
        b: root.join("b.obj"),
        out: root.join("interp"),
        blend: Blend::Frames(5),
        preview,
    }
    .run()?;
    println!("interpolate: {} files", i.files.len());
    Ok(())
}
