//! Multi-resolution registration: the deformation found on a coarse proxy of the source,
//! carried to the full source as a starting [`JacobianField`].
//!
//! Both registrations map their own unit frame of the source to the target's unit frame.
//! With `x_u = (x - c) / s` the Jacobian of a map in unit coordinates is `J = dphi/dx * s`,
//! so a proxy Jacobian (frame scale `s_p`) read in the full source's frame (scale `s_f`) is
//!
//! ```text
//! J_full[f] = J_proxy[pi(f)] * s_f / s_p,     pi(f) = proxy face closest to the centroid of f
//! ```
//!
//! (both meshes in world coordinates for the closest-face query). The Poisson solve of
//! `J_full` fixes each component's mean at the source's; its translation is then the mean
//! offset, over the component's vertices, between the deformed proxy surface at each
//! vertex's closest proxy point (barycentric, so the embedding follows the proxy) and the
//! solved position.

use glam::DVec3;
use stablescore_mesh::bvh::Bvh;

use crate::error::{RegisterError, Result};
use crate::frame::Similarity;
use crate::register::{JacobianField, Registrar, RegistrationResult};

/// What a proxy registration leaves for the full one.
#[derive(Clone, Debug)]
pub struct ProxyDeformation {
    /// The proxy source as registered (cleaned, its unit frame) and that frame.
    pub vertices: Vec<DVec3>,
    pub faces: Vec<[u32; 3]>,
    pub frame: Similarity,
    /// Its final Jacobians and translations.
    pub field: JacobianField,
    /// Its deformed vertices `phi` in the target's unit frame.
    pub deformed: Vec<DVec3>,
}

impl ProxyDeformation {
    /// What the registration `result` of the mesh `proxy` (as passed to the registrar, its
    /// input frame) leaves for a registration of a finer mesh of the same surface.
    pub fn of(proxy: &stablescore_mesh::Mesh, result: &RegistrationResult) -> Result<Self> {
        let field = result.field.clone().ok_or_else(|| RegisterError::BadMesh {
            what: "proxy deformation".into(),
            msg: "the proxy registration returned no Jacobians (a Jacobian deformation is needed)"
                .into(),
        })?;
        let (frame, tf) = (result.source_frame, result.target_frame);
        // The field has one Jacobian per face the registrar kept after cleaning (not per
        // face of `proxy`: a duplicate or degenerate face is dropped there).
        let faces: Vec<[u32; 3]> = result
            .kept_faces
            .iter()
            .map(|&f| proxy.f.get(f as usize).copied())
            .collect::<Option<_>>()
            .ok_or_else(|| RegisterError::BadMesh {
                what: "proxy deformation".into(),
                msg: "the registration's kept faces do not index the proxy".into(),
            })?;
        Ok(Self {
            vertices: proxy.v.iter().map(|&p| frame.to_unit(p)).collect(),
            faces,
            frame,
            field,
            deformed: result.vertices.iter().map(|&p| tf.to_unit(p)).collect(),
        })
    }
}

/// The starting field of `full` (a registration of the full-resolution source onto the same
/// target) carried over from `proxy`.
pub fn carry_over(proxy: &ProxyDeformation, full: &Registrar) -> Result<JacobianField> {
    let bad = |msg: String| RegisterError::BadMesh {
        what: "proxy deformation".into(),
        msg,
    };
    if proxy.field.jacobians.len() != 9 * proxy.faces.len()
        || proxy.deformed.len() != proxy.vertices.len()
    {
        return Err(bad(format!(
            "{} Jacobian entries for {} faces, {} deformed positions for {} vertices",
            proxy.field.jacobians.len(),
            proxy.faces.len(),
            proxy.deformed.len(),
            proxy.vertices.len()
        )));
    }
    let world = |fr: &Similarity, v: &[DVec3]| -> Vec<DVec3> {
        v.iter().map(|&p| fr.from_unit(p)).collect()
    };
    let proxy_world = world(&proxy.frame, &proxy.vertices);
    let bvh = Bvh::new(&proxy_world, &proxy.faces).map_err(|e| bad(e.kind.to_string()))?;
    let full_frame = full.source_frame();
    let full_world = world(&full_frame, full.source_vertices());
    let faces = full.source_faces();

    let ratio = full_frame.scale / proxy.frame.scale;
    let mut jacobians = Vec::with_capacity(9 * faces.len());
    for t in faces {
        let c = t.iter().map(|&i| full_world[i as usize]).sum::<DVec3>() / 3.0;
        let pf = bvh.closest_point(c).face as usize;
        jacobians.extend(
            proxy.field.jacobians[9 * pf..9 * pf + 9]
                .iter()
                .map(|x| x * ratio),
        );
    }

    let solver = full.solver();
    let solved = solver.solve_jacobians(&jacobians);
    let mut offset = vec![DVec3::ZERO; solver.n_components()];
    let mut count = vec![0usize; solver.n_components()];
    for (i, p) in full_world.iter().enumerate() {
        let hit = bvh.closest_point(*p);
        let t = proxy.faces[hit.face as usize];
        let goal: DVec3 = (0..3)
            .map(|k| proxy.deformed[t[k] as usize] * hit.bary[k])
            .sum();
        let c = solver.components()[i] as usize;
        offset[c] += goal - DVec3::new(solved[3 * i], solved[3 * i + 1], solved[3 * i + 2]);
        count[c] += 1;
    }
    let translations = offset
        .iter()
        .zip(&count)
        .map(|(o, &n)| if n == 0 { DVec3::ZERO } else { *o / n as f64 })
        .collect();
    Ok(JacobianField {
        jacobians,
        translations,
    })
}
