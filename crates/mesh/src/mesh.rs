//! The mesh type shared by the whole pipeline.

use glam::{DMat4, DVec3, Vec2, Vec3};

/// Skinning data carried from glTF (or the template rig) so that rigs can be transferred.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Skin {
    /// Joint names, in joint-index order.
    pub joint_names: Vec<String>,
    /// Parent joint index per joint (`None` for roots).
    pub parents: Vec<Option<usize>>,
    /// Inverse bind matrix per joint (mesh space -> joint space at bind time).
    pub inverse_bind: Vec<DMat4>,
    /// Up to four joint indices per vertex.
    pub joints: Vec<[u16; 4]>,
    /// Matching weights per vertex (sum to 1 where the vertex is skinned).
    pub weights: Vec<[f32; 4]>,
}

/// A triangle mesh, libigl style: `v` holds the vertex positions (V, n x 3) and `f`
/// the triangles (F, m x 3, counter-clockwise seen from outside).
///
/// Texture coordinates are stored per corner, like libigl's `TC`/`FTC`: `uv` is the
/// list of UV points and `f_uv[i][k]` the UV index of corner `k` of face `i`. This
/// keeps UV seams intact when positions are welded. Vertex colours and skin data
/// are per vertex (indexed like `v`).
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub v: Vec<DVec3>,
    pub f: Vec<[u32; 3]>,
    pub uv: Option<Vec<Vec2>>,
    pub f_uv: Option<Vec<[u32; 3]>>,
    /// Linear RGB in 0..1, one per vertex.
    pub color: Option<Vec<Vec3>>,
    /// Base-colour texture (sampled with `uv`).
    pub texture: Option<image::RgbaImage>,
    pub skin: Option<Skin>,
}

impl Mesh {
    /// A mesh with positions and faces only.
    pub fn new(v: Vec<DVec3>, f: Vec<[u32; 3]>) -> Self {
        Self {
            v,
            f,
            ..Default::default()
        }
    }

    pub fn n_vertices(&self) -> usize {
        self.v.len()
    }

    pub fn n_faces(&self) -> usize {
        self.f.len()
    }

    /// Axis-aligned bounding box `(min, max)`; `(0, 0)` for an empty mesh.
    pub fn bounding_box(&self) -> (DVec3, DVec3) {
        if self.v.is_empty() {
            return (DVec3::ZERO, DVec3::ZERO);
        }
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for p in &self.v {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        (lo, hi)
    }

    /// Corner positions of face `i`.
    #[inline]
    pub fn tri(&self, i: usize) -> [DVec3; 3] {
        let [a, b, c] = self.f[i];
        [self.v[a as usize], self.v[b as usize], self.v[c as usize]]
    }

    /// Whether a UV texture can be sampled on every face: a texture, and per-corner UV
    /// indices for every face that point into `uv`.
    pub fn has_texture_layout(&self) -> bool {
        matches!((&self.texture, &self.uv, &self.f_uv), (Some(_), Some(uv), Some(f_uv))
            if f_uv.len() == self.f.len()
                && f_uv.iter().flatten().all(|&i| (i as usize) < uv.len()))
    }

    /// Whether there is one colour per vertex.
    pub fn has_vertex_colors(&self) -> bool {
        self.color.as_ref().is_some_and(|c| c.len() == self.v.len())
    }

    /// Total surface area `sum_f |f|`.
    pub fn area(&self) -> f64 {
        crate::ops::face_areas(&self.v, &self.f).iter().sum()
    }
}
