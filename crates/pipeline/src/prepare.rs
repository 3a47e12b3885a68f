//! The source's decimations for the coarse-to-fine schedule, made once (e.g. for a batch of
//! targets) and reused while the source and the settings are the same.

use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{CleanOptions, clean};
use stablescore_mesh::decimate::{DecimateOptions, decimate};
use std::time::Instant;

/// What the coarse-to-fine schedule derives from the source alone (cleaning and the
/// decimations; QEM on a 428k-face source takes ~2.4 s), made once and shared by every
/// registration of that source ([`crate::RunContext::prepared`]).
#[derive(Debug)]
pub struct SourcePreparation {
    /// The fine stage's mesh when the source is above `fine_max_faces` (else the source).
    pub fine: Option<Mesh>,
    /// The proxy of the coarse stage.
    pub proxy: Mesh,
    pub decimate_s: f64,
    /// What it was made from: a hash of the source's vertices and faces, and the settings.
    source_hash: u64,
    settings: (usize, usize),
}

impl SourcePreparation {
    /// Cleans `source` and decimates it as [`MultiresConfig`] asks.
    pub fn new(
        source: &Mesh,
        mr: &stablescore_register::config::MultiresConfig,
    ) -> anyhow::Result<Self> {
        let t = Instant::now();
        let cleaned = clean(source, &CleanOptions::default());
        // The fine stage's mesh: the source itself, or for a large one its decimation to
        // `fine_max_faces` (the proxy is then decimated from that, which is cheaper).
        let large = mr.fine_max_faces > 0 && cleaned.mesh.f.len() * 2 > mr.fine_max_faces * 3;
        let decimated = |m: &Mesh, faces: usize| -> anyhow::Result<Mesh> {
            let d = decimate(
                &m.v,
                &m.f,
                &DecimateOptions {
                    target_faces: faces,
                    ..Default::default()
                },
            )?;
            Ok(Mesh::new(d.vertices(&m.v), d.faces))
        };
        let fine = if large {
            Some(decimated(&cleaned.mesh, mr.fine_max_faces)?)
        } else {
            None
        };
        let proxy = decimated(fine.as_ref().unwrap_or(&cleaned.mesh), mr.proxy_faces)?;
        Ok(Self {
            fine,
            proxy,
            decimate_s: t.elapsed().as_secs_f64(),
            source_hash: mesh_hash(source),
            settings: (mr.proxy_faces, mr.fine_max_faces),
        })
    }

    /// Whether it was made from `source` (same vertices and faces) with these settings.
    pub fn fits(&self, source: &Mesh, mr: &stablescore_register::config::MultiresConfig) -> bool {
        self.settings == (mr.proxy_faces, mr.fine_max_faces)
            && self.source_hash == mesh_hash(source)
    }
}

/// FNV-1a over the vertex coordinates' bits and the face indices.
fn mesh_hash(m: &Mesh) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        h ^= x;
        h = h.wrapping_mul(0x0100_0000_01b3);
    };
    eat(m.v.len() as u64);
    for p in &m.v {
        for c in p.to_array() {
            eat(c.to_bits());
        }
    }
    eat(m.f.len() as u64);
    for &i in m.f.iter().flatten() {
        eat(u64::from(i));
    }
    h
}
