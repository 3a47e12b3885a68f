//! Fuzzing of every mesh reader (OBJ, OBJ groups, MTL + texture, OFF, PLY ascii /
//! binary, glTF JSON with data URIs, GLB with an embedded texture and a skin) with
//! structure-aware mutations of valid files and random bytes.
//!
//! Every input must give `Ok` or an error: no panic (caught with `catch_unwind`), no
//! hang (each case runs on a worker thread with a time limit), and no allocation
//! blow-up (a counting global allocator bounds the peak memory of each case).
//!
//! CI runs a fixed seed and a few thousand cases. Long runs on demand:
//!
//! ```sh
//! STABLESCORE_FUZZ_CASES=1000000 STABLESCORE_FUZZ_SEED=7 \
//!   cargo test --release -p stablescore-mesh --test fuzz_readers -- --nocapture
//! ```
//!
//! `STABLESCORE_FUZZ_CASES` is the number of cases per reader (default 2000); a failing
//! case is written to `$STABLESCORE_FUZZ_OUT` (default: the system temp dir) so that it
//! can be replayed with `stablescore info FILE`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use glam::{DMat4, DVec3, Vec2, Vec3};
use stablescore_mesh::{Mesh, Skin, io};

mod fuzz_common;
use fuzz_common::{
    NUMBERS, ReadWatch, Rng, cases_and_seed, hostile_path, mutate, mutate_once, number_spans,
};

// ---------------------------------------------------------------------------------
// Counting allocator: current and peak bytes of the whole process.

struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
/// Single requests above this are refused (the reader then aborts with an allocation
/// failure, which the harness reports as a blow-up before it happens).
const HARD_LIMIT: usize = 4 << 30;

/// Refuses a request above [`HARD_LIMIT`] (a null pointer, after saying so).
fn refuse() -> *mut u8 {
    let _ =
        std::io::stderr().write_all(b"fuzz_readers: refusing an allocation of more than 4 GiB\n");
    std::ptr::null_mut()
}

/// Counts `grown` more bytes as in use (when the allocation `p` succeeded).
fn count_growth(p: *mut u8, grown: usize) -> *mut u8 {
    if !p.is_null() {
        let now = CURRENT.fetch_add(grown, Ordering::Relaxed) + grown;
        PEAK.fetch_max(now, Ordering::Relaxed);
    }
    p
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_LIMIT {
            return refuse();
        }
        count_growth(unsafe { System.alloc(layout) }, layout.size())
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_LIMIT {
            return refuse();
        }
        count_growth(unsafe { System.alloc_zeroed(layout) }, layout.size())
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > HARD_LIMIT {
            return refuse();
        }
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if new_size >= layout.size() {
            count_growth(p, new_size - layout.size())
        } else {
            if !p.is_null() {
                CURRENT.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
            }
            p
        }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

// ---------------------------------------------------------------------------------
// Valid seed files.

/// A wavy 4x3 grid with UVs, colours, an 8x8 texture and a two-joint skin.
fn seed_mesh() -> Mesh {
    let (mut v, f) = stablescore_mesh::ops::primitives::grid(4, 3, 0.25, 0.3);
    for (i, p) in v.iter_mut().enumerate() {
        p.z = 0.05 * (i as f64).sin();
    }
    let n = v.len();
    let uv: Vec<Vec2> = v
        .iter()
        .map(|p| Vec2::new(p.x as f32, p.y as f32 / 0.9))
        .collect();
    let color = (0..n)
        .map(|i| Vec3::new(i as f32 / n as f32, 0.5, 1.0 - i as f32 / n as f32))
        .collect();
    let texture = image::RgbaImage::from_fn(8, 8, |x, y| {
        image::Rgba([(x * 30) as u8, (y * 30) as u8, 128, 255])
    });
    let skin = Skin {
        joint_names: vec!["root".into(), "tip".into()],
        parents: vec![None, Some(0)],
        inverse_bind: vec![
            DMat4::IDENTITY,
            DMat4::from_translation(DVec3::new(-0.5, 0.0, 0.0)),
        ],
        joints: vec![[0, 1, 0, 0]; n],
        weights: v
            .iter()
            .map(|p| [1.0 - p.x as f32, p.x as f32, 0.0, 0.0])
            .collect(),
    };
    Mesh {
        uv: Some(uv),
        f_uv: Some(f.clone()),
        color: Some(color),
        texture: Some(texture),
        skin: Some(skin),
        ..Mesh::new(v, f)
    }
}

fn encode_image(img: &image::RgbaImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    if format == image::ImageFormat::Jpeg {
        image::DynamicImage::ImageRgba8(img.clone())
            .to_rgb8()
            .write_to(&mut out, format)
            .expect("encode seed JPEG");
    } else {
        img.write_to(&mut out, format).expect("encode seed image");
    }
    out.into_inner()
}

fn seed_obj(mesh: &Mesh) -> Vec<u8> {
    let mut s = String::from("# seed\nmtllib seed.mtl\no part\ng body\nusemtl material0\n");
    for (i, p) in mesh.v.iter().enumerate() {
        s.push_str(&format!("v {} {} {}", p.x, p.y, p.z));
        if i % 2 == 0 {
            s.push_str(" 0.5 0.25 1");
        }
        s.push('\n');
    }
    for t in mesh.uv.as_ref().expect("seed UVs") {
        s.push_str(&format!("vt {} {}\n", t.x, t.y));
    }
    s.push_str("vn 0 0 1\n");
    for (k, t) in mesh.f.iter().enumerate() {
        let [a, b, c] = t.map(|i| i + 1);
        s.push_str(&match k % 4 {
            0 => format!("f {a}/{a}/1 {b}/{b}/1 {c}/{c}/1\n"),
            1 => format!("f {a}/{a} {b}/{b} {c}/{c}\n"),
            2 => format!("f {a}//1 {b}//1 {c}//1\n"),
            _ => format!("f -{} {b} {c}\n", mesh.v.len() + 1 - a as usize),
        });
        if k == 6 {
            s.push_str("g second\ns 1\n");
        }
    }
    s.push_str("f 1/1 2/2 6/6 5/5\nl 1 2\n");
    s.into_bytes()
}

fn seed_off(mesh: &Mesh) -> Vec<u8> {
    let mut s = format!("COFF\n# comment\n{} {} 0\n", mesh.v.len(), mesh.f.len() + 1);
    for p in &mesh.v {
        s.push_str(&format!("{} {} {} 200 100 50 255\n", p.x, p.y, p.z));
    }
    for [a, b, c] in &mesh.f {
        s.push_str(&format!("3 {a} {b} {c}\n"));
    }
    s.push_str("4 0 1 5 4\n");
    s.into_bytes()
}

fn seed_ply_ascii(mesh: &Mesh) -> Vec<u8> {
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment seed\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty float s\nproperty float t\nelement face {}\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\nend_header\n",
        mesh.v.len(),
        mesh.f.len()
    );
    let uv = mesh.uv.as_ref().expect("seed UVs");
    for (p, t) in mesh.v.iter().zip(uv) {
        s.push_str(&format!(
            "{} {} {} 10 20 30 {} {}\n",
            p.x, p.y, p.z, t.x, t.y
        ));
    }
    for [a, b, c] in &mesh.f {
        let (ta, tb, tc) = (uv[*a as usize], uv[*b as usize], uv[*c as usize]);
        s.push_str(&format!(
            "3 {a} {b} {c} 6 {} {} {} {} {} {}\n",
            ta.x, ta.y, tb.x, tb.y, tc.x, tc.y
        ));
    }
    s.into_bytes()
}

/// The length of a GLB's JSON chunk.
fn glb_json_len(glb: &[u8]) -> usize {
    u32::from_le_bytes([glb[12], glb[13], glb[14], glb[15]]) as usize
}

/// The JSON and BIN chunks of a GLB.
fn glb_chunks(glb: &[u8]) -> (&[u8], &[u8]) {
    let json_len = glb_json_len(glb);
    let bin_at = 20 + json_len;
    let bin_len = u32::from_le_bytes([
        glb[bin_at],
        glb[bin_at + 1],
        glb[bin_at + 2],
        glb[bin_at + 3],
    ]) as usize;
    (
        &glb[20..20 + json_len],
        &glb[bin_at + 8..bin_at + 8 + bin_len],
    )
}

/// The GLB's JSON with its BIN chunk moved into a base64 data URI (a `.gltf`).
fn gltf_from_glb(glb: &[u8]) -> Vec<u8> {
    let (json, bin) = glb_chunks(glb);
    let mut root: serde_json::Value = serde_json::from_slice(json).expect("seed GLB JSON");
    root["buffers"][0]["uri"] = serde_json::Value::String(format!(
        "data:application/octet-stream;base64,{}",
        io::base64::encode(bin)
    ));
    serde_json::to_vec_pretty(&root).expect("seed glTF JSON")
}

/// Rewrite the GLB's chunk lengths after a mutation of its JSON (so that the mutation
/// reaches the JSON and accessor code rather than the container checks).
fn mutate_glb_json(rng: &mut Rng, glb: &[u8]) -> (Vec<u8>, String) {
    let mut json = glb_chunks(glb).0.to_vec();
    let n = 1 + rng.below(3);
    let what: Vec<String> = (0..n).map(|_| mutate_once(rng, &mut json, false)).collect();
    // Number replacements are the structure-aware part: do at least one.
    let spans = number_spans(&json);
    if !spans.is_empty() {
        let (a, b) = *rng.pick(&spans);
        json.splice(a..b, rng.pick(NUMBERS).bytes());
    }
    (
        rebuild_glb(glb, &json),
        format!("GLB JSON: {}", what.join(", ")),
    )
}

/// The colour of the image outside the asset folder of [`Reader::GltfRefs`].
const SECRET_COLOR: [u8; 4] = [201, 7, 99, 255];

/// A glTF JSON naming an external buffer `seed.bin` and texture `tex.png` (written beside
/// it by [`hostile_layout`]), from the seed GLB.
fn gltf_with_external_files(glb: &[u8]) -> (Vec<u8>, Vec<u8>, std::ops::Range<usize>) {
    let (json, bin) = glb_chunks(glb);
    let bin = bin.to_vec();
    let mut root: serde_json::Value = serde_json::from_slice(json).expect("seed GLB JSON");
    root["buffers"][0]["uri"] = serde_json::json!("seed.bin");
    root["images"] = serde_json::json!([{"uri": "tex.png"}]);
    // The bytes of the POSITION accessor (tightly packed vec3 f32).
    let acc = &root["accessors"][root["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        .as_u64()
        .expect("seed POSITION") as usize];
    let view = &root["bufferViews"][acc["bufferView"].as_u64().expect("seed view") as usize];
    let start = (view["byteOffset"].as_u64().unwrap_or(0) + acc["byteOffset"].as_u64().unwrap_or(0))
        as usize;
    let positions = start..start + 12 * acc["count"].as_u64().expect("seed count") as usize;
    (
        serde_json::to_vec_pretty(&root).expect("seed glTF JSON"),
        bin,
        positions,
    )
}

/// `dir/asset/` with the seed buffer and texture, FIFOs, folders and symlinks that lead
/// out; `dir/secret.png` and `dir/secret.bin` outside it (the secret buffer is the seed's
/// with its positions moved by 1000, so geometry read from it is recognisable).
fn hostile_layout(dir: &Path, bin: &[u8], positions: std::ops::Range<usize>, png: &[u8]) {
    let asset = dir.join("asset");
    std::fs::create_dir_all(asset.join("a_dir")).expect("asset dir");
    std::fs::write(asset.join("seed.bin"), bin).expect("seed.bin");
    std::fs::write(asset.join("tex.png"), png).expect("tex.png");
    let secret = image::RgbaImage::from_pixel(8, 8, image::Rgba(SECRET_COLOR));
    std::fs::write(
        dir.join("secret.png"),
        encode_image(&secret, image::ImageFormat::Png),
    )
    .expect("secret.png");
    let mut scaled = bin.to_vec();
    for c in scaled[positions].chunks_exact_mut(4) {
        let x = f32::from_le_bytes([c[0], c[1], c[2], c[3]]) * 1000.0 + 1000.0;
        c.copy_from_slice(&x.to_le_bytes());
    }
    std::fs::write(dir.join("secret.bin"), scaled).expect("secret.bin");
    #[cfg(unix)]
    {
        let _ = std::os::unix::fs::symlink(dir.join("secret.png"), asset.join("link_out.png"));
        let _ = std::os::unix::fs::symlink(dir, asset.join("link_out_dir"));
        let _ = std::process::Command::new("mkfifo")
            .arg(asset.join("fifo.png"))
            .status();
    }
}

/// The glTF seed with its buffer and / or image `uri` replaced by hostile paths, and
/// sometimes a byte-level mutation on top.
fn mutate_uris(rng: &mut Rng, seed: &[u8], abs: &str) -> (Vec<u8>, String) {
    let mut root: serde_json::Value = serde_json::from_slice(seed).expect("seed JSON");
    let mut what = Vec::new();
    let which = rng.below(3);
    if which != 1 {
        let uri = hostile_path(rng, abs);
        what.push(format!("buffer uri {uri:?}"));
        root["buffers"][0]["uri"] = serde_json::json!(uri);
    }
    if which != 0 {
        let uri = hostile_path(rng, abs);
        what.push(format!("image uri {uri:?}"));
        root["images"][0]["uri"] = serde_json::json!(uri);
    }
    let mut data = serde_json::to_vec(&root).expect("JSON");
    if rng.below(4) == 0 {
        what.push(mutate_once(rng, &mut data, true));
    }
    (data, what.join(", "))
}

/// Headers that claim a billion (or 2^64 - 1) elements.
fn huge_claims(name: &str, seed: &[u8]) -> Vec<Vec<u8>> {
    let text = String::from_utf8_lossy(seed).into_owned();
    let mut out = Vec::new();
    for huge in [
        "67108863",
        "1000000000",
        "4294967295",
        "18446744073709551615",
    ] {
        match name {
            "off" => {
                let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
                lines[2] = format!("{huge} {huge} 0");
                out.push(lines.join("\n").into_bytes());
                let mut lines2: Vec<String> = text.lines().map(str::to_string).collect();
                lines2[2] = format!("12 {huge} 0");
                out.push(lines2.join("\n").into_bytes());
            }
            "ply_ascii" | "ply_binary" => {
                let s = String::from_utf8_lossy(seed);
                let header_end = s.find("end_header").unwrap_or(0);
                let (head, _) = seed.split_at(header_end);
                let head = String::from_utf8_lossy(head);
                for element in ["vertex", "face"] {
                    let new_head: String = head
                        .lines()
                        .map(|l| {
                            if l.starts_with(&format!("element {element} ")) {
                                format!("element {element} {huge}\n")
                            } else {
                                format!("{l}\n")
                            }
                        })
                        .collect();
                    let mut data = new_head.into_bytes();
                    data.extend_from_slice(&seed[header_end..]);
                    out.push(data);
                }
                // A list claiming 255 entries (uchar count).
                out.push(
                    s.replace("\n3 0 1 5 ", "\n255 0 1 5 ")
                        .replace("\n3 ", "\n200 ")
                        .into_bytes(),
                );
            }
            "gltf" | "glb" => {
                let json_text = if name == "glb" {
                    String::from_utf8_lossy(glb_chunks(seed).0).into_owned()
                } else {
                    text.clone()
                };
                // The JSON as the file: a GLB around it, or the text itself.
                let encode = |r: &serde_json::Value| {
                    let js = serde_json::to_vec(r).expect("JSON");
                    if name == "glb" {
                        rebuild_glb(seed, &js)
                    } else {
                        js
                    }
                };
                let mut root: serde_json::Value =
                    serde_json::from_str(&json_text).expect("seed JSON");
                let n_acc = root["accessors"].as_array().map_or(0, Vec::len);
                for a in 0..n_acc {
                    let mut r = root.clone();
                    r["accessors"][a]["count"] = serde_json::json!(huge.parse::<u64>().ok());
                    let mut r2 = root.clone();
                    r2["accessors"][a]["count"] = serde_json::json!(huge.parse::<u64>().ok());
                    if let Some(obj) = r2["accessors"][a].as_object_mut() {
                        obj.remove("bufferView");
                    }
                    for r in [r, r2] {
                        out.push(encode(&r));
                    }
                }
                if let Some(first) = root["buffers"][0].as_object_mut() {
                    first.insert(
                        "byteLength".into(),
                        serde_json::json!(huge.parse::<u64>().ok()),
                    );
                }
                out.push(encode(&root));
                root = serde_json::from_str(&json_text).expect("seed JSON");
                // A node hierarchy that loops, and a scene naming missing nodes.
                root["nodes"][0]["children"] = serde_json::json!([0]);
                root["scenes"][0]["nodes"] = serde_json::json!([0, 99999999]);
                out.push(encode(&root));
            }
            _ => {}
        }
    }
    out
}

fn rebuild_glb(glb: &[u8], json: &[u8]) -> Vec<u8> {
    let rest = &glb[20 + glb_json_len(glb)..];
    let mut json = json.to_vec();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let mut out = Vec::new();
    out.extend_from_slice(&glb[..8]);
    out.extend_from_slice(&((20 + json.len() + rest.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(rest);
    out
}

// ---------------------------------------------------------------------------------
// Running the cases.

/// What one case does with its bytes.
#[derive(Clone, Copy, Debug)]
enum Reader {
    Obj,
    ObjGroup,
    Off,
    Ply,
    Gltf,
    /// `load` of an OBJ whose MTL is the input (the texture beside it is valid).
    Mtl,
    /// `load` of an OBJ whose texture file is the input (named by `ext`).
    Texture(&'static str),
    /// `load` of a glTF file beside its external buffer and texture, with files outside
    /// its folder that it must never read.
    GltfRefs,
}

struct Case {
    reader: Reader,
    data: Vec<u8>,
    what: String,
}

struct Outcome {
    panic: Option<String>,
    ok: bool,
    peak_extra: usize,
    elapsed: Duration,
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "<non-string panic>".into())
}

/// Run one case in the calling (worker) thread.
fn run_case(reader: Reader, data: &[u8], dir: &Path) -> Outcome {
    let start = Instant::now();
    let base = CURRENT.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let result = std::panic::catch_unwind(|| -> bool {
        match reader {
            Reader::Obj => io::parse_obj(&String::from_utf8_lossy(data)).is_ok(),
            Reader::ObjGroup => {
                let text = String::from_utf8_lossy(data);
                let names = io::obj_group_names(&text);
                let a = io::parse_obj_group(&text, "body").is_ok();
                names.is_ok() && a
            }
            Reader::Off => io::parse_off(&String::from_utf8_lossy(data)).is_ok(),
            Reader::Ply => io::parse_ply(data).is_ok(),
            Reader::Gltf => io::parse_gltf_with_warnings(data, None, &mut Vec::new()).is_ok(),
            Reader::Mtl => {
                std::fs::write(dir.join("seed.mtl"), data).expect("write fuzz MTL");
                io::load_with_warnings(&dir.join("mesh.obj")).is_ok()
            }
            Reader::GltfRefs => {
                let asset = dir.join("asset");
                std::fs::write(asset.join("mesh.gltf"), data).expect("write fuzz glTF");
                let watches =
                    [dir.join("secret.png"), dir.join("secret.bin")].map(|p| ReadWatch::new(&p));
                let loaded = io::load_with_warnings(&asset.join("mesh.gltf"));
                // The outside files: read at all (access time), or a texture of their
                // colour.
                let secret_texture = loaded.as_ref().is_ok_and(|(m, _)| {
                    m.texture
                        .as_ref()
                        .is_some_and(|t| t.get_pixel(0, 0).0 == SECRET_COLOR)
                });
                assert!(
                    !secret_texture && !watches.iter().any(ReadWatch::was_read),
                    "a file outside the asset's folder was read"
                );
                loaded.is_ok()
            }
            Reader::Texture(ext) => {
                std::fs::write(
                    dir.join("seed.mtl"),
                    format!("newmtl material0\nmap_Kd tex.{ext}\n"),
                )
                .expect("write fuzz MTL");
                std::fs::write(dir.join(format!("tex.{ext}")), data).expect("write texture");
                io::load_with_warnings(&dir.join("mesh.obj"))
                    .map(|(m, _)| m.texture.is_some())
                    .unwrap_or(false)
            }
        }
    });
    let peak_extra = PEAK.load(Ordering::Relaxed).saturating_sub(base);
    let elapsed = start.elapsed();
    match result {
        Ok(ok) => Outcome {
            panic: None,
            ok,
            peak_extra,
            elapsed,
        },
        Err(payload) => Outcome {
            panic: Some(panic_message(&*payload)),
            ok: false,
            peak_extra,
            elapsed,
        },
    }
}

const CASE_TIME_LIMIT: Duration = Duration::from_secs(20);

/// Peak memory a case may use beyond what was allocated before it.
fn memory_limit(input_len: usize) -> usize {
    (256 << 20) + 4096 * input_len
}

fn save_failure(name: &str, case: &Case) -> PathBuf {
    let dir = std::env::var_os("STABLESCORE_FUZZ_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let ext = match case.reader {
        Reader::Obj | Reader::ObjGroup => "obj",
        Reader::Off => "off",
        Reader::Ply => "ply",
        Reader::Gltf => "glb",
        Reader::Mtl => "mtl",
        Reader::Texture(e) => e,
        Reader::GltfRefs => "gltf",
    };
    let path = dir.join(format!("fuzz_fail_{name}.{ext}"));
    let _ = std::fs::write(&path, &case.data);
    path
}

#[test]
fn fuzz_mesh_readers() {
    let (per_reader, seed) = cases_and_seed(2000, 13);
    let mesh = seed_mesh();
    let glb = io::glb_to_bytes(&mesh).expect("seed GLB");
    let ply_binary = io::ply_to_bytes(&mesh).expect("seed PLY");
    let obj = seed_obj(&mesh);
    let mtl = b"# seed\nnewmtl other\nKd 1 0 0\nnewmtl material0\nKa 1 1 1\nKd 1 1 1\nmap_Kd -s 1 1 1 -o 0 0 0 tex.png\nmap_Bump bump.png\n".to_vec();
    let png = encode_image(
        mesh.texture.as_ref().expect("seed texture"),
        image::ImageFormat::Png,
    );
    let textures: Vec<(&'static str, Vec<u8>)> = [
        ("png", image::ImageFormat::Png),
        ("jpg", image::ImageFormat::Jpeg),
        ("webp", image::ImageFormat::WebP),
        ("bmp", image::ImageFormat::Bmp),
        ("tga", image::ImageFormat::Tga),
    ]
    .into_iter()
    .map(|(ext, f)| {
        (
            ext,
            encode_image(mesh.texture.as_ref().expect("seed texture"), f),
        )
    })
    .collect();
    // Seeds: (name, reader, bytes, text?). Each must load as is.
    let mut seeds: Vec<(String, Reader, Vec<u8>, bool)> = vec![
        ("obj".into(), Reader::Obj, obj.clone(), true),
        ("obj_group".into(), Reader::ObjGroup, obj.clone(), true),
        ("off".into(), Reader::Off, seed_off(&mesh), true),
        ("ply_ascii".into(), Reader::Ply, seed_ply_ascii(&mesh), true),
        ("ply_binary".into(), Reader::Ply, ply_binary, false),
        ("glb".into(), Reader::Gltf, glb.clone(), false),
        ("gltf".into(), Reader::Gltf, gltf_from_glb(&glb), true),
        ("mtl".into(), Reader::Mtl, mtl, true),
    ];
    for (ext, bytes) in textures {
        seeds.push((format!("texture_{ext}"), Reader::Texture(ext), bytes, false));
    }
    let (gltf_refs, gltf_bin, positions) = gltf_with_external_files(&glb);
    seeds.push(("gltf_refs".into(), Reader::GltfRefs, gltf_refs, true));

    let dir = tempfile::tempdir().expect("temp dir");
    hostile_layout(dir.path(), &gltf_bin, positions, &png);
    let abs_secret = dir.path().join("secret.png").display().to_string();
    std::fs::write(dir.path().join("mesh.obj"), &obj).expect("write OBJ");
    std::fs::write(dir.path().join("tex.png"), &png).expect("write PNG");

    // Cases go to a worker thread so that a hang is detected (and reported) instead of
    // stalling the test.
    let (case_tx, case_rx) = mpsc::channel::<Case>();
    let (out_tx, out_rx) = mpsc::channel::<Outcome>();
    let work_dir = dir.path().to_path_buf();
    std::thread::spawn(move || {
        for case in case_rx {
            let outcome = run_case(case.reader, &case.data, &work_dir);
            if out_tx.send(outcome).is_err() {
                break;
            }
        }
    });
    let run = |case: Case| -> Result<Outcome, Case> {
        let reader = case.reader;
        let data = case.data.clone();
        let what = case.what.clone();
        case_tx.send(case).expect("worker alive");
        out_rx
            .recv_timeout(CASE_TIME_LIMIT)
            .map_err(|_| Case { reader, data, what })
    };

    let mut failures: Vec<String> = Vec::new();
    let mut total = 0usize;
    let start = Instant::now();
    for (name, reader, seed_bytes, text) in &seeds {
        // The seed itself must load.
        let outcome = run(Case {
            reader: *reader,
            data: seed_bytes.clone(),
            what: "seed".into(),
        })
        .unwrap_or_else(|_| panic!("{name}: seed hangs"));
        assert!(
            outcome.panic.is_none() && outcome.ok,
            "{name}: seed does not load"
        );
        let mut rng = Rng::new(seed ^ (name.len() as u64 * 0x1000_0001) ^ hash(name));
        let mut n_ok = 0usize;
        let mut slowest = Duration::ZERO;
        let mut peak = 0usize;
        let claims = huge_claims(name, seed_bytes);
        let n_claims = claims.len();
        let mut claims = claims.into_iter();
        for i in 0..per_reader.max(n_claims) {
            let (data, what) = if let Some(c) = claims.next() {
                (c, "header claims a huge count".to_string())
            } else if name == "glb" && i % 2 == 0 {
                mutate_glb_json(&mut rng, seed_bytes)
            } else if name == "gltf_refs" && i % 4 != 3 {
                mutate_uris(&mut rng, seed_bytes, &abs_secret)
            } else {
                mutate(&mut rng, seed_bytes, *text)
            };
            let input_len = data.len();
            let case = Case {
                reader: *reader,
                data,
                what,
            };
            let what = case.what.clone();
            let kept = Case {
                reader: case.reader,
                data: case.data.clone(),
                what: String::new(),
            };
            total += 1;
            match run(case) {
                Err(hung) => {
                    let path = save_failure(name, &hung);
                    failures.push(format!(
                        "{name} case {i} ({what}): no answer after {CASE_TIME_LIMIT:?} (saved {})",
                        path.display()
                    ));
                    // The worker is stuck: stop here.
                    report(&failures, total, start);
                    panic!("fuzzing stopped at a hang");
                }
                Ok(o) => {
                    slowest = slowest.max(o.elapsed);
                    peak = peak.max(o.peak_extra);
                    if o.ok {
                        n_ok += 1;
                    }
                    if let Some(msg) = o.panic {
                        let path = save_failure(&format!("{name}_{i}"), &kept);
                        failures.push(format!(
                            "{name} case {i} ({what}): panic: {msg} (saved {})",
                            path.display()
                        ));
                    } else if o.peak_extra > memory_limit(input_len) {
                        let path = save_failure(&format!("{name}_{i}"), &kept);
                        failures.push(format!(
                            "{name} case {i} ({what}): peak {} MiB for a {input_len}-byte input (saved {})",
                            o.peak_extra >> 20,
                            path.display()
                        ));
                    } else if o.elapsed > Duration::from_secs(2) {
                        failures.push(format!("{name} case {i} ({what}): took {:?}", o.elapsed));
                    }
                }
            }
        }
        eprintln!(
            "{name:>13}: {} cases ({n_claims} huge-count headers), {n_ok} loaded, slowest {:.1} ms, peak {:.1} MiB",
            per_reader.max(n_claims),
            slowest.as_secs_f64() * 1e3,
            peak as f64 / (1 << 20) as f64
        );
    }
    report(&failures, total, start);
    assert!(failures.is_empty(), "{} failing cases", failures.len());
}

fn hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

fn report(failures: &[String], total: usize, start: Instant) {
    fuzz_common::report(&format!("fuzz_readers: {total} cases"), start, failures, 40);
}
