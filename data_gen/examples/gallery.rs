//! Render a gallery of template instances (front and side normal renders) to a PNG.
//! Usage: cargo run --release -p stablescore-data-gen --example gallery -- OUT.png [seed] [mode]
//! mode: shapes | poses | hard | presets
use rand::SeedableRng;
use rand::rngs::StdRng;
use stablescore_data_gen::preview::{framing_camera, hstack, normal_render, vstack};
use stablescore_data_gen::shape::{ARCHETYPES, ShapeParams, ShapeTier};
use stablescore_data_gen::{Pose, PoseLimits, TemplateModel};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = args.get(1).cloned().unwrap_or("gallery.png".into());
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let mode = args.get(3).cloned().unwrap_or("shapes".into());
    let m = TemplateModel::load()?;
    let mut rng = StdRng::seed_from_u64(seed);
    let mut items: Vec<(ShapeParams, Pose)> = Vec::new();
    match mode.as_str() {
        "shapes" => {
            items.push((ShapeParams::default(), Pose::rest()));
            for a in ARCHETYPES {
                items.push((ShapeParams::sample_archetype(&mut rng, a), Pose::a_pose()));
            }
            for _ in 0..3 {
                items.push((
                    ShapeParams::sample(&mut rng, ShapeTier::Varied),
                    Pose::a_pose(),
                ));
            }
        }
        "poses" => {
            for _ in 0..12 {
                items.push((
                    ShapeParams::sample(&mut rng, ShapeTier::Varied),
                    Pose::sample(&mut rng, &PoseLimits::default()),
                ));
            }
        }
        "hard" => {
            for _ in 0..12 {
                items.push((
                    ShapeParams::sample(&mut rng, ShapeTier::Varied),
                    Pose::sample(&mut rng, &PoseLimits::hard()),
                ));
            }
        }
        "archetypes" => {
            use stablescore_data_gen::pose::{ARMS, ArmArchetype, LEGS, LegArchetype, SPINES};
            let stand = |rng: &mut StdRng| LegArchetype::Stand.draw(rng);
            for a in ARMS {
                let (l, r) = stand(&mut rng);
                let p = Pose {
                    arm_l: a.draw(&mut rng),
                    arm_r: a.draw(&mut rng),
                    leg_l: l,
                    leg_r: r,
                    ..Pose::default()
                };
                items.push((ShapeParams::default(), p));
            }
            for g in LEGS {
                let (l, r) = g.draw(&mut rng);
                let p = Pose {
                    arm_l: ArmArchetype::Down.draw(&mut rng),
                    arm_r: ArmArchetype::Down.draw(&mut rng),
                    leg_l: l,
                    leg_r: r,
                    ..Pose::default()
                };
                items.push((ShapeParams::default(), p));
            }
            for sp in SPINES {
                let [f, s, t] = sp.ranges();
                let p = Pose {
                    spine_flex: f.1,
                    spine_side: s.1,
                    spine_twist: t.1,
                    ..Pose::a_pose()
                };
                items.push((ShapeParams::default(), p));
            }
        }
        "closeup" => {
            let mut p = Pose::t_pose();
            p.arm_l.elevation = Some(1.2);
            p.arm_l.elbow = Some(2.2);
            p.arm_r.elevation = Some(-1.2);
            p.arm_r.flexion = 1.4;
            p.arm_r.elbow = Some(1.5);
            p.leg_l.flexion = 1.5;
            p.leg_l.knee = Some(2.0);
            p.leg_r.abduction = 0.6;
            p.spine_flex = 0.6;
            p.spine_twist = 0.5;
            p.neck_twist = 0.7;
            p.finger_curl = 0.8;
            items.push((ShapeParams::default(), p.clone()));
            items.push((
                ShapeParams::sample_archetype(
                    &mut rng,
                    stablescore_data_gen::shape::Archetype::Obese,
                ),
                p,
            ));
        }
        _ => {
            items.push((ShapeParams::default(), Pose::rest()));
            items.push((ShapeParams::default(), Pose::a_pose()));
            items.push((ShapeParams::default(), Pose::t_pose()));
            for (name, p) in Pose::shipped(&m.paths.poses()) {
                println!("shipped pose {name}");
                if name.starts_with("default") {
                    items.push((ShapeParams::default(), p));
                }
            }
        }
    }
    let mut rows = Vec::new();
    // One camera pair for all panels (framing a T-posed default body), so sizes compare.
    let reference: Vec<glam::DVec3> = m
        .instance(&ShapeParams::default(), &Pose::t_pose())
        .posed
        .iter()
        .map(|x| x.as_dvec3())
        .collect();
    let size: u32 = std::env::var("GALLERY_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(256);
    let front = framing_camera(&[&reference], 0.0, 0.0, size)?;
    let side = framing_camera(&[&reference], 90.0, 0.0, size)?;
    let per_row: usize = std::env::var("GALLERY_COLS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(6);
    for chunk in items.chunks(per_row) {
        let mut row = Vec::new();
        for (s, p) in chunk {
            let inst = m.instance(s, p);
            let v: Vec<glam::DVec3> = inst.posed.iter().map(|x| x.as_dvec3()).collect();
            let (lo, hi) = inst
                .rest
                .iter()
                .fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.y), b.max(p.y)));
            println!("height {:.3} m", hi - lo);
            row.push(normal_render(&v, &m.faces, &front)?);
            row.push(normal_render(&v, &m.faces, &side)?);
        }
        rows.push(hstack(&row));
    }
    vstack(&rows).save(&out)?;
    println!("wrote {out}");
    Ok(())
}
