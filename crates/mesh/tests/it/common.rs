//! Helpers shared by the integration tests of this package.

use stablescore_mesh::decimate::{DecimateOptions, Decimation, decimate};

/// Deterministic jitter in [-1, 1) (a 64-bit LCG).
pub fn lcg(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// A GLB container around `json` (padded with spaces to 4 bytes) and a BIN chunk `bin`.
pub fn glb(json: impl Into<Vec<u8>>, bin: &[u8]) -> Vec<u8> {
    let mut json = json.into();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(bin);
    out
}

/// [`decimate`] to `target_faces` with the other options at their defaults; must succeed.
pub fn decimate_to(v: &[glam::DVec3], f: &[[u32; 3]], target_faces: usize) -> Decimation {
    decimate(
        v,
        f,
        &DecimateOptions {
            target_faces,
            ..Default::default()
        },
    )
    .unwrap()
}
