//! Matching a mesh file to the topology a registration was computed on.
//!
//! `stablescore register` may weld the source before registering (glTF files split
//! vertices at UV seams), so `registered.obj` and the correspondence files can have
//! fewer vertices than the source file. These helpers reproduce that welding.

use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{CleanOptions, clean};

use crate::error::{ApplyError, Result, Role};

/// `true` when `a` and `b` have the same number of vertices and identical faces.
pub fn same_topology(a: &Mesh, b: &Mesh) -> bool {
    a.v.len() == b.v.len() && a.f == b.f
}

/// Check that two meshes share vertex count and faces (needed to blend or compare
/// them vertex by vertex).
pub fn check_same_topology(a: &Mesh, a_role: Role, b: &Mesh, b_role: Role) -> Result<()> {
    if a.v.len() != b.v.len() {
        return Err(ApplyError::Mismatch(format!(
            "the {a_role} has {} vertices but the {b_role} has {} (both must have the source's topology)",
            a.v.len(),
            b.v.len()
        )));
    }
    if a.f.len() != b.f.len() {
        return Err(ApplyError::Mismatch(format!(
            "the {a_role} has {} faces but the {b_role} has {}",
            a.f.len(),
            b.f.len()
        )));
    }
    if let Some(i) = a.f.iter().zip(&b.f).position(|(x, y)| x != y) {
        return Err(ApplyError::Mismatch(format!(
            "face {i} differs: {:?} in the {a_role}, {:?} in the {b_role} (same vertex count but different connectivity)",
            a.f[i], b.f[i]
        )));
    }
    Ok(())
}

/// `source` itself when it already has `reference`'s topology, else `source` welded
/// with the default [`CleanOptions`] (what registration does) if that matches.
pub fn conform_to_topology(source: &Mesh, reference: &Mesh, reference_role: Role) -> Result<Mesh> {
    if same_topology(source, reference) {
        return Ok(source.clone());
    }
    let welded = clean(source, &CleanOptions::default()).mesh;
    if same_topology(&welded, reference) {
        return Ok(welded);
    }
    Err(ApplyError::Mismatch(format!(
        "the source mesh ({} vertices, {} faces; {} / {} after welding) does not have the topology of the {reference_role} ({} vertices, {} faces): was it registered from this source file?",
        source.v.len(),
        source.f.len(),
        welded.v.len(),
        welded.f.len(),
        reference.v.len(),
        reference.f.len()
    )))
}

/// `mesh` itself when it has `n` vertices, else `mesh` welded with the default
/// [`CleanOptions`] if that gives `n` vertices. `what` names the counterpart file.
pub fn conform_to_count(mesh: &Mesh, role: Role, n: usize, what: &str) -> Result<Mesh> {
    if mesh.v.len() == n {
        return Ok(mesh.clone());
    }
    let welded = clean(mesh, &CleanOptions::default()).mesh;
    if welded.v.len() == n {
        return Ok(welded);
    }
    Err(ApplyError::Mismatch(format!(
        "{what} has {n} entries, but the {role} has {} vertices ({} after welding): the file was written for another mesh",
        mesh.v.len(),
        welded.v.len()
    )))
}
