//! Normalisation frames: the similarity that takes a mesh to its unit frame.
//! (The 3x3 closest rotation lives in [`stablescore_mesh::linalg`]; re-exported here.)

use glam::DVec3;
use serde::Serialize;
use stablescore_mesh::Mesh;

/// `p -> (p - center) / scale`: maps a mesh to its unit frame (area-weighted centroid at
/// the origin, total area 1). Registration runs with both meshes in their unit frames,
/// which is the rough initial alignment (centroid and scale only).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Similarity {
    pub center: [f64; 3],
    pub scale: f64,
}

impl Similarity {
    /// Unit frame of the surface `(v, f)`: `center = sum_f |t_f| c_f / A`, `scale = sqrt(A)`.
    /// Falls back to the vertex mean and scale 1 for a zero-area input.
    pub fn unit_frame(v: &[DVec3], f: &[[u32; 3]]) -> Self {
        let mut area = 0.0;
        let mut c = DVec3::ZERO;
        for t in f {
            let [a, b, d] = t.map(|i| v[i as usize]);
            let w = 0.5 * (b - a).cross(d - a).length();
            area += w;
            c += w * (a + b + d) / 3.0;
        }
        if area > 0.0 && area.is_finite() {
            Self {
                center: (c / area).to_array(),
                scale: area.sqrt(),
            }
        } else {
            let mean = v.iter().copied().sum::<DVec3>() / v.len().max(1) as f64;
            Self {
                center: mean.to_array(),
                scale: 1.0,
            }
        }
    }

    pub fn center(&self) -> DVec3 {
        DVec3::from_array(self.center)
    }

    /// World -> unit frame.
    pub fn to_unit(&self, p: DVec3) -> DVec3 {
        (p - self.center()) / self.scale
    }

    /// Unit frame -> world.
    pub fn from_unit(&self, p: DVec3) -> DVec3 {
        p * self.scale + self.center()
    }

    /// `m` with every vertex taken to the unit frame ([`to_unit`](Self::to_unit)); faces,
    /// UVs, colours and textures unchanged.
    pub fn map_mesh(&self, m: &Mesh) -> Mesh {
        Mesh {
            v: m.v.iter().map(|&p| self.to_unit(p)).collect(),
            ..m.clone()
        }
    }

    /// `m` with every vertex taken back from the unit frame ([`from_unit`](Self::from_unit)).
    pub fn unmap_mesh(&self, m: &Mesh) -> Mesh {
        Mesh {
            v: m.v.iter().map(|&p| self.from_unit(p)).collect(),
            ..m.clone()
        }
    }
}

pub use stablescore_mesh::linalg::closest_rotation;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_frame_of_scaled_sphere_and_map_mesh() {
        let (v, f) = crate::shapes::icosphere(3);
        let v2: Vec<DVec3> = v
            .iter()
            .map(|p| *p * 3.0 + DVec3::new(1.0, 2.0, 3.0))
            .collect();
        let a = Similarity::unit_frame(&v, &f);
        let b = Similarity::unit_frame(&v2, &f);
        assert!((b.scale / a.scale - 3.0).abs() < 1e-12);
        assert!((b.center() - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-9);
        let p = DVec3::new(0.3, -0.2, 5.0);
        assert!((b.from_unit(b.to_unit(p)) - p).length() < 1e-12);
        let m = Mesh::new(v2.clone(), f.clone());
        let unit = b.map_mesh(&m);
        assert!((unit.v[7] - b.to_unit(v2[7])).length() < 1e-15);
        let back = b.unmap_mesh(&unit);
        assert!((back.v[7] - v2[7]).length() < 1e-12);
        assert_eq!(back.f, m.f);
    }
}
