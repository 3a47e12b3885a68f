//! Print facts about the template (load time, counts, bounding boxes, rest joint angles).
use std::time::Instant;

use stablescore_data_gen::{Pose, ShapeParams, TemplateModel};

fn main() -> anyhow::Result<()> {
    let t = Instant::now();
    let m = TemplateModel::load()?;
    println!("load {:.2}s", t.elapsed().as_secs_f64());
    println!(
        "body vertices {} faces {} macro targets {} rig bones {} mixamo bones {}",
        m.n_vertices(),
        m.faces.len(),
        m.macro_targets.len(),
        m.rig.n_bones(),
        m.mixamo.n_bones()
    );
    let t = Instant::now();
    let shape = ShapeParams::default();
    let inst = m.instance(&shape, &Pose::rest());
    println!("instance {:.1}ms", t.elapsed().as_secs_f64() * 1e3);
    let bb = |v: &[glam::Vec3]| {
        let lo = v.iter().fold(glam::Vec3::splat(f32::MAX), |a, b| a.min(*b));
        let hi = v.iter().fold(glam::Vec3::splat(f32::MIN), |a, b| a.max(*b));
        (lo, hi)
    };
    println!("rest bbox {:?}", bb(&inst.rest));
    let s = &inst.skeleton;
    for name in [
        "root",
        "spine05",
        "spine01",
        "head",
        "upperarm01.L",
        "lowerarm01.L",
        "wrist.L",
        "upperleg01.L",
        "lowerleg01.L",
        "foot.L",
        "finger2-1.L",
    ] {
        let b = m.rig.bone(name).unwrap();
        println!(
            "{name:14} head {:?} tail {:?} X {:?}",
            s.heads[b], s.tails[b], s.frames[b].x_axis
        );
    }
    Ok(())
}
