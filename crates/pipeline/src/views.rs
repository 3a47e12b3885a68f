//! What the 2D model sees: both meshes rendered under one camera rig, as normal maps or
//! colour renders (shared by the orientation search and the registration stages).

use glam::DVec3;
use stablescore_infer::{ImageKind, ViewImage};
use stablescore_mesh::Mesh;
use stablescore_render::{self as render, BACKGROUND, Camera, Raster, RigConfig, ViewRig};

/// Whether `m` carries an appearance the RGB renders can show: a UV texture (with UVs for
/// every face) or one colour per vertex.
pub fn has_appearance(m: &Mesh) -> bool {
    m.has_texture_layout() || m.has_vertex_colors()
}

/// Lambert-shaded colour renders of `m` (texture or vertex colours) under every camera, in
/// `[0, 1]` (the model's "RGB" input).
pub fn render_rgb_views(m: &Mesh, cameras: &[Camera]) -> Vec<ViewImage> {
    let light = render::Light::default();
    cameras
        .iter()
        .map(|cam| {
            let raster = render::rasterize(&m.v, &m.f, cam);
            let pixels = render::rgb(&raster, m, cam, &light)
                .into_iter()
                .map(|c| c.map(|x| x.clamp(0.0, 1.0)))
                .collect();
            ViewImage {
                width: raster.width as usize,
                height: raster.height as usize,
                pixels,
                mask: raster.face.iter().map(|&x| x != BACKGROUND).collect(),
            }
        })
        .collect()
}

/// What the 2D model sees: normal maps, or colour renders of these unit-frame meshes (same
/// geometry as the rasterized ones, with their textures or colours).
#[derive(Clone, Copy)]
pub(crate) enum Input<'a> {
    Normal,
    Rgb(&'a Mesh, &'a Mesh),
}

/// Checks both meshes can be shown to a model of kind `kind`.
pub(crate) fn check_input(kind: ImageKind, source: &Mesh, target: &Mesh) -> anyhow::Result<()> {
    if kind == ImageKind::Rgb {
        for (m, what) in [(source, "source"), (target, "target")] {
            anyhow::ensure!(
                has_appearance(m),
                "the 2D model takes RGB renders, but the {what} mesh has neither a UV texture \
                 nor vertex colours (use a model trained on normal maps, or give the {what} \
                 an appearance)"
            );
        }
    }
    Ok(())
}

/// The shared camera rig of `src` and `tgt` (unit frames) at `size` pixels, and both meshes'
/// rasterizations and model inputs under it.
#[allow(clippy::type_complexity)]
pub(crate) fn render_pair(
    src: &Mesh,
    tgt: &Mesh,
    views: &[(f64, f64)],
    size: u32,
    input: Input,
) -> anyhow::Result<(
    Vec<Camera>,
    Vec<(Raster, ViewImage)>,
    Vec<(Raster, ViewImage)>,
)> {
    let rig_cfg = RigConfig {
        width: size,
        height: size,
        ..Default::default()
    };
    let rig = ViewRig::for_meshes(&[src, tgt], views, &rig_cfg)?;
    let cameras = rig.cameras.clone();
    let (mut s, mut t) = rayon::join(
        || render_views(&src.v, &src.f, &cameras),
        || render_views(&tgt.v, &tgt.f, &cameras),
    );
    if let Input::Rgb(sa, ta) = input {
        let (si, ti) = rayon::join(
            || render_rgb_views(sa, &cameras),
            || render_rgb_views(ta, &cameras),
        );
        for (x, img) in s.iter_mut().zip(si) {
            x.1 = img;
        }
        for (x, img) in t.iter_mut().zip(ti) {
            x.1 = img;
        }
    }
    Ok((cameras, s, t))
}

/// Renders `v`/`f` as two-sided camera-space normal maps (the model's "Normal" input) under
/// every camera, with the rasterization kept for the flow loss.
pub fn render_views(v: &[DVec3], f: &[[u32; 3]], cameras: &[Camera]) -> Vec<(Raster, ViewImage)> {
    cameras
        .iter()
        .map(|cam| {
            let raster = render::rasterize(v, f, cam);
            let mut normal = render::normal_map(&raster, v, f, cam, true);
            render::face_camera(&mut normal, &raster);
            let mask = raster.face.iter().map(|&x| x != BACKGROUND).collect();
            let view = ViewImage {
                width: raster.width as usize,
                height: raster.height as usize,
                pixels: normal,
                mask,
            };
            (raster, view)
        })
        .collect()
}
