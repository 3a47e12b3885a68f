//! Template-made characters for the applications (texture and rig transfer): a body of the
//! parametric template carrying `base.obj`'s UV layout, a procedural texture painted in that
//! UV space and a glTF-style skin of one of the template's rigs, so that
//! `stablescore transfer texture|rig` can run on template pairs and be checked against the
//! known ground truth.
//!
//! The texture colours every vertex by the body region of its dominant skin joint
//! ([`region_color`]: left and right sides differ, so mirrored matches show), interpolates
//! those colours over each UV triangle and multiplies a UV-space checker on top (fine detail:
//! a wrong or smeared correspondence visibly breaks the cells). Islands are padded a few
//! texels so that bilinear sampling at seams does not pick up the background.
//!
//! A posed character's skin has the posed mesh as its bind pose: joint `j`'s rest world
//! matrix `W_j = IBM_j^{-1}` of the rest skin becomes `T_j W_j`, `T_j` the rigid motion the
//! pose gives that joint ([`joint_motions`]).

use glam::{Affine3A, DMat4, DQuat, DVec3, Vec2};
use image::RgbaImage;
use stablescore_apply::rig::dominant_joint;
use stablescore_apply::texture::{dilate, rasterize_uv};
use stablescore_mesh::{Mesh, Skin};

use crate::model::TemplateModel;
use crate::pose::Pose;
use crate::rig::{BodyPart, Rig, body_part};
use crate::shape::ShapeParams;

/// Options of [`template_character`].
#[derive(Clone, Debug, PartialEq)]
pub struct CharacterConfig {
    /// Pose of the body (also the bind pose of its skin); `None` for the rest pose.
    pub pose: Option<Pose>,
    /// Width and height of the texture in texels.
    pub texture_size: u32,
    /// Checker cells across the atlas in each direction (0: no checker).
    pub checker_cells: u32,
    /// Brightness factor of the dark checker cells (light cells keep the region colour).
    pub checker_dark: f32,
    /// Texels each UV island is grown by (seam padding).
    pub dilate: u32,
}

impl Default for CharacterConfig {
    /// Rest pose, 1024 x 1024 texels, 64 x 64 checker cells (16 texels each) with dark cells
    /// at 55 % brightness, 4 texels of padding.
    fn default() -> Self {
        Self {
            pose: None,
            texture_size: 1024,
            checker_cells: 64,
            checker_dark: 0.55,
            dilate: 4,
        }
    }
}

/// sRGB colour of a body region (left and right sides in different hues).
pub fn region_color(part: BodyPart) -> [u8; 3] {
    match part {
        BodyPart::Head => [235, 200, 160],
        BodyPart::Torso => [70, 130, 200],
        BodyPart::LeftArm => [220, 60, 50],
        BodyPart::LeftHand => [250, 160, 40],
        BodyPart::RightArm => [60, 180, 80],
        BodyPart::RightHand => [40, 210, 200],
        BodyPart::LeftLeg => [150, 60, 190],
        BodyPart::LeftFoot => [240, 110, 200],
        BodyPart::RightLeg => [120, 90, 40],
        BodyPart::RightFoot => [200, 220, 60],
    }
}

/// Per vertex, the [`region_color`] of the body region of its dominant joint (largest skin
/// weight; the torso's colour for unskinned vertices).
pub fn region_colors(skin: &Skin) -> Vec<[u8; 3]> {
    dominant_joint(skin)
        .iter()
        .map(|j| {
            let part = j
                .and_then(|j| skin.joint_names.get(j))
                .map_or(BodyPart::Torso, |name| body_part(name));
            region_color(part)
        })
        .collect()
}

/// Paint a texture in UV space: every texel whose centre lies in UV triangle `i` (see
/// `stablescore_apply::texture::rasterize_uv`) gets the corner colours of face `f[i]`
/// interpolated with the texel's barycentrics, `c = sum_k b_k c_{f[i][k]}` (sRGB values),
/// times `checker_dark` on dark checker cells: cell `(floor(u n), floor(v n))` is dark when
/// the sum of its indices is odd, with `(u, v) = ((x + 1/2) / W, 1 - (y + 1/2) / H)` the texel
/// centre and `n = checker_cells`. Then islands are grown by `dilate` texels and the rest of
/// the atlas gets the mean colour (`stablescore_apply::texture::dilate`). Alpha is 255.
pub fn paint_texture(
    uv: &[Vec2],
    f_uv: &[[u32; 3]],
    f: &[[u32; 3]],
    vertex_colors: &[[u8; 3]],
    cfg: &CharacterConfig,
) -> anyhow::Result<RgbaImage> {
    let size = cfg.texture_size;
    anyhow::ensure!(
        (1..=8192).contains(&size),
        "texture size must be in 1..=8192, got {size}"
    );
    anyhow::ensure!(
        f_uv.len() == f.len(),
        "{} UV faces for {} faces",
        f_uv.len(),
        f.len()
    );
    if let Some(k) = f_uv.iter().flatten().find(|&&k| k as usize >= uv.len()) {
        anyhow::bail!("UV index {k} out of range ({} UV points)", uv.len());
    }
    if let Some(k) = f
        .iter()
        .flatten()
        .find(|&&k| k as usize >= vertex_colors.len())
    {
        anyhow::bail!("vertex {k} has no colour ({} colours)", vertex_colors.len());
    }
    let map = rasterize_uv(uv, f_uv, size, size);
    let n = cfg.checker_cells as f64;
    let s = f64::from(size);
    let mut img = RgbaImage::new(size, size);
    let mut coverage = vec![false; map.face.len()];
    for (i, (&fi, b)) in map.face.iter().zip(&map.bary).enumerate() {
        if fi == u32::MAX {
            continue;
        }
        let (x, y) = ((i % size as usize) as f64, (i / size as usize) as f64);
        let dark = cfg.checker_cells > 0 && {
            let (u, v) = ((x + 0.5) / s, 1.0 - (y + 0.5) / s);
            ((u * n).floor() as i64 + (v * n).floor() as i64).rem_euclid(2) == 1
        };
        let gain = if dark {
            f64::from(cfg.checker_dark)
        } else {
            1.0
        };
        let corners = f[fi as usize].map(|k| vertex_colors[k as usize]);
        let mut rgba = [255u8; 4];
        for (c, out) in rgba.iter_mut().take(3).enumerate() {
            let value: f64 = (0..3).map(|k| b[k] * f64::from(corners[k][c])).sum();
            *out = (value * gain).round().clamp(0.0, 255.0) as u8;
        }
        img.put_pixel(
            (i % size as usize) as u32,
            (i / size as usize) as u32,
            image::Rgba(rgba),
        );
        coverage[i] = true;
    }
    dilate(&mut img, &coverage, cfg.dilate);
    Ok(img)
}

/// The rigid motion of every joint of `rig` under the default-rig bone deformations `d` of
/// a pose (`heads`: the joints' rest positions).
///
/// For the default rig itself `T_j = D_j`. For another rig (Mixamo), joint `j` follows the
/// default bones that move the same skin: with overlaps
/// `a_jb = sum_v w^rig_{vj} w^default_{vb}`, the rotation is the normalised `a`-weighted sum
/// of the bones' rotation quaternions (signs aligned) and the head goes to
/// `sum_b a_jb D_b(h_j) / sum_b a_jb`. A joint that weights no vertex moves with its parent
/// (the root, with the default rig's root).
pub fn joint_motions(
    model: &TemplateModel,
    rig: &Rig,
    d: &[Affine3A],
    heads: &[DVec3],
) -> anyhow::Result<Vec<DMat4>> {
    let default = &model.rig;
    anyhow::ensure!(
        d.len() == default.n_bones(),
        "{} bone deformations for the {} bones of the default rig",
        d.len(),
        default.n_bones()
    );
    anyhow::ensure!(
        heads.len() == rig.n_bones(),
        "{} joint heads for the {} bones of rig '{}'",
        heads.len(),
        rig.n_bones(),
        rig.name
    );
    let to_dmat = |a: &Affine3A| glam::Mat4::from(*a).as_dmat4();
    if rig.bones == default.bones {
        return Ok(d.iter().map(to_dmat).collect());
    }
    let n = rig.weights.n_vertices();
    anyhow::ensure!(
        n == default.weights.n_vertices(),
        "rig '{}' weights {n} vertices, the default rig {}",
        rig.name,
        default.weights.n_vertices()
    );
    let nb = default.n_bones();
    let mut overlap = vec![0.0f64; rig.n_bones() * nb];
    for v in 0..n {
        for (j, wj) in rig.weights.of(v) {
            for (b, wb) in default.weights.of(v) {
                overlap[j * nb + b] += f64::from(wj) * f64::from(wb);
            }
        }
    }
    let motion: Vec<(DQuat, DMat4)> = d
        .iter()
        .map(|a| {
            let m = to_dmat(a);
            (DQuat::from_mat4(&m).normalize(), m)
        })
        .collect();
    let mut out: Vec<DMat4> = Vec::with_capacity(rig.n_bones());
    for j in 0..rig.n_bones() {
        let row = &overlap[j * nb..(j + 1) * nb];
        let total: f64 = row.iter().sum();
        if total <= 0.0 {
            let t = match rig.parents[j] {
                Some(p) if p < out.len() => out[p],
                _ => motion[0].1,
            };
            out.push(t);
            continue;
        }
        let lead = (0..nb)
            .max_by(|&a, &b| row[a].total_cmp(&row[b]))
            .unwrap_or(0);
        let mut q = DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0);
        let mut head = DVec3::ZERO;
        for (b, &a) in row.iter().enumerate() {
            if a > 0.0 {
                let qb = motion[b].0;
                let qb = if qb.dot(motion[lead].0) < 0.0 {
                    -qb
                } else {
                    qb
                };
                q += qb * a;
                head += motion[b].1.transform_point3(heads[j]) * a;
            }
        }
        let q = q.normalize();
        let head = head / total;
        out.push(
            DMat4::from_translation(head)
                * DMat4::from_quat(q)
                * DMat4::from_translation(-heads[j]),
        );
    }
    Ok(out)
}

/// A template character of `shape`: the body in `cfg.pose` (rest pose without one) with the
/// template's UV layout ([`TemplateModel::uv`]), a texture painted by [`paint_texture`] from
/// the [`region_colors`] of `rig`'s skin, and that skin ([`TemplateModel::skin`], four
/// influences per vertex) bound to this very mesh: for a pose, `IBM'_j = (T_j W_j)^{-1}`
/// with `W_j` the rest joint matrix and `T_j` from [`joint_motions`]. Vertex order and
/// positions are those of [`TemplateModel::mesh`] for the same shape and pose.
///
/// Errors: the template has no UV layout, or the texture options are out of range.
pub fn template_character(
    model: &TemplateModel,
    shape: &ShapeParams,
    rig: &Rig,
    cfg: &CharacterConfig,
) -> anyhow::Result<Mesh> {
    let Some((uv, f_uv)) = &model.uv else {
        anyhow::bail!(
            "the template has no UV layout ({} does not cover the body faces with UVs): cannot texture a character",
            model.paths.base_obj().display()
        );
    };
    let mut mesh = model.skinned_rest_mesh(shape, rig);
    let Some(mut skin) = mesh.skin.take() else {
        anyhow::bail!("the template gave no skin for rig '{}'", rig.name);
    };
    if let Some(pose) = &cfg.pose {
        let inst = model.instance(shape, pose);
        let world: Vec<DMat4> = skin.inverse_bind.iter().map(|m| m.inverse()).collect();
        let heads: Vec<DVec3> = world
            .iter()
            .map(|w| w.transform_point3(DVec3::ZERO))
            .collect();
        let motions = joint_motions(model, rig, &inst.deformations, &heads)?;
        skin.inverse_bind = world
            .iter()
            .zip(&motions)
            .map(|(w, t)| (*t * *w).inverse())
            .collect();
        mesh.v = inst.posed.iter().map(|p| p.as_dvec3()).collect();
    }
    let colors = region_colors(&skin);
    let texture = paint_texture(uv, f_uv, &mesh.f, &colors, cfg)?;
    mesh.texture = Some(texture);
    mesh.skin = Some(skin);
    stablescore_mesh::io::validate(&mesh)
        .map_err(|e| anyhow::anyhow!("template character is not a valid mesh: {e}"))?;
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plain(size: u32) -> CharacterConfig {
        CharacterConfig {
            texture_size: size,
            checker_cells: 0,
            dilate: 0,
            ..CharacterConfig::default()
        }
    }

    /// One UV triangle (0,0), (1,0), (0,1) on an 8 x 8 atlas with red, green, blue corners.
    fn corner_triangle(cfg: &CharacterConfig) -> RgbaImage {
        let uv = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(0.0, 1.0),
        ];
        let colors = [[255, 0, 0], [0, 255, 0], [0, 0, 255]];
        paint_texture(&uv, &[[0, 1, 2]], &[[0, 1, 2]], &colors, cfg).unwrap()
    }

    #[test]
    fn texels_inside_a_uv_triangle_interpolate_corner_colours() {
        let img = corner_triangle(&plain(8));
        // Texel (0, 7): centre (0.5, 7.5) -> (u, v) = (1/16, 1/16), barycentrics
        // (7/8, 1/16, 1/16): (223.125, 15.94, 15.94) -> (223, 16, 16).
        assert_eq!(img.get_pixel(0, 7).0, [223, 16, 16, 255]);
        // Texel (3, 4): (u, v) = (7/16, 7/16), barycentrics (1/8, 7/16, 7/16).
        assert_eq!(img.get_pixel(3, 4).0, [32, 112, 112, 255]);
        // Texel (6, 1) lies outside (u + v = 26/16 > 1): without dilation it gets the mean
        // colour of the 36 covered texels.
        let mut sum = [0u32; 3];
        for y in 0..8u32 {
            for x in 0..=y {
                for (k, c) in img.get_pixel(x, y).0.iter().take(3).enumerate() {
                    sum[k] += u32::from(*c);
                }
            }
        }
        let mean = sum.map(|s| (f64::from(s) / 36.0).round() as u8);
        assert_eq!(img.get_pixel(6, 1).0[..3], mean);
    }

    #[test]
    fn checker_darkens_odd_cells() {
        let cfg = CharacterConfig {
            checker_cells: 2,
            checker_dark: 0.5,
            ..plain(8)
        };
        let img = corner_triangle(&cfg);
        // (0, 7) is in cell (0, 0): light, unchanged.
        assert_eq!(img.get_pixel(0, 7).0, [223, 16, 16, 255]);
        // Texel (5, 7): (u, v) = (11/16, 1/16), cell (1, 0): dark. Barycentrics
        // (1/4, 11/16, 1/16) -> (63.75, 175.3, 15.9) / 2 -> (32, 88, 8).
        assert_eq!(img.get_pixel(5, 7).0, [32, 88, 8, 255]);
        // Texel (0, 2): (1/16, 11/16), cell (0, 1): dark; barycentrics (1/4, 1/16, 11/16).
        assert_eq!(img.get_pixel(0, 2).0, [32, 8, 88, 255]);
    }

    #[test]
    fn dilation_pads_across_the_triangle_edge() {
        let undilated = corner_triangle(&plain(8));
        let img = corner_triangle(&CharacterConfig {
            dilate: 1,
            ..plain(8)
        });
        // Texel centres are covered when u + v <= 1 (edges inclusive), i.e. x + 7 - y <= 7.
        let covered = |x: i64, y: i64| (0..8).contains(&x) && (0..8).contains(&y) && x <= y;
        // Texel (4, 3) is just outside; one pass gives it the rounded mean of its covered
        // 8-neighbours (3, 3), (3, 4), (4, 4) of the undilated image.
        let mut sum = [0u32; 4];
        let mut count = 0u32;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (x, y) = (4 + dx, 3 + dy);
                if (dx, dy) != (0, 0) && covered(x, y) {
                    count += 1;
                    for (k, c) in undilated.get_pixel(x as u32, y as u32).0.iter().enumerate() {
                        sum[k] += u32::from(*c);
                    }
                }
            }
        }
        assert_eq!(count, 3);
        let want = sum.map(|s| ((s + count / 2) / count) as u8);
        assert_eq!(img.get_pixel(4, 3).0, want);
        // Covered texels are unchanged by dilation.
        assert_eq!(img.get_pixel(0, 7), undilated.get_pixel(0, 7));
        // Two texels out, (6, 2) is not reached by one pass: the mean of the covered texels.
        assert_eq!(img.get_pixel(6, 2), undilated.get_pixel(6, 2));
    }

    #[test]
    fn bad_inputs_are_errors() {
        let uv = [Vec2::ZERO, Vec2::X, Vec2::Y];
        let c = [[0u8; 3]; 3];
        let e = paint_texture(&uv, &[[0, 1, 2]], &[[0, 1, 2]], &c, &plain(0)).unwrap_err();
        assert!(e.to_string().contains("texture size"), "{e}");
        let e = paint_texture(&uv, &[[0, 1, 3]], &[[0, 1, 2]], &c, &plain(8)).unwrap_err();
        assert!(e.to_string().contains("UV index 3"), "{e}");
        let e = paint_texture(&uv, &[[0, 1, 2]], &[[0, 1, 5]], &c, &plain(8)).unwrap_err();
        assert!(e.to_string().contains("vertex 5"), "{e}");
        let e = paint_texture(&uv, &[], &[[0, 1, 2]], &c, &plain(8)).unwrap_err();
        assert!(e.to_string().contains("UV faces"), "{e}");
    }

    #[test]
    fn region_colours_follow_the_dominant_joint() {
        let skin = Skin {
            joint_names: vec!["mixamorig:Hips".into(), "mixamorig:LeftHand".into()],
            parents: vec![None, Some(0)],
            inverse_bind: vec![DMat4::IDENTITY; 2],
            joints: vec![[0, 1, 0, 0], [0, 1, 0, 0], [0; 4]],
            weights: vec![[0.3, 0.7, 0.0, 0.0], [0.9, 0.1, 0.0, 0.0], [0.0; 4]],
        };
        let c = region_colors(&skin);
        assert_eq!(c[0], region_color(BodyPart::LeftHand));
        assert_eq!(c[1], region_color(BodyPart::Torso));
        assert_eq!(c[2], region_color(BodyPart::Torso));
        // The ten regions are told apart.
        let parts = [
            BodyPart::Head,
            BodyPart::Torso,
            BodyPart::LeftArm,
            BodyPart::LeftHand,
            BodyPart::RightArm,
            BodyPart::RightHand,
            BodyPart::LeftLeg,
            BodyPart::LeftFoot,
            BodyPart::RightLeg,
            BodyPart::RightFoot,
        ];
        let set: std::collections::HashSet<[u8; 3]> =
            parts.iter().map(|&p| region_color(p)).collect();
        assert_eq!(set.len(), parts.len());
    }
}
