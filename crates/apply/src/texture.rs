//! Texture transfer through a dense correspondence (paper Sec. 4.4, Fig. 6).
//!
//! Two directions:
//! - re-export: the registered mesh keeps the source's UVs, so the source texture
//!   applies unchanged ([`with_source_appearance`]);
//! - baking: the donor's appearance is written into the receiver's UV layout
//!   ([`bake_texture`]): every texel centre inside a receiver UV triangle is mapped to
//!   the receiver surface (barycentrics), through the correspondence to the donor
//!   surface, and the donor's texture (or vertex colours) is sampled there.

use glam::{DVec3, Vec2, Vec3};
use image::RgbaImage;
use rayon::prelude::*;
use stablescore_mesh::bvh::Bvh;
use stablescore_mesh::{Mesh, Skin};

use crate::appearance::{Appearance, srgb_to_linear};
use crate::correspondence::Correspondence;
use crate::error::{ApplyError, Result, Role};
use crate::topology::check_same_topology;

/// Options of [`bake_texture`].
#[derive(Clone, Debug, PartialEq)]
pub struct BakeConfig {
    /// Width and height of the baked texture in texels.
    pub size: u32,
    /// Texels to grow each UV island by (seam padding).
    pub dilate: u32,
}

impl Default for BakeConfig {
    /// 1024 x 1024, 4 texels of padding.
    fn default() -> Self {
        Self {
            size: 1024,
            dilate: 4,
        }
    }
}

/// Output of [`bake_texture`].
#[derive(Clone, Debug)]
pub struct BakeResult {
    /// The baked texture (RGBA8, sRGB).
    pub image: RgbaImage,
    /// Texels whose centre lies in a UV triangle (before dilation), row-major.
    pub coverage: Vec<bool>,
    /// Texels whose three face corners mapped to one donor face (barycentrics
    /// interpolated exactly).
    pub n_same_face: usize,
    /// Texels mapped by projecting the interpolated point onto the donor surface.
    pub n_projected: usize,
}

impl BakeResult {
    /// Number of texels inside UV triangles.
    pub fn n_covered(&self) -> usize {
        self.coverage.iter().filter(|&&c| c).count()
    }
}

/// A texel's surface point: face and barycentrics, per texel (`u32::MAX`: none).
#[derive(Clone, Debug)]
pub struct TexelMap {
    pub width: u32,
    pub height: u32,
    pub face: Vec<u32>,
    pub bary: Vec<[f64; 3]>,
}

/// Rasterize UV triangles into a `width x height` texel grid.
///
/// Corner `k` of face `i` sits at texel coordinates
/// `P_k = (u W, (1 - v) H)` (OBJ convention, row 0 at the top); a texel `(x, y)` is
/// covered when its centre `c = (x + 1/2, y + 1/2)` has barycentrics
/// `b_k = A(c, P_{k+1}, P_{k+2}) / A(P_0, P_1, P_2) >= -1e-9` (edges inclusive; later
/// faces overwrite earlier ones). Faces with zero UV area are skipped; texels outside
/// the image are not written (UVs are taken as an atlas in `[0, 1]^2`).
pub fn rasterize_uv(uv: &[Vec2], f_uv: &[[u32; 3]], width: u32, height: u32) -> TexelMap {
    let (w, h) = (width as usize, height as usize);
    let mut face = vec![u32::MAX; w * h];
    let mut bary = vec![[0.0; 3]; w * h];
    for (fi, t) in f_uv.iter().enumerate() {
        let p = t.map(|k| {
            let q = uv[k as usize];
            (f64::from(q.x) * w as f64, (1.0 - f64::from(q.y)) * h as f64)
        });
        let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (p[1].1 - p[0].1);
        if area.abs() < 1e-12 || !area.is_finite() {
            continue;
        }
        let min_x = p.iter().map(|q| q.0).fold(f64::INFINITY, f64::min);
        let max_x = p.iter().map(|q| q.0).fold(f64::NEG_INFINITY, f64::max);
        let min_y = p.iter().map(|q| q.1).fold(f64::INFINITY, f64::min);
        let max_y = p.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max);
        let x0 = (min_x - 0.5).floor().max(0.0) as usize;
        let y0 = (min_y - 0.5).floor().max(0.0) as usize;
        let x1 = ((max_x - 0.5).ceil().max(-1.0) as i64).min(w as i64 - 1);
        let y1 = ((max_y - 0.5).ceil().max(-1.0) as i64).min(h as i64 - 1);
        if x1 < 0 || y1 < 0 {
            continue;
        }
        let edge = |a: (f64, f64), b: (f64, f64), c: (f64, f64)| {
            (b.0 - a.0) * (c.1 - a.1) - (c.0 - a.0) * (b.1 - a.1)
        };
        for y in y0..=y1 as usize {
            for x in x0..=x1 as usize {
                let c = (x as f64 + 0.5, y as f64 + 0.5);
                let b = [
                    edge(c, p[1], p[2]) / area,
                    edge(p[0], c, p[2]) / area,
                    edge(p[0], p[1], c) / area,
                ];
                if b.iter().all(|&x| x >= -1e-9) {
                    let s = b[0] + b[1] + b[2];
                    face[y * w + x] = fi as u32;
                    bary[y * w + x] = b.map(|x| x.max(0.0) / s);
                }
            }
        }
    }
    TexelMap {
        width,
        height,
        face,
        bary,
    }
}

/// Grow the covered region of `img` by `passes` texels: each pass gives every
/// uncovered texel with a covered 8-neighbour the mean of those neighbours, then
/// marks it covered. Texels still uncovered afterwards get the mean colour of the
/// originally covered texels (so mipmaps do not bleed black). Returns the coverage
/// after dilation.
pub fn dilate(img: &mut RgbaImage, coverage: &[bool], passes: u32) -> Vec<bool> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let mut cov = coverage.to_vec();
    let mut mean = [0f64; 4];
    let mut n = 0usize;
    for (i, p) in img.pixels().enumerate() {
        if coverage[i] {
            for (m, &c) in mean.iter_mut().zip(&p.0) {
                *m += f64::from(c);
            }
            n += 1;
        }
    }
    let mean = mean.map(|m| (m / n.max(1) as f64).round() as u8);
    for _ in 0..passes {
        let mut updates = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                if cov[i] {
                    continue;
                }
                let mut acc = [0u32; 4];
                let mut cnt = 0u32;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if (dx, dy) == (0, 0) || nx < 0 || ny < 0 || nx >= w || ny >= h {
                            continue;
                        }
                        if cov[(ny * w + nx) as usize] {
                            let p = img.get_pixel(nx as u32, ny as u32).0;
                            for k in 0..4 {
                                acc[k] += u32::from(p[k]);
                            }
                            cnt += 1;
                        }
                    }
                }
                if cnt > 0 {
                    updates.push((x as u32, y as u32, acc.map(|a| ((a + cnt / 2) / cnt) as u8)));
                }
            }
        }
        if updates.is_empty() {
            break;
        }
        for (x, y, c) in updates {
            img.put_pixel(x, y, image::Rgba(c));
            cov[(y as i64 * w + x as i64) as usize] = true;
        }
    }
    for (i, p) in img.pixels_mut().enumerate() {
        if !cov[i] {
            p.0 = mean;
        }
    }
    cov
}

/// Donor surface point of the receiver point `sum_k b_k x_k` of a receiver face
/// with corners `tri`: when the three corners map to one donor face, the barycentric
/// combination `sum_k b_k beta_k` of their donor barycentrics (exact); otherwise the
/// closest donor surface point to `sum_k b_k y_k` (`y_k` the corners' donor points).
/// The flag is `true` for the exact case.
fn map_point(
    tri: [u32; 3],
    b: [f64; 3],
    corr: &Correspondence,
    donor_points: &[DVec3],
    bvh: &Bvh,
) -> (u32, [f64; 3], bool) {
    let fs = tri.map(|k| corr.face[k as usize]);
    if fs[0] == fs[1] && fs[1] == fs[2] {
        let mut beta = [0.0; 3];
        for (k, &vi) in tri.iter().enumerate() {
            let bk = corr.bary[vi as usize];
            for c in 0..3 {
                beta[c] += b[k] * bk[c];
            }
        }
        return (fs[0], beta, true);
    }
    let p: DVec3 = tri
        .iter()
        .zip(b)
        .map(|(&vi, bk)| donor_points[vi as usize] * bk)
        .sum();
    let hit = bvh.closest_point(p);
    (hit.face, hit.bary, false)
}

fn check_corr(receiver: &Mesh, donor: &Mesh, corr: &Correspondence) -> Result<()> {
    if corr.len() != receiver.v.len() {
        return Err(ApplyError::Mismatch(format!(
            "the correspondence has {} entries but the receiving mesh has {} vertices (it must list one donor point per receiving vertex)",
            corr.len(),
            receiver.v.len()
        )));
    }
    corr.check_faces(donor.f.len(), "correspondence")
}

/// Bake the donor's appearance into the receiver's UV layout.
///
/// `corr` gives, per receiver vertex, a point on the donor surface. For each texel
/// covered by receiver UV face `i` with barycentrics `b` ([`rasterize_uv`]), the donor
/// point is found as in the module docs and the donor's texture is sampled bilinearly
/// through its per-corner UVs (or its vertex colours are interpolated). Finally the
/// islands are padded by `config.dilate` texels ([`dilate`]).
///
/// Errors: the receiver has no UVs, the donor has neither texture nor colours, the
/// correspondence does not fit the meshes, or the size is 0 / above 16384.
pub fn bake_texture(
    receiver: &Mesh,
    donor: &Mesh,
    corr: &Correspondence,
    config: &BakeConfig,
) -> Result<BakeResult> {
    if config.size == 0 || config.size > 16384 {
        return Err(ApplyError::Invalid(format!(
            "texture size must be in 1..=16384, got {}",
            config.size
        )));
    }
    let (Some(uv), Some(f_uv)) = (&receiver.uv, &receiver.f_uv) else {
        return Err(ApplyError::missing(
            Role::Receiver,
            "UV coordinates",
            "baking needs a UV layout to write into; without one, transfer per-vertex colours instead",
        ));
    };
    check_corr(receiver, donor, corr)?;
    let appearance = Appearance::of(donor, Role::Donor)?;
    let bvh = Bvh::new(&donor.v, &donor.f)?;
    let donor_points = corr.points(donor);
    let (w, h) = (config.size, config.size);
    let map = rasterize_uv(uv, f_uv, w, h);
    let texels: Vec<Option<([f32; 4], bool)>> = map
        .face
        .par_iter()
        .zip(map.bary.par_iter())
        .with_min_len(1024)
        .map(|(&fi, &b)| {
            if fi == u32::MAX {
                return None;
            }
            let (df, db, exact) = map_point(receiver.f[fi as usize], b, corr, &donor_points, &bvh);
            Some((appearance.sample(df, db), exact))
        })
        .collect();
    let mut image = RgbaImage::new(w, h);
    let mut coverage = vec![false; texels.len()];
    let (mut n_same_face, mut n_projected) = (0, 0);
    for (i, t) in texels.iter().enumerate() {
        if let Some((c, exact)) = t {
            let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
            image.put_pixel(
                x,
                y,
                image::Rgba(c.map(|v| v.round().clamp(0.0, 255.0) as u8)),
            );
            coverage[i] = true;
            if *exact {
                n_same_face += 1;
            } else {
                n_projected += 1;
            }
        }
    }
    dilate(&mut image, &coverage, config.dilate);
    Ok(BakeResult {
        image,
        coverage,
        n_same_face,
        n_projected,
    })
}

/// The receiver with `baked` as its texture (its own UVs).
pub fn with_texture(receiver: &Mesh, baked: RgbaImage) -> Mesh {
    Mesh {
        texture: Some(baked),
        ..receiver.clone()
    }
}

/// Per receiver vertex, the donor colour at its corresponding point, as linear RGB
/// (the [`Mesh::color`] convention). For receivers without UVs.
pub fn transfer_vertex_colors(
    receiver: &Mesh,
    donor: &Mesh,
    corr: &Correspondence,
) -> Result<Vec<Vec3>> {
    check_corr(receiver, donor, corr)?;
    let appearance = Appearance::of(donor, Role::Donor)?;
    Ok(corr
        .face
        .par_iter()
        .zip(corr.bary.par_iter())
        .map(|(&f, &b)| {
            let c = appearance.sample(f, b);
            Vec3::new(
                srgb_to_linear(c[0] / 255.0),
                srgb_to_linear(c[1] / 255.0),
                srgb_to_linear(c[2] / 255.0),
            )
        })
        .collect())
}

/// The registered mesh dressed in the source's appearance: it has the source's
/// topology, so the source's UVs, texture and vertex colours apply as they are.
///
/// Errors: different topology, or a source with neither texture nor colours.
pub fn with_source_appearance(registered: &Mesh, source: &Mesh) -> Result<Mesh> {
    check_same_topology(source, Role::Source, registered, Role::Registered)?;
    let has_texture = source.texture.is_some() && source.uv.is_some();
    if !has_texture && source.color.is_none() {
        return Err(ApplyError::missing(
            Role::Source,
            "texture and no vertex colours",
            "nothing to carry onto the registered mesh",
        ));
    }
    Ok(dress(registered, source, None))
}

/// `registered`'s geometry with `source`'s UVs, texture and vertex colours and the given
/// skin (unchecked: the callers check that the two share a topology).
pub(crate) fn dress(registered: &Mesh, source: &Mesh, skin: Option<Skin>) -> Mesh {
    Mesh {
        v: registered.v.clone(),
        f: registered.f.clone(),
        uv: source.uv.clone(),
        f_uv: source.f_uv.clone(),
        color: source.color.clone(),
        texture: source.texture.clone(),
        skin,
    }
}
