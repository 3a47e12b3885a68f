//! Stanford PLY reader (ascii, binary little / big endian) and binary little-endian
//! writer.
//!
//! Vertex properties read: `x y z`; colours `red green blue` (also `r g b`,
//! `diffuse_red ...`; integer types scaled to 0..1); texture coordinates `u v`, `s t`,
//! `texture_u texture_v` or `texture_s texture_t` (per vertex). Face properties:
//! `vertex_indices` / `vertex_index` lists (any integer count / index types) and the
//! optional MeshLab `texcoord` list (per-corner UVs). Unknown properties and elements
//! are skipped by their declared types.

use std::path::Path;

use glam::{DVec3, Vec2, Vec3};

use super::{atomic_write, obj::validate_for_write, parse_error, triangulate_polygon, validated};
use crate::error::{MeshError, MeshErrorKind, Result};
use crate::mesh::Mesh;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// Factor mapping an integer colour channel to 0..1 (1 for floats).
    fn color_scale(self) -> f64 {
        match self {
            Self::U8 | Self::I8 => 1.0 / 255.0,
            Self::U16 | Self::I16 => 1.0 / 65535.0,
            Self::I32 | Self::U32 => 1.0 / 4294967295.0,
            Self::F32 | Self::F64 => 1.0,
        }
    }
}

#[derive(Clone, Debug)]
enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: PropKind,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the body (just after `end_header\n`).
    body: usize,
    /// Number of header lines (for ascii line numbers).
    lines: usize,
}

fn parse_header(bytes: &[u8]) -> Result<Header> {
    if !bytes.starts_with(b"ply") {
        return Err(parse_error(1, "not a PLY file (missing 'ply' magic)"));
    }
    let mut pos = 0;
    let mut line_no = 0;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some(len) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(MeshError::new(MeshErrorKind::Truncated(
                "PLY header has no end_header line".into(),
            )));
        };
        let raw = &bytes[pos..pos + len];
        pos += len + 1;
        line_no += 1;
        let line = String::from_utf8_lossy(raw);
        let mut t = line.split_whitespace();
        match t.next() {
            Some("ply") | Some("comment") | Some("obj_info") | None => {}
            Some("format") => {
                encoding = Some(match t.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::LittleEndian,
                    Some("binary_big_endian") => Encoding::BigEndian,
                    other => {
                        return Err(parse_error(
                            line_no,
                            format!("unknown PLY format {:?}", other.unwrap_or("")),
                        ));
                    }
                });
            }
            Some("element") => {
                let (Some(name), Some(count)) = (t.next(), t.next()) else {
                    return Err(parse_error(line_no, "expected 'element <name> <count>'"));
                };
                let count = count
                    .parse::<usize>()
                    .map_err(|_| parse_error(line_no, format!("bad element count '{count}'")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let Some(element) = elements.last_mut() else {
                    return Err(parse_error(line_no, "property before any element"));
                };
                let bad_type =
                    |ty: &str| parse_error(line_no, format!("unknown property type '{ty}'"));
                let ty = t.next().unwrap_or("");
                let kind = if ty == "list" {
                    let (c, i) = (t.next().unwrap_or(""), t.next().unwrap_or(""));
                    PropKind::List {
                        count: Scalar::parse(c).ok_or_else(|| bad_type(c))?,
                        item: Scalar::parse(i).ok_or_else(|| bad_type(i))?,
                    }
                } else {
                    PropKind::Scalar(Scalar::parse(ty).ok_or_else(|| bad_type(ty))?)
                };
                let Some(name) = t.next() else {
                    return Err(parse_error(line_no, "property without a name"));
                };
                element.props.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            Some("end_header") => break,
            Some(other) => {
                return Err(parse_error(
                    line_no,
                    format!("unknown PLY header line '{other}'"),
                ));
            }
        }
    }
    let encoding =
        encoding.ok_or_else(|| parse_error(line_no, "PLY header has no 'format' line"))?;
    Ok(Header {
        encoding,
        elements,
        body: pos,
        lines: line_no,
    })
}

/// A source of PLY values, ascii tokens or binary numbers.
trait Values {
    fn read(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<f64>;
}

struct AsciiValues<'a> {
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    tokens: std::str::SplitWhitespace<'a>,
    line_no: usize,
    first_line: usize,
}

impl Values for AsciiValues<'_> {
    fn read(&mut self, _ty: Scalar, what: &dyn Fn() -> String) -> Result<f64> {
        loop {
            if let Some(tok) = self.tokens.next() {
                return tok.parse::<f64>().map_err(|_| {
                    parse_error(self.line_no, format!("bad number '{tok}' in {}", what()))
                });
            }
            let Some((i, line)) = self.lines.next() else {
                return Err(MeshError::new(MeshErrorKind::Truncated(format!(
                    "file ends in {}",
                    what()
                ))));
            };
            self.line_no = self.first_line + i;
            self.tokens = line.split_whitespace();
        }
    }
}

struct BinaryValues<'a> {
    bytes: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl BinaryValues<'_> {
    fn take<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[u8; N]> {
        let chunk = self.bytes.get(self.pos..self.pos + N).ok_or_else(|| {
            MeshError::new(MeshErrorKind::Truncated(format!("file ends in {}", what())))
        })?;
        self.pos += N;
        let mut out = [0u8; N];
        out.copy_from_slice(chunk);
        if self.big_endian {
            out.reverse();
        }
        Ok(out)
    }
}

impl Values for BinaryValues<'_> {
    fn read(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<f64> {
        Ok(match ty {
            Scalar::I8 => f64::from(i8::from_le_bytes(self.take::<1>(what)?)),
            Scalar::U8 => f64::from(u8::from_le_bytes(self.take::<1>(what)?)),
            Scalar::I16 => f64::from(i16::from_le_bytes(self.take::<2>(what)?)),
            Scalar::U16 => f64::from(u16::from_le_bytes(self.take::<2>(what)?)),
            Scalar::I32 => f64::from(i32::from_le_bytes(self.take::<4>(what)?)),
            Scalar::U32 => f64::from(u32::from_le_bytes(self.take::<4>(what)?)),
            Scalar::F32 => f64::from(f32::from_le_bytes(self.take::<4>(what)?)),
            Scalar::F64 => f64::from_le_bytes(self.take::<8>(what)?),
        })
    }
}

/// Column numbers of the vertex properties we use.
#[derive(Default)]
struct VertexColumns {
    pos: [Option<usize>; 3],
    color: [Option<usize>; 3],
    color_scale: [f64; 3],
    uv: [Option<usize>; 2],
}

fn vertex_columns(el: &Element) -> VertexColumns {
    let mut c = VertexColumns::default();
    for (i, p) in el.props.iter().enumerate() {
        let PropKind::Scalar(ty) = p.kind else {
            continue;
        };
        let slot_color = |k: usize, c: &mut VertexColumns| {
            c.color[k] = Some(i);
            c.color_scale[k] = ty.color_scale();
        };
        match p.name.as_str() {
            "x" => c.pos[0] = Some(i),
            "y" => c.pos[1] = Some(i),
            "z" => c.pos[2] = Some(i),
            "red" | "r" | "diffuse_red" => slot_color(0, &mut c),
            "green" | "g" | "diffuse_green" => slot_color(1, &mut c),
            "blue" | "b" | "diffuse_blue" => slot_color(2, &mut c),
            "u" | "s" | "texture_u" | "texture_s" => c.uv[0] = Some(i),
            "v" | "t" | "texture_v" | "texture_t" => c.uv[1] = Some(i),
            _ => {}
        }
    }
    c
}

/// Largest list length accepted (guards against garbage counts in corrupt files).
const MAX_LIST: f64 = 1.0e6;

/// Parse a PLY file (ascii, binary little or big endian).
pub fn parse_ply(bytes: &[u8]) -> Result<Mesh> {
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err(MeshError::new(MeshErrorKind::Empty));
    }
    let header = parse_header(bytes)?;
    let body = &bytes[header.body..];
    let ascii_text;
    let mut values: Box<dyn Values> = match header.encoding {
        Encoding::Ascii => {
            ascii_text = String::from_utf8_lossy(body);
            Box::new(AsciiValues {
                lines: ascii_text.lines().enumerate(),
                tokens: "".split_whitespace(),
                line_no: header.lines,
                first_line: header.lines + 1,
            })
        }
        enc => Box::new(BinaryValues {
            bytes: body,
            pos: 0,
            big_endian: enc == Encoding::BigEndian,
        }),
    };
    // No element can have more items than there are bytes left (each item is >= 1
    // byte or token): cap preallocation so garbage counts cannot exhaust memory.
    let cap = |n: usize| n.min(body.len());

    let mut v: Vec<DVec3> = Vec::new();
    let mut color: Vec<Vec3> = Vec::new();
    let mut uv_vertex: Vec<Vec2> = Vec::new();
    let mut has_color = false;
    let mut has_uv = false;
    let mut vertex_seen = false;
    let mut polygons: Vec<Vec<i64>> = Vec::new();
    let mut poly_uv: Vec<Option<Vec<Vec2>>> = Vec::new();
    let mut row: Vec<f64> = Vec::new();
    for el in &header.elements {
        let is_vertex = el.name == "vertex" && !vertex_seen;
        let is_face = el.name == "face";
        let cols = vertex_columns(el);
        if is_vertex {
            vertex_seen = true;
            if cols.pos.iter().any(Option::is_none) {
                return Err(parse_error(header.lines, "vertex element lacks x, y or z"));
            }
            has_color = cols.color.iter().all(Option::is_some);
            has_uv = cols.uv.iter().all(Option::is_some);
            v.reserve(cap(el.count));
        }
        let index_prop = el
            .props
            .iter()
            .position(|p| p.name == "vertex_indices" || p.name == "vertex_index");
        let texcoord_prop = el.props.iter().position(|p| p.name == "texcoord");
        if is_face && index_prop.is_none() {
            return Err(parse_error(
                header.lines,
                "face element lacks vertex_indices",
            ));
        }
        for item in 0..el.count {
            row.clear();
            let mut list_indices: Vec<i64> = Vec::new();
            let mut list_uv: Option<Vec<Vec2>> = None;
            for (pi, p) in el.props.iter().enumerate() {
                let what = || format!("{} {item} of {} (property '{}')", el.name, el.count, p.name);
                match p.kind {
                    PropKind::Scalar(ty) => row.push(values.read(ty, &what)?),
                    PropKind::List { count, item: ty } => {
                        let n = values.read(count, &what)?;
                        if !(0.0..=MAX_LIST).contains(&n) || n.fract() != 0.0 {
                            return Err(parse_error(
                                header.lines,
                                format!("bad list length {n} in {}", what()),
                            ));
                        }
                        let n = n as usize;
                        row.push(f64::NAN);
                        if is_face && Some(pi) == index_prop {
                            for _ in 0..n {
                                let x = values.read(ty, &what)?;
                                if x.fract() != 0.0 {
                                    return Err(parse_error(
                                        header.lines,
                                        format!("non-integer vertex index {x} in {}", what()),
                                    ));
                                }
                                list_indices.push(x as i64);
                            }
                        } else if is_face && Some(pi) == texcoord_prop && n.is_multiple_of(2) {
                            let mut t = Vec::with_capacity(n / 2);
                            for _ in 0..n / 2 {
                                let s = values.read(ty, &what)? as f32;
                                let tt = values.read(ty, &what)? as f32;
                                t.push(Vec2::new(s, tt));
                            }
                            list_uv = Some(t);
                        } else {
                            for _ in 0..n {
                                values.read(ty, &what)?;
                            }
                        }
                    }
                }
            }
            if is_vertex {
                let at = |c: Option<usize>| c.map_or(0.0, |c| row[c]);
                v.push(DVec3::new(
                    at(cols.pos[0]),
                    at(cols.pos[1]),
                    at(cols.pos[2]),
                ));
                if has_color {
                    color.push(Vec3::new(
                        (at(cols.color[0]) * cols.color_scale[0]) as f32,
                        (at(cols.color[1]) * cols.color_scale[1]) as f32,
                        (at(cols.color[2]) * cols.color_scale[2]) as f32,
                    ));
                }
                if has_uv {
                    uv_vertex.push(Vec2::new(at(cols.uv[0]) as f32, at(cols.uv[1]) as f32));
                }
            } else if is_face {
                if list_indices.len() < 3 {
                    return Err(MeshError::new(MeshErrorKind::Invalid(format!(
                        "face {item} has {} corners (need at least 3)",
                        list_indices.len()
                    ))));
                }
                if list_uv
                    .as_ref()
                    .is_some_and(|t| t.len() != list_indices.len())
                {
                    list_uv = None;
                }
                polygons.push(list_indices);
                poly_uv.push(list_uv);
            }
        }
    }

    let n = v.len();
    let mut f = Vec::with_capacity(polygons.len());
    let corner_uv = !poly_uv.is_empty() && poly_uv.iter().all(Option::is_some);
    let mut uv_corners: Vec<Vec2> = Vec::new();
    let mut f_uv = Vec::new();
    for (pi, poly) in polygons.iter().enumerate() {
        if let Some(&bad) = poly.iter().find(|&&k| k < 0 || k as usize >= n) {
            return Err(MeshError::new(MeshErrorKind::IndexOutOfRange {
                face: pi,
                index: bad,
                n,
            }));
        }
        let base = uv_corners.len() as u32;
        if corner_uv && let Some(Some(t)) = poly_uv.get(pi) {
            uv_corners.extend_from_slice(t);
        }
        for [a, b, c] in triangulate_polygon(poly.len(), |k| v[poly[k] as usize]) {
            f.push([poly[a] as u32, poly[b] as u32, poly[c] as u32]);
            if corner_uv {
                f_uv.push([base + a as u32, base + b as u32, base + c as u32]);
            }
        }
    }
    let mut mesh = Mesh::new(v, f);
    if has_color {
        mesh.color = Some(color);
    }
    if corner_uv {
        mesh.uv = Some(uv_corners);
        mesh.f_uv = Some(f_uv);
    } else if has_uv {
        mesh.f_uv = Some(mesh.f.clone());
        mesh.uv = Some(uv_vertex);
    }
    validated(mesh)
}

/// Per-vertex UVs when every vertex has a single UV (`f_uv` agrees with `f` up to the
/// UV id chosen); `None` when there are seams.
fn per_vertex_uv(mesh: &Mesh) -> Option<Vec<Vec2>> {
    let (uv, f_uv) = (mesh.uv.as_ref()?, mesh.f_uv.as_ref()?);
    let mut out: Vec<Option<Vec2>> = vec![None; mesh.v.len()];
    for (tri, tuv) in mesh.f.iter().zip(f_uv) {
        for k in 0..3 {
            let t = *uv.get(tuv[k] as usize)?;
            let slot = out.get_mut(tri[k] as usize)?;
            match slot {
                Some(prev) if *prev != t => return None,
                _ => *slot = Some(t),
            }
        }
    }
    Some(out.into_iter().map(|t| t.unwrap_or(Vec2::ZERO)).collect())
}

/// The binary little-endian PLY bytes of a mesh: `float x y z`, `uchar red green blue`
/// when coloured, `float s t` when UVs are per vertex (else a per-face `texcoord` list,
/// MeshLab style), and `uchar` / `int` `vertex_indices` triangles. The mesh is
/// validated first.
pub fn ply_to_bytes(mesh: &Mesh) -> Result<Vec<u8>> {
    super::validate(mesh).map_err(MeshError::new)?;
    let vertex_uv = per_vertex_uv(mesh);
    let corner_uv = if vertex_uv.is_none() {
        mesh.uv.as_ref().zip(mesh.f_uv.as_ref())
    } else {
        None
    };
    let mut header =
        String::from("ply\nformat binary_little_endian 1.0\ncomment written by stablescore-mesh\n");
    header.push_str(&format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        mesh.v.len()
    ));
    if mesh.color.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if vertex_uv.is_some() {
        header.push_str("property float s\nproperty float t\n");
    }
    header.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\n",
        mesh.f.len()
    ));
    if corner_uv.is_some() {
        header.push_str("property list uchar float texcoord\n");
    }
    header.push_str("end_header\n");
    let mut out = header.into_bytes();
    let to_u8 = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    for (i, p) in mesh.v.iter().enumerate() {
        for x in [p.x, p.y, p.z] {
            out.extend_from_slice(&(x as f32).to_le_bytes());
        }
        if let Some(c) = mesh.color.as_ref().and_then(|c| c.get(i)) {
            out.extend_from_slice(&[to_u8(c.x), to_u8(c.y), to_u8(c.z)]);
        }
        if let Some(t) = vertex_uv.as_ref().and_then(|t| t.get(i)) {
            out.extend_from_slice(&t.x.to_le_bytes());
            out.extend_from_slice(&t.y.to_le_bytes());
        }
    }
    for (i, tri) in mesh.f.iter().enumerate() {
        out.push(3);
        for &k in tri {
            out.extend_from_slice(&(k as i32).to_le_bytes());
        }
        if let Some((uv, f_uv)) = corner_uv {
            out.push(6);
            for &k in &f_uv[i] {
                let t = uv[k as usize];
                out.extend_from_slice(&t.x.to_le_bytes());
                out.extend_from_slice(&t.y.to_le_bytes());
            }
        }
    }
    Ok(out)
}

/// Write a mesh as binary little-endian PLY (atomically); see [`ply_to_bytes`].
pub fn write_ply(path: &Path, mesh: &Mesh) -> Result<()> {
    validate_for_write(path, mesh)?;
    atomic_write(path, &ply_to_bytes(mesh)?)
}
