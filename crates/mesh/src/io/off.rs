//! Object File Format (OFF) reader: `[ST][C][N]OFF` headers, `#` comments, polygon
//! faces (triangulated), per-vertex colours (`COFF`, 0..1 floats or 0..255 integers)
//! and texture coordinates (`STOFF`, stored per vertex). Face colours are ignored.

use glam::{DVec3, Vec2, Vec3};

use super::{parse_error, triangulate_polygon, validated};
use crate::error::{MeshError, MeshErrorKind, Result};
use crate::mesh::Mesh;

/// Which optional vertex columns the header announces.
#[derive(Default)]
struct Layout {
    tex: bool,
    color: bool,
    normal: bool,
}

fn parse_header_keyword(word: &str) -> Option<Layout> {
    let mut rest = word.strip_suffix("OFF")?;
    let mut layout = Layout::default();
    if let Some(r) = rest.strip_prefix("ST") {
        layout.tex = true;
        rest = r;
    }
    if let Some(r) = rest.strip_prefix('C') {
        layout.color = true;
        rest = r;
    }
    if let Some(r) = rest.strip_prefix('N') {
        layout.normal = true;
        rest = r;
    }
    rest.is_empty().then_some(layout)
}

/// Parse OFF text.
pub fn parse_off(text: &str) -> Result<Mesh> {
    // Lines without comments and blanks, with their 1-based numbers.
    let mut lines = text.lines().enumerate().filter_map(|(i, l)| {
        let content = l.split('#').next().unwrap_or("").trim();
        (!content.is_empty()).then_some((i + 1, content))
    });
    let Some((first_no, first)) = lines.next() else {
        return Err(MeshError::new(MeshErrorKind::Empty));
    };
    let mut tokens: Vec<&str> = first.split_whitespace().collect();
    let mut layout = Layout::default();
    if let Some(l) = tokens.first().and_then(|t| parse_header_keyword(t)) {
        layout = l;
        if tokens.get(1) == Some(&"BINARY") {
            return Err(parse_error(first_no, "binary OFF is not supported"));
        }
        tokens.remove(0);
    } else if tokens.first().is_some_and(|t| t.parse::<usize>().is_err()) {
        return Err(parse_error(
            first_no,
            format!("not an OFF file (header '{}')", tokens[0]),
        ));
    }
    let mut counts_line = first_no;
    if tokens.is_empty() {
        let Some((no, l)) = lines.next() else {
            return Err(MeshError::new(MeshErrorKind::Truncated(
                "OFF header without vertex / face counts".into(),
            )));
        };
        counts_line = no;
        tokens = l.split_whitespace().collect();
    }
    let counts: Vec<usize> = tokens
        .iter()
        .take(2)
        .map(|t| {
            t.parse::<usize>()
                .map_err(|_| parse_error(counts_line, format!("bad count '{t}'")))
        })
        .collect::<Result<_>>()?;
    let [nv, nf] = counts[..] else {
        return Err(parse_error(
            counts_line,
            "expected 'n_vertices n_faces n_edges'",
        ));
    };

    let mut v = Vec::with_capacity(nv.min(text.len() / 6));
    let mut color = Vec::new();
    let mut tex = Vec::new();
    for i in 0..nv {
        let Some((no, l)) = lines.next() else {
            return Err(MeshError::new(MeshErrorKind::Truncated(format!(
                "file ends after {i} of {nv} vertices"
            ))));
        };
        let x: Vec<f64> = l
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>()
                    .map_err(|_| parse_error(no, format!("bad number '{t}'")))
            })
            .collect::<Result<_>>()?;
        if x.len() < 3 {
            return Err(parse_error(no, "vertex with fewer than 3 coordinates"));
        }
        v.push(DVec3::new(x[0], x[1], x[2]));
        let mut col = 3 + if layout.normal { 3 } else { 0 };
        if layout.color {
            if x.len() < col + 3 {
                return Err(parse_error(no, "COFF vertex without r g b"));
            }
            color.push(Vec3::new(
                x[col] as f32,
                x[col + 1] as f32,
                x[col + 2] as f32,
            ));
            // An alpha column is optional.
            col += if x.len() == col + 4 || x.len() == col + 6 {
                4
            } else {
                3
            };
        }
        if layout.tex {
            if x.len() < col + 2 {
                return Err(parse_error(no, "STOFF vertex without s t"));
            }
            tex.push(Vec2::new(x[col] as f32, x[col + 1] as f32));
        }
    }

    let mut f = Vec::with_capacity(nf.min(text.len() / 6));
    for i in 0..nf {
        let Some((no, l)) = lines.next() else {
            return Err(MeshError::new(MeshErrorKind::Truncated(format!(
                "file ends after {i} of {nf} faces"
            ))));
        };
        let mut t = l.split_whitespace();
        let k: usize = t
            .next()
            .unwrap_or("")
            .parse()
            .map_err(|_| parse_error(no, "face must start with its corner count"))?;
        if k < 3 {
            return Err(parse_error(
                no,
                format!("face with {k} corners (need at least 3)"),
            ));
        }
        // The count comes from the file: never reserve more than the line can hold.
        let mut corners = Vec::with_capacity(k.min(l.len() / 2 + 1));
        for _ in 0..k {
            let tok = t
                .next()
                .ok_or_else(|| parse_error(no, format!("face lists fewer than {k} corners")))?;
            let idx: i64 = tok
                .parse()
                .map_err(|_| parse_error(no, format!("bad vertex index '{tok}'")))?;
            if idx < 0 || idx as usize >= nv {
                return Err(MeshError::new(MeshErrorKind::IndexOutOfRange {
                    face: i,
                    index: idx,
                    n: nv,
                }));
            }
            corners.push(idx as u32);
        }
        for [a, b, c] in triangulate_polygon(k, |j| v[corners[j] as usize]) {
            f.push([corners[a], corners[b], corners[c]]);
        }
    }

    let mut mesh = Mesh::new(v, f);
    if layout.color {
        if color.iter().any(|c| c.max_element() > 1.0) {
            color.iter_mut().for_each(|c| *c /= 255.0);
        }
        mesh.color = Some(color);
    }
    if layout.tex {
        mesh.f_uv = Some(mesh.f.clone());
        mesh.uv = Some(tex);
    }
    validated(mesh)
}
