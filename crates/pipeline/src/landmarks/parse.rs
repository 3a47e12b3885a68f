//! The landmark file formats, one side (one mesh) at a time, and the files of pairs.
//!
//! | file | format |
//! |---|---|
//! | `*.json`, one mesh | Wrap's point JSON (`SavePoints`): unnamed `[[face, u, v], ...]` or named `{"name": [face, u, v], ...}`; or 3D points `{"points": [[x, y, z], ...]}` / `{"points": {"name": [x, y, z]}}` |
//! | `*.pp`, one mesh | MeshLab picked points: `<point x=".." y=".." z=".." name=".."/>` |
//! | `*.csv`, one mesh | 3D points: `x,y,z` or `name,x,y,z` lines (a header line is skipped) |
//! | `--landmarks *.json` | both sides: `{"source": SIDE, "target": SIDE}`, each SIDE one of the JSON forms above |
//! | `--landmarks` other | `source_vertex target_vertex` lines, 0-based (pyFM, `.vts` pairs); `#` starts a comment |
//!
//! Wrap's point on a triangle: `P = A·u + B·v + C·(1 − u − v)` where A, B, C are the
//! triangle's corners in the order the face lists them (Wrap's SavePoints documentation;
//! polygons are fan-triangulated from their first corner, as our OBJ reader does), so the
//! barycentrics on the face's corners are `[u, v, 1 − u − v]`. 3D points are projected onto
//! the mesh (closest surface point) and refused beyond [`MAX_PROJECTION_DISTANCE`].

use super::{MAX_LANDMARKS, SidePoint};
use glam::DVec3;
use serde::de::{Deserializer, MapAccess, SeqAccess, Visitor};
use stablescore_mesh::Mesh;
use stablescore_mesh::bvh::Bvh;
use std::path::Path;

/// A 3D point farther from the mesh than this share of the mesh's bounding-box diagonal is
/// refused (a point picked on another mesh, or in other units). Points picked on the
/// surface itself (MeshLab, Wrap's 3D points) lie within float rounding of it.
pub const MAX_PROJECTION_DISTANCE: f64 = 0.02;

/// Barycentrics may leave `[0, 1]` by this much (rounding in the writing tool).
const BARY_SLACK: f64 = 1e-6;

/// The format of one side's file, from its extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SideFormat {
    /// Wrap's point JSON, or 3D points in JSON.
    Json,
    /// MeshLab's picked points.
    MeshLab,
    /// 3D points as CSV.
    Csv,
}

impl SideFormat {
    pub fn of(path: &Path) -> anyhow::Result<Self> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        Ok(match ext.as_str() {
            "json" => Self::Json,
            "pp" => Self::MeshLab,
            "csv" => Self::Csv,
            _ => anyhow::bail!(
                "{}: unknown landmark format (use .json for Wrap points or JSON 3D points, .pp \
                 for MeshLab picked points, .csv for 3D points)",
                path.display()
            ),
        })
    }
}

/// A JSON value whose objects keep their keys in file order (pairing by order follows the
/// file, and serde_json's own map sorts its keys).
#[derive(Clone, Debug, PartialEq)]
pub(super) enum Json {
    Number(f64),
    Text(String),
    List(Vec<Json>),
    Map(Vec<(String, Json)>),
    /// `null`, `true`, `false`.
    Other,
}

impl<'de> serde::Deserialize<'de> for Json {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Json;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON value")
            }
            fn visit_f64<E>(self, x: f64) -> Result<Json, E> {
                Ok(Json::Number(x))
            }
            fn visit_i64<E>(self, x: i64) -> Result<Json, E> {
                Ok(Json::Number(x as f64))
            }
            fn visit_u64<E>(self, x: u64) -> Result<Json, E> {
                Ok(Json::Number(x as f64))
            }
            fn visit_str<E>(self, s: &str) -> Result<Json, E> {
                Ok(Json::Text(s.to_string()))
            }
            fn visit_bool<E>(self, _: bool) -> Result<Json, E> {
                Ok(Json::Other)
            }
            fn visit_unit<E>(self) -> Result<Json, E> {
                Ok(Json::Other)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<Json, A::Error> {
                let mut v = Vec::new();
                while let Some(x) = a.next_element()? {
                    v.push(x);
                }
                Ok(Json::List(v))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> Result<Json, A::Error> {
                let mut v = Vec::new();
                while let Some(kv) = a.next_entry()? {
                    v.push(kv);
                }
                Ok(Json::Map(v))
            }
        }
        d.deserialize_any(V)
    }
}

/// One side's points from the text of a file in `format`; `what` names the file in errors.
pub(super) fn parse_side(
    text: &str,
    what: &str,
    format: SideFormat,
    mesh: &Mesh,
) -> anyhow::Result<Vec<SidePoint>> {
    match format {
        SideFormat::Json => {
            let json: Json =
                serde_json::from_str(text).map_err(|e| anyhow::anyhow!("{what}: not JSON: {e}"))?;
            json_side(&json, what, mesh)
        }
        SideFormat::MeshLab => meshlab_side(text, what, mesh),
        SideFormat::Csv => csv_side(text, what, mesh),
    }
}

/// One side from a parsed JSON value (a Wrap file, or 3D points).
pub(super) fn json_side(json: &Json, what: &str, mesh: &Mesh) -> anyhow::Result<Vec<SidePoint>> {
    let items: Vec<(Option<&str>, &Json)> = match json {
        Json::List(v) => v.iter().map(|x| (None, x)).collect(),
        Json::Map(m) => match m.as_slice() {
            [(k, inner @ (Json::List(_) | Json::Map(_)))]
                if k == "points" && !is_numbers(inner) =>
            {
                return points_side(inner, what, mesh);
            }
            _ => m.iter().map(|(k, x)| (Some(k.as_str()), x)).collect(),
        },
        _ => anyhow::bail!(
            "{what}: expected Wrap points ([[face, u, v], ...] or {{\"name\": [face, u, v]}}) or \
             {{\"points\": ...}} of 3D points"
        ),
    };
    check_count(what, items.len())?;
    let faces = mesh.f.len();
    items
        .iter()
        .enumerate()
        .map(|(k, (name, x))| {
            let at = item_label(k, *name);
            let [face, u, v] = numbers3(x).ok_or_else(|| {
                anyhow::anyhow!("{what}: {at}: expected [face, u, v] (three numbers)")
            })?;
            let point = wrap_point(face, u, v, faces)
                .map_err(|why| anyhow::anyhow!("{what}: {at}: {why}"))?;
            Ok(SidePoint {
                name: name.map(str::to_string),
                point,
                at,
            })
        })
        .collect()
}

/// `point 3` or `point "hand_l"`, for errors.
fn item_label(k: usize, name: Option<&str>) -> String {
    match name {
        Some(n) => format!("point {n:?}"),
        None => format!("point {}", k + 1),
    }
}

fn is_numbers(x: &Json) -> bool {
    matches!(x, Json::List(v) if v.iter().all(|e| matches!(e, Json::Number(_))))
}

fn numbers3(x: &Json) -> Option<[f64; 3]> {
    match x {
        Json::List(v) => match v.as_slice() {
            [Json::Number(a), Json::Number(b), Json::Number(c)] => Some([*a, *b, *c]),
            _ => None,
        },
        _ => None,
    }
}

fn check_count(what: &str, n: usize) -> anyhow::Result<()> {
    anyhow::ensure!(n > 0, "{what}: no landmarks in the file");
    anyhow::ensure!(
        n <= MAX_LANDMARKS,
        "{what}: {n} landmarks, more than the {MAX_LANDMARKS} allowed"
    );
    Ok(())
}

/// Wrap's point on a triangle: face `face`, `P = A·u + B·v + C·(1 − u − v)` (module docs).
/// The error says why the numbers are refused.
pub fn wrap_point(face: f64, u: f64, v: f64, faces: usize) -> Result<(u32, [f64; 3]), String> {
    if !(face.is_finite() && u.is_finite() && v.is_finite()) {
        return Err("a number is not finite (NaN or infinite)".to_string());
    }
    if face < 0.0 || face.fract() != 0.0 {
        return Err(format!("face index {face} is not a whole number >= 0"));
    }
    if face >= faces as f64 {
        return Err(format!(
            "face index {face} is out of range (the mesh has {faces} faces)"
        ));
    }
    let in01 = |x: f64| (-BARY_SLACK..=1.0 + BARY_SLACK).contains(&x);
    if !in01(u) || !in01(v) {
        return Err(format!("barycentrics u = {u}, v = {v} are not in [0, 1]"));
    }
    if u + v > 1.0 + BARY_SLACK {
        return Err(format!(
            "u + v = {} > 1 (the point is outside its face)",
            u + v
        ));
    }
    let (u, v) = (u.clamp(0.0, 1.0), v.clamp(0.0, 1.0));
    let w = (1.0 - u - v).max(0.0);
    let s = u + v + w;
    Ok((face as u32, [u / s, v / s, w / s]))
}

/// 3D points in JSON (`{"points": [...]}` or `{"points": {"name": [...]}}`).
fn points_side(inner: &Json, what: &str, mesh: &Mesh) -> anyhow::Result<Vec<SidePoint>> {
    let items: Vec<(Option<&str>, &Json)> = match inner {
        Json::List(v) => v.iter().map(|x| (None, x)).collect(),
        Json::Map(m) => m.iter().map(|(k, x)| (Some(k.as_str()), x)).collect(),
        _ => anyhow::bail!("{what}: \"points\" must be a list or an object of [x, y, z]"),
    };
    check_count(what, items.len())?;
    let raw = items
        .iter()
        .enumerate()
        .map(|(k, (name, x))| {
            let at = item_label(k, *name);
            let p = numbers3(x).ok_or_else(|| {
                anyhow::anyhow!("{what}: {at}: expected [x, y, z] (three numbers)")
            })?;
            Ok((name.map(str::to_string), DVec3::from_array(p), at))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    project_points(raw, what, mesh)
}

/// Projects named 3D points onto `mesh` (closest surface point), refusing non-finite points
/// and points beyond [`MAX_PROJECTION_DISTANCE`] of the bounding-box diagonal.
fn project_points(
    raw: Vec<(Option<String>, DVec3, String)>,
    what: &str,
    mesh: &Mesh,
) -> anyhow::Result<Vec<SidePoint>> {
    let bvh = Bvh::new(&mesh.v, &mesh.f).map_err(|e| anyhow::anyhow!("{what}: the mesh: {e}"))?;
    let (lo, hi) = mesh.bounding_box();
    let tolerance = MAX_PROJECTION_DISTANCE * lo.distance(hi);
    raw.into_iter()
        .map(|(name, p, at)| {
            anyhow::ensure!(
                p.is_finite(),
                "{what}: {at}: a coordinate is not finite (NaN or infinite)"
            );
            let hit = bvh.closest_point(p);
            anyhow::ensure!(
                hit.distance <= tolerance,
                "{what}: {at}: the point ({:.4}, {:.4}, {:.4}) is {:.4} from the mesh, more than \
                 {:.4} ({}% of its bounding-box diagonal): picked on another mesh, or in other \
                 units?",
                p.x,
                p.y,
                p.z,
                hit.distance,
                tolerance,
                MAX_PROJECTION_DISTANCE * 100.0
            );
            Ok(SidePoint {
                name,
                point: (hit.face, hit.bary),
                at,
            })
        })
        .collect()
}

/// MeshLab's picked points: every `<point .../>` element with `x`, `y`, `z` and an optional
/// `name` (points with `active="0"` are skipped, as MeshLab does).
fn meshlab_side(text: &str, what: &str, mesh: &Mesh) -> anyhow::Result<Vec<SidePoint>> {
    let mut raw = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let mut rest = line;
        while let Some(start) = rest.find("<point") {
            let after = &rest[start + "<point".len()..];
            // `<pointset>` and the like are other elements.
            if !after.starts_with(|c: char| c.is_whitespace() || c == '/' || c == '>') {
                rest = after;
                continue;
            }
            let end = after.find('>').ok_or_else(|| {
                anyhow::anyhow!(
                    "{what}: line {}: a <point> element is not closed on its line",
                    line_no + 1
                )
            })?;
            let attrs = parse_attributes(&after[..end])
                .map_err(|why| anyhow::anyhow!("{what}: line {}: {why}", line_no + 1))?;
            rest = &after[end..];
            let get = |k: &str| attrs.iter().find(|(a, _)| a == k).map(|(_, v)| v.as_str());
            if get("active") == Some("0") {
                continue;
            }
            let name = get("name").map(str::to_string);
            let at = match &name {
                Some(n) => format!("line {} (point {n:?})", line_no + 1),
                None => format!("line {}", line_no + 1),
            };
            let coord = |k: &str| -> anyhow::Result<f64> {
                let s = get(k)
                    .ok_or_else(|| anyhow::anyhow!("{what}: {at}: the point has no {k}=\"...\""))?;
                s.trim()
                    .parse::<f64>()
                    .map_err(|_| anyhow::anyhow!("{what}: {at}: {k}=\"{s}\" is not a number"))
            };
            let p = DVec3::new(coord("x")?, coord("y")?, coord("z")?);
            raw.push((name, p, at));
            check_count_bound(what, raw.len())?;
        }
    }
    check_count(what, raw.len())?;
    project_points(raw, what, mesh)
}

/// Errs as soon as a file holds more than [`MAX_LANDMARKS`] points (before parsing all).
fn check_count_bound(what: &str, n: usize) -> anyhow::Result<()> {
    anyhow::ensure!(
        n <= MAX_LANDMARKS,
        "{what}: more than the {MAX_LANDMARKS} landmarks allowed"
    );
    Ok(())
}

/// `key="value"` pairs of an XML start tag's inside (single or double quotes; the five
/// predefined entities decoded).
fn parse_attributes(s: &str) -> Result<Vec<(String, String)>, String> {
    let mut out = Vec::new();
    let mut rest = s.trim_end_matches('/').trim();
    while !rest.is_empty() {
        let eq = rest
            .find('=')
            .ok_or_else(|| format!("attribute {rest:?} has no value"))?;
        let key = rest[..eq].trim().to_string();
        let after = rest[eq + 1..].trim_start();
        let quote = after
            .chars()
            .next()
            .filter(|c| *c == '"' || *c == '\'')
            .ok_or_else(|| format!("attribute {key} is not quoted"))?;
        let close = after[1..]
            .find(quote)
            .ok_or_else(|| format!("attribute {key}'s value is not closed"))?;
        let value = after[1..1 + close]
            .replace("&quot;", "\"")
            .replace("&apos;", "'")
            .replace("&lt;", "<")
            .replace("&gt;", ">")
            .replace("&amp;", "&");
        out.push((key, value));
        rest = after[close + 2..].trim_start();
    }
    Ok(out)
}

/// CSV 3D points: `x,y,z` or `name,x,y,z` (a first line that is not numbers is a header);
/// blank lines and `#` comments are skipped.
fn csv_side(text: &str, what: &str, mesh: &Mesh) -> anyhow::Result<Vec<SidePoint>> {
    let mut raw = Vec::new();
    let mut first = true;
    for (line_no, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split([',', ';', '\t']).map(str::trim).collect();
        let nums: Vec<Option<f64>> = cells.iter().map(|c| c.parse::<f64>().ok()).collect();
        let header = first && nums.iter().all(Option::is_none);
        first = false;
        if header {
            continue;
        }
        let at = format!("line {}", line_no + 1);
        let (name, xyz) = match (cells.len(), nums.as_slice()) {
            (3, [Some(x), Some(y), Some(z)]) => (None, [*x, *y, *z]),
            (4, [_, Some(x), Some(y), Some(z)]) => (Some(cells[0].to_string()), [*x, *y, *z]),
            _ => {
                anyhow::bail!("{what}: {at}: expected x,y,z or name,x,y,z (numbers), got {line:?}")
            }
        };
        let at = match &name {
            Some(n) => format!("{at} (point {n:?})"),
            None => at,
        };
        raw.push((name, DVec3::from_array(xyz), at));
        check_count_bound(what, raw.len())?;
    }
    check_count(what, raw.len())?;
    project_points(raw, what, mesh)
}

/// `source_vertex target_vertex` lines (0-based; `#` comments, blank lines skipped), each
/// vertex taken as the surface point at that vertex.
pub(super) fn vertex_pairs(
    text: &str,
    what: &str,
    source: &Mesh,
    target: &Mesh,
) -> anyhow::Result<Vec<(SidePoint, SidePoint)>> {
    let (sf, tf) = (vertex_faces(source), vertex_faces(target));
    let mut out = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let at = format!("line {}", line_no + 1);
        let cells: Vec<&str> = line
            .split([' ', '\t', ','])
            .filter(|c| !c.is_empty())
            .collect();
        let [s, t] = cells.as_slice() else {
            anyhow::bail!("{what}: {at}: expected `source_vertex target_vertex`, got {line:?}");
        };
        let side = |cell: &str,
                    faces: &[Option<(u32, usize)>],
                    mesh: &str|
         -> anyhow::Result<SidePoint> {
            let i: usize = cell.parse().map_err(|_| {
                anyhow::anyhow!("{what}: {at}: {mesh} vertex {cell:?} is not a whole number >= 0")
            })?;
            let (face, corner) = faces
                .get(i)
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{what}: {at}: {mesh} vertex {i} is out of range (the {mesh} has {} vertices)",
                        faces.len()
                    )
                })?
                .ok_or_else(|| anyhow::anyhow!("{what}: {at}: {mesh} vertex {i} is used by no face"))?;
            let mut bary = [0.0; 3];
            bary[corner] = 1.0;
            Ok(SidePoint {
                name: None,
                point: (face, bary),
                at: at.clone(),
            })
        };
        out.push((side(s, &sf, "source")?, side(t, &tf, "target")?));
        check_count_bound(what, out.len())?;
    }
    check_count(what, out.len())?;
    Ok(out)
}

/// Per vertex, a face that uses it and the corner it is there.
fn vertex_faces(mesh: &Mesh) -> Vec<Option<(u32, usize)>> {
    stablescore_register::correspond::vertex_corners(&mesh.f, mesh.v.len())
}
