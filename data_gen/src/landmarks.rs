//! Named landmarks of the template, for `stablescore landmarks suggest`: the tips of the
//! head, the hands and the feet (found from the rig's body regions on the rest pose), then
//! geodesic farthest points from those.

use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::EdgeGraph;

use crate::rig::BodyPart;

/// The named tips and the body region each is the tip of: the vertex of the region
/// farthest from the body's centroid (the head's: its highest vertex).
const TIPS: [(&str, BodyPart); 5] = [
    ("head", BodyPart::Head),
    ("hand_left", BodyPart::LeftHand),
    ("hand_right", BodyPart::RightHand),
    ("foot_left", BodyPart::LeftFoot),
    ("foot_right", BodyPart::RightFoot),
];

/// `(name, vertex)` of the template's landmarks on `rest` (the template in its rest pose,
/// +Y up) with `parts` (per vertex its body region, [`crate::TemplateModel::body_parts`]):
/// the five tips, then `extra` geodesic farthest points from them, named `point_6`, ...
/// A region with no vertex is left out.
pub fn template_landmarks(
    rest: &Mesh,
    parts: &[BodyPart],
    extra: usize,
) -> anyhow::Result<Vec<(String, u32)>> {
    anyhow::ensure!(
        parts.len() == rest.v.len(),
        "{} body regions for {} vertices",
        parts.len(),
        rest.v.len()
    );
    let centroid = rest.v.iter().sum::<glam::DVec3>() / rest.v.len().max(1) as f64;
    let mut out: Vec<(String, u32)> = Vec::new();
    for (name, part) in TIPS {
        let score = |i: usize| {
            if part == BodyPart::Head {
                rest.v[i].y
            } else {
                rest.v[i].distance(centroid)
            }
        };
        let best = (0..rest.v.len())
            .filter(|&i| parts[i] == part)
            .max_by(|&a, &b| score(a).total_cmp(&score(b)));
        if let Some(i) = best {
            out.push((name.to_string(), i as u32));
        }
    }
    if extra > 0 && !out.is_empty() {
        let graph = EdgeGraph::new(&rest.v, &rest.f)?;
        for k in 0..extra {
            let seeds: Vec<usize> = out.iter().map(|(_, i)| *i as usize).collect();
            let (dist, _) = graph.dijkstra_multi(&seeds);
            let far = (0..dist.len())
                .filter(|i| dist[*i].is_finite())
                .max_by(|&a, &b| dist[a].total_cmp(&dist[b]));
            match far {
                Some(i) if dist[i] > 0.0 => {
                    out.push((format!("point_{}", TIPS.len() + k + 1), i as u32))
                }
                _ => break,
            }
        }
    }
    Ok(out)
}
