//! Tests on the real template (need the assets: `ensure_assets()` fetches them once, then the
//! cache is used without network).

use std::sync::OnceLock;

use glam::{Affine3A, Vec3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use stablescore_data_gen::pose::{Pose, PoseLimits};
use stablescore_data_gen::shape::{ARCHETYPES, ShapeParams, ShapeTier};
use stablescore_data_gen::{Instance, TemplateModel, ensure_assets};
use stablescore_mesh::clean::topology_report;

fn model() -> &'static TemplateModel {
    static M: OnceLock<TemplateModel> = OnceLock::new();
    M.get_or_init(|| {
        let paths = ensure_assets().expect("assets (run scripts/fetch_assets.sh)");
        TemplateModel::load_from(&paths).expect("load template")
    })
}

/// World position of a bone's head after posing.
fn posed_head(m: &TemplateModel, inst: &Instance, bone: &str) -> Vec3 {
    let b = m.rig.bone(bone).unwrap();
    inst.deformations[b].transform_point3(inst.skeleton.heads[b])
}

fn signed_volume(v: &[Vec3], f: &[[u32; 3]]) -> f32 {
    f.iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| v[i as usize]);
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

#[test]
fn body_is_one_closed_oriented_manifold() {
    let m = model();
    assert_eq!(m.n_vertices(), 13380);
    assert_eq!(m.faces.len(), 2 * 13378);
    let rest = m.instance(&ShapeParams::default(), &Pose::rest());
    let mesh = m.to_mesh(&rest.rest);
    let r = topology_report(&mesh);
    assert_eq!(r.n_components, 1);
    assert!(
        r.is_watertight(),
        "boundary loops: {}",
        r.boundary_loops.len()
    );
    assert!(r.is_manifold());
    assert_eq!(r.inconsistent_edges, 0);
    assert_eq!(r.degenerate_faces, 0);
    assert_eq!(r.unreferenced_vertices, 0);
    // Closed genus-0 surface.
    assert_eq!(r.euler_characteristic(), 2);
    // Outward orientation: positive volume, about 55-75 litres for the default body.
    let vol = signed_volume(&rest.rest, &m.faces);
    assert!(vol > 0.045 && vol < 0.08, "volume {vol} m^3");
    // Body map: base-mesh vertex of every body vertex, and back.
    for (i, &b) in m.body_to_base.iter().enumerate() {
        assert_eq!(m.base_to_body[b as usize], Some(i as u32));
    }
}

#[test]
fn units_axes_and_facing() {
    let m = model();
    let inst = m.instance(&ShapeParams::default(), &Pose::rest());
    let (lo, hi) = inst.rest.iter().fold(
        (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
        |(l, h), p| (l.min(*p), h.max(*p)),
    );
    let height = hi.y - lo.y;
    assert!(height > 1.55 && height < 1.8, "height {height} m");
    // Head above feet (Y up), toes in front of the heels (facing +Z).
    let head = posed_head(m, &inst, "head");
    let foot = posed_head(m, &inst, "foot.L");
    assert!(head.y > foot.y + 1.2);
    let toe = posed_head(m, &inst, "toe1-1.L");
    assert!(toe.z > foot.z + 0.08, "toe {toe} ankle {foot}");
    // Left is +X.
    assert!(posed_head(m, &inst, "upperarm01.L").x > 0.1);
    assert!(posed_head(m, &inst, "upperarm01.R").x < -0.1);
}

#[test]
fn macro_parameters_change_the_body_as_named() {
    let m = model();
    let height = |p: &ShapeParams| {
        let v = m.instance(p, &Pose::rest()).rest;
        let (lo, hi) = v
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), p| (l.min(p.y), h.max(p.y)));
        hi - lo
    };
    let volume = |p: &ShapeParams| signed_volume(&m.instance(p, &Pose::rest()).rest, &m.faces);
    let base = ShapeParams::default();
    // `base` with some settings changed.
    let with = |edit: fn(&mut ShapeParams)| {
        let mut s = base.clone();
        edit(&mut s);
        s
    };
    let male = with(|s| s.gender = 1.0);
    let female = with(|s| s.gender = 0.0);
    assert!(height(&male) > height(&female) + 0.08);
    let child = with(|s| s.age = 0.1);
    assert!(height(&child) < 1.4, "child {}", height(&child));
    let tall = with(|s| s.height = 1.0);
    let short = with(|s| s.height = 0.0);
    assert!(height(&tall) > height(&base) + 0.05 && height(&short) < height(&base) - 0.05);
    // MakeHuman's fat look is max weight with low muscle (max weight with average muscle
    // is a heavier build, only ~10% more volume).
    let heavy = with(|s| {
        s.weight = 1.0;
        s.muscle = 0.1;
    });
    let light = with(|s| s.weight = 0.0);
    assert!(
        volume(&heavy) > 1.2 * volume(&base),
        "{} {}",
        volume(&heavy),
        volume(&base)
    );
    assert!(volume(&light) < 0.9 * volume(&base));
    // Local: longer upper arms move the elbow away from the shoulder.
    let arm_len = |p: &ShapeParams| {
        let i = m.instance(p, &Pose::rest());
        posed_head(m, &i, "lowerarm01.L").distance(posed_head(m, &i, "upperarm01.L"))
    };
    let long = with(|s| s.local.upperarm_length = 1.0);
    assert!(arm_len(&long) > arm_len(&base) + 0.02);
    // Head scale grows the head (distance head joint to top of the skull).
    let head_size = |p: &ShapeParams| {
        let i = m.instance(p, &Pose::rest());
        let top = i.rest.iter().map(|v| v.y).fold(f32::MIN, f32::max);
        top - posed_head(m, &i, "head").y
    };
    let big = with(|s| s.local.head_scale = 1.5);
    assert!(head_size(&big) > 1.1 * head_size(&base));
}

#[test]
fn presets_and_shipped_t_pose_agree() {
    let m = model();
    let s = ShapeParams::default();
    let arm_elevation = |p: &Pose| {
        let i = m.instance(&s, p);
        let d = posed_head(m, &i, "lowerarm01.L") - posed_head(m, &i, "upperarm01.L");
        d.y.atan2(d.x.abs()).to_degrees()
    };
    let elbow = |p: &Pose| {
        let i = m.instance(&s, p);
        let a = posed_head(m, &i, "lowerarm01.L") - posed_head(m, &i, "upperarm01.L");
        let b = posed_head(m, &i, "wrist.L") - posed_head(m, &i, "lowerarm01.L");
        a.angle_between(b).to_degrees()
    };
    assert!((arm_elevation(&Pose::t_pose())).abs() < 2.0);
    assert!((arm_elevation(&Pose::a_pose()) + 45.0).abs() < 2.0);
    assert!(elbow(&Pose::t_pose()) < 2.0);
    // The MPFB T-pose (bone-local Euler angles in Blender frames) must also give horizontal
    // arms and straight elbows: this checks bone frames, rolls and the Euler convention.
    let shipped = Pose::shipped(&m.paths.poses());
    let (_, mpfb) = shipped
        .iter()
        .find(|(n, _)| n.starts_with("default_fk"))
        .expect("default_fk/t-pose.json");
    let e = arm_elevation(mpfb);
    assert!(e.abs() < 6.0, "MPFB T-pose elevation {e}");
    // (MPFB leaves the elbow a few degrees bent.)
    assert!(elbow(mpfb) < 10.0, "MPFB T-pose elbow {}", elbow(mpfb));
}

#[test]
fn hinge_joints_bend_the_right_way() {
    let m = model();
    let s = ShapeParams::default();
    let mut p = Pose::a_pose();
    p.arm_l.elbow = Some(1.5);
    p.leg_l.knee = Some(1.2);
    let i = m.instance(&s, &p);
    let sh = posed_head(m, &i, "upperarm01.L");
    let el = posed_head(m, &i, "lowerarm01.L");
    let wr = posed_head(m, &i, "wrist.L");
    let bend = (el - sh).angle_between(wr - el);
    assert!((bend - 1.5).abs() < 0.03, "elbow bend {bend}");
    // Elbow flexion brings the hand forwards.
    assert!(wr.z > el.z + 0.1, "wrist {wr} elbow {el}");
    let hip = posed_head(m, &i, "upperleg01.L");
    let kn = posed_head(m, &i, "lowerleg01.L");
    let an = posed_head(m, &i, "foot.L");
    let bend = (kn - hip).angle_between(an - kn);
    assert!((bend - 1.2).abs() < 0.03, "knee bend {bend}");
    // Knee flexion sends the heel backwards.
    assert!(an.z < kn.z - 0.2, "ankle {an} knee {kn}");
    // Hip flexion raises the knee forwards; arm flexion raises the hand forwards.
    let mut q = Pose::a_pose();
    q.leg_r.flexion = 1.2;
    q.arm_r.flexion = 1.2;
    let j = m.instance(&s, &q);
    let r = m.instance(&s, &Pose::a_pose());
    assert!(posed_head(m, &j, "lowerleg01.R").z > posed_head(m, &r, "lowerleg01.R").z + 0.2);
    assert!(posed_head(m, &j, "wrist.R").z > posed_head(m, &r, "wrist.R").z + 0.2);
    // Spine flexion bends forwards, neck twist turns the face to the left (+X).
    let mut t = Pose::rest();
    t.spine_flex = 0.5;
    t.neck_twist = 0.6;
    let k = m.instance(&s, &t);
    let r0 = m.instance(&s, &Pose::rest());
    assert!(posed_head(m, &k, "head").z > posed_head(m, &r0, "head").z + 0.1);
    let nose = |inst: &Instance| {
        // The most forward head vertex in the rest pose.
        let idx = (0..inst.rest.len())
            .filter(|&v| r0.rest[v].y > 0.7)
            .max_by(|&a, &b| r0.rest[a].z.total_cmp(&r0.rest[b].z))
            .unwrap();
        inst.posed[idx]
    };
    assert!(nose(&k).x > nose(&r0).x + 0.03);
}

#[test]
fn generation_is_deterministic_and_shares_topology() {
    let m = model();
    let gen_once = |seed: u64| {
        let mut rng = StdRng::seed_from_u64(seed);
        let s = ShapeParams::sample(&mut rng, ShapeTier::Extreme);
        let p = Pose::sample(&mut rng, &PoseLimits::default());
        m.mesh(&s, &p)
    };
    let a = gen_once(11);
    let b = gen_once(11);
    let c = gen_once(12);
    assert_eq!(a.v, b.v);
    assert_eq!(a.f, c.f);
    assert_eq!(a.v.len(), c.v.len());
    assert_ne!(a.v, c.v);
}

#[test]
fn sampled_meshes_are_clean() {
    let m = model();
    let mut rng = StdRng::seed_from_u64(5);
    let limits = PoseLimits::default();
    let mut worst_flip = 0;
    let mut cases = Vec::new();
    for a in ARCHETYPES {
        cases.push(ShapeParams::sample_archetype(&mut rng, a));
    }
    for _ in 0..8 {
        cases.push(ShapeParams::sample(&mut rng, ShapeTier::Varied));
    }
    for s in &cases {
        let p = Pose::sample(&mut rng, &limits);
        let inst = m.instance(s, &p);
        let q = m.quality(&inst);
        assert_eq!(q.non_finite_vertices, 0);
        assert_eq!(q.degenerate_faces, 0, "{q:?}");
        assert!(q.mean_quality > 0.6, "{q:?}");
        worst_flip = worst_flip.max(q.flipped_faces);
        // Skinning folds are rare: well under 0.5% of the faces.
        assert!(q.flipped_faces * 200 < q.n_faces, "{q:?}\n{s:?}\n{p:?}");
        // The rest shape itself has no flipped faces relative to the template.
        let rest = stablescore_data_gen::quality::quality_report(&inst.rest, &m.faces, None);
        assert_eq!(rest.degenerate_faces, 0);
    }
    eprintln!(
        "worst flipped faces over {} samples: {worst_flip}",
        cases.len()
    );
}

#[test]
fn exported_skin_is_consistent() {
    let m = model();
    let base = m.shaped_base(&ShapeParams::default());
    for rig in [&m.rig, &m.mixamo] {
        let skin = m.skin(rig, &base);
        assert_eq!(skin.joint_names.len(), rig.n_bones());
        assert_eq!(skin.joints.len(), m.n_vertices());
        for w in &skin.weights {
            let s: f32 = w.iter().sum();
            assert!((s - 1.0).abs() < 1e-4);
        }
        // Inverse bind maps each joint's head to the origin and its Y axis to +Y.
        let skel = rig.skeleton(&base);
        for (b, ib) in skin.inverse_bind.iter().enumerate() {
            let h = ib.transform_point3(skel.heads[b].as_dvec3());
            assert!(h.length() < 1e-5);
            let t = ib.transform_point3(skel.tails[b].as_dvec3());
            assert!(
                t.x.abs() < 1e-4 && t.z.abs() < 1e-4 && t.y > 0.0,
                "{} {t}",
                rig.bones[b]
            );
        }
    }
    // The skinned rest mesh validates as a mesh with a skin (indices, lengths).
    let sk = m.skinned_rest_mesh(&ShapeParams::default(), &m.mixamo);
    stablescore_mesh::io::validate(&sk).expect("valid skinned mesh");
    assert_eq!(sk.skin.as_ref().unwrap().joint_names.len(), 52);
    // Rest pose skinning with identity deformations reproduces the rest mesh.
    let rest = m.body_of(&base);
    let d = vec![Affine3A::IDENTITY; m.rig.n_bones()];
    let v = m.rig.skin(&rest, &d);
    for (a, b) in v.iter().zip(&rest) {
        assert!((*a - *b).length() < 1e-6);
    }
}

#[test]
fn template_geodesic_table_matches_dijkstra() {
    use stablescore_data_gen::geodesic_table::DEFAULT_SAMPLES;
    use stablescore_mesh::geodesic::EdgeGraph;
    let m = model();
    let t0 = std::time::Instant::now();
    let table = m.geodesic_table(DEFAULT_SAMPLES).expect("geodesic table");
    eprintln!(
        "geodesic table load/build: {:.2}s",
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(table.n_vertices(), m.n_vertices());
    assert_eq!(table.n_samples(), DEFAULT_SAMPLES);
    let rest = m.body_of(&m.shaped_base(&ShapeParams::default()));
    let vd: Vec<glam::DVec3> = rest.iter().map(|p| p.as_dvec3()).collect();
    let g = EdgeGraph::new(&vd, &m.faces).unwrap();
    let mut worst_err = 0.0f32;
    for src in [0usize, 4223, 9000, 13379] {
        let d = g.dijkstra(src);
        for dst in (0..m.n_vertices()).step_by(7) {
            let approx = table.distance(src, dst);
            let err = (approx - d[dst] as f32).abs();
            let bound = table.nearest_distance(src)
                + table.nearest_distance(dst)
                + 2.0 * table.scale
                + 1e-5;
            assert!(err <= bound, "{src}->{dst}: {approx} vs {}", d[dst]);
            worst_err = worst_err.max(err);
        }
    }
    // Sample spacing is a couple of centimetres, so errors stay small.
    assert!(worst_err < 0.06, "worst error {worst_err} m");
    // Top of the head to the sole is more than 1.5 m along the surface.
    let top = (0..m.n_vertices())
        .max_by(|&a, &b| rest[a].y.total_cmp(&rest[b].y))
        .unwrap();
    let bottom = (0..m.n_vertices())
        .min_by(|&a, &b| rest[a].y.total_cmp(&rest[b].y))
        .unwrap();
    assert!(table.distance(top, bottom) > 1.5);
}

/// `hm08.mirror`: `i j side` per base vertex (j = mirror image of i).
fn mirror_map(m: &TemplateModel) -> Vec<u32> {
    let text = std::fs::read_to_string(m.paths.mpfb2.join("mesh_metadata/hm08.mirror")).unwrap();
    let mut map = vec![0u32; m.base_rest.len()];
    for line in text.lines() {
        let mut it = line.split_whitespace();
        let (Some(i), Some(j)) = (it.next(), it.next()) else {
            continue;
        };
        map[i.parse::<usize>().unwrap()] = j.parse().unwrap();
    }
    map
}

#[test]
fn symmetric_poses_give_mirror_symmetric_bodies() {
    let m = model();
    let mirror = mirror_map(m);
    let mut p = Pose::a_pose();
    for arm in [&mut p.arm_l, &mut p.arm_r] {
        arm.elevation = Some(0.4);
        arm.flexion = 0.5;
        arm.twist = 0.3;
        arm.elbow = Some(1.0);
        arm.wrist = 0.3;
    }
    for leg in [&mut p.leg_l, &mut p.leg_r] {
        leg.flexion = 0.6;
        leg.abduction = 0.2;
        leg.twist = 0.2;
        leg.knee = Some(0.8);
        leg.ankle = 0.2;
    }
    p.spine_flex = 0.3;
    p.neck_flex = 0.2;
    p.finger_curl = 0.5;
    let s = ShapeParams::default();
    let rest = m.instance(&s, &Pose::rest());
    let posed = m.instance(&s, &p);
    let flip = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
    let err = |inst: &Instance| {
        (0..m.n_vertices())
            .map(|i| {
                let j =
                    m.base_to_body[mirror[m.body_to_base[i] as usize] as usize].unwrap() as usize;
                (flip(inst.posed[i]) - inst.posed[j]).length()
            })
            .fold(0.0f32, f32::max)
    };
    let e0 = err(&rest);
    let e1 = err(&posed);
    eprintln!("max mirror error: rest {e0:.5} m, posed {e1:.5} m");
    // The rest body is mirror-symmetric; the posed body must stay so
    // (a wrong side sign would move one arm forwards and the other backwards by decimetres).
    assert!(e0 < 1e-3, "rest asymmetry {e0}");
    assert!(e1 < 1e-3, "posed asymmetry {e1} (rest {e0})");
}

#[test]
fn template_meshes_carry_the_body_uv_layout() {
    let m = model();
    let (uv, f_uv) = m.uv.as_ref().expect("base.obj UVs cover the body");
    assert_eq!(f_uv.len(), m.faces.len());
    let mesh = m.to_mesh(&m.body_of(&m.base_rest));
    assert_eq!(mesh.f_uv.as_ref().map(|x| x.len()), Some(mesh.f.len()));
    assert!(f_uv.iter().flatten().all(|&i| (i as usize) < uv.len()));
    assert!(
        uv.iter()
            .all(|p| (-1e-4..=1.0001).contains(&p.x) && (-1e-4..=1.0001).contains(&p.y))
    );
    // UV seams: more UV points than vertices, and corners of one vertex may differ.
    assert!(uv.len() > m.n_vertices());
    // A face's UV triangle is not degenerate for most faces (a real layout, not zeros).
    let area = |t: &[u32; 3]| {
        let (a, b, c) = (uv[t[0] as usize], uv[t[1] as usize], uv[t[2] as usize]);
        ((b - a).perp_dot(c - a)).abs()
    };
    let ok = f_uv.iter().filter(|t| area(t) > 1e-9).count();
    assert!(
        ok as f64 > 0.99 * f_uv.len() as f64,
        "{ok} of {}",
        f_uv.len()
    );
}

#[test]
fn the_template_landmarks_are_its_tips_then_spread_points() {
    use stablescore_data_gen::landmarks::template_landmarks;
    let model = model();
    let rest = model.mesh(&ShapeParams::default(), &Pose::rest());
    let parts = model.body_parts();
    let l = template_landmarks(&rest, &parts, 4).unwrap();
    let names: Vec<&str> = l.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "head",
            "hand_left",
            "hand_right",
            "foot_left",
            "foot_right",
            "point_6",
            "point_7",
            "point_8",
            "point_9"
        ]
    );
    let at = |name: &str| rest.v[l.iter().find(|(n, _)| n == name).unwrap().1 as usize];
    let (bb_lo, bb_hi) = rest.bounding_box();
    // The head tip is the top of the body; the feet are at its bottom, the hands between.
    assert!((at("head").y - bb_hi.y).abs() < 1e-9);
    for foot in ["foot_left", "foot_right"] {
        assert!(
            at(foot).y < bb_lo.y + 0.1 * (bb_hi.y - bb_lo.y),
            "{foot} {}",
            at(foot)
        );
    }
    for hand in ["hand_left", "hand_right"] {
        let h = at(hand).y;
        assert!(h > at("foot_left").y && h < at("head").y, "{hand} {h}");
    }
    // Left and right on opposite sides of the body's mid-plane, mirror images.
    let cx = rest.v.iter().map(|p| p.x).sum::<f64>() / rest.v.len() as f64;
    for (a, b) in [("hand_left", "hand_right"), ("foot_left", "foot_right")] {
        assert!(
            (at(a).x - cx) * (at(b).x - cx) < 0.0,
            "{a} and {b} on one side"
        );
        let mirror = glam::DVec3::new(2.0 * cx - at(b).x, at(b).y, at(b).z);
        assert!(at(a).distance(mirror) < 0.05, "{a} is not {b}'s mirror");
    }
    // The extra points are distinct vertices, none of them a tip.
    let mut ids: Vec<u32> = l.iter().map(|(_, i)| *i).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), l.len());
}
