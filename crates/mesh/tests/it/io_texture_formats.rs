//! Textures in the formats exporters write (PNG, JPEG, WebP, BMP, TGA) load through
//! OBJ `map_Kd` and glTF/GLB base colour; a texture that cannot be used is a warning
//! naming the file, and the geometry still loads.

use std::path::Path;

use glam::{DVec3, Vec2};
use image::{ImageFormat, RgbaImage};
use stablescore_mesh::{Mesh, io};

/// Flat 8x8 blocks of distinct colours (JPEG keeps flat blocks within a few levels).
fn blocks(size: u32) -> RgbaImage {
    RgbaImage::from_fn(size, size, |x, y| {
        let (bx, by) = (x / 8, y / 8);
        image::Rgba([
            (40 + 50 * (bx % 4)) as u8,
            (30 + 60 * (by % 4)) as u8,
            if (bx + by) % 2 == 0 { 200 } else { 60 },
            255,
        ])
    })
}

fn encode(img: &RgbaImage, format: ImageFormat) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    match format {
        // JPEG has no alpha.
        ImageFormat::Jpeg => image::DynamicImage::ImageRgba8(img.clone())
            .to_rgb8()
            .write_to(&mut out, format)
            .unwrap(),
        _ => img.write_to(&mut out, format).unwrap(),
    }
    out.into_inner()
}

fn max_channel_diff(a: &RgbaImage, b: &RgbaImage) -> u8 {
    a.pixels()
        .zip(b.pixels())
        .flat_map(|(p, q)| (0..3).map(move |k| p.0[k].abs_diff(q.0[k])))
        .max()
        .unwrap_or(255)
}

/// A unit quad in z = 0 with UVs = xy.
fn quad() -> Mesh {
    let v = vec![
        DVec3::new(0.0, 0.0, 0.0),
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(1.0, 1.0, 0.0),
        DVec3::new(0.0, 1.0, 0.0),
    ];
    let f = vec![[0, 1, 2], [0, 2, 3]];
    Mesh {
        uv: Some(
            v.iter()
                .map(|p| Vec2::new(p.x as f32, p.y as f32))
                .collect(),
        ),
        f_uv: Some(f.clone()),
        ..Mesh::new(v, f)
    }
}

/// Write `quad()` as OBJ + MTL whose `map_Kd` is `texture_name`.
fn write_obj_with_texture(dir: &Path, texture_name: &str) -> std::path::PathBuf {
    let obj = dir.join("mesh.obj");
    std::fs::write(&obj, io::obj_to_string(&quad(), Some("mesh.mtl"))).unwrap();
    std::fs::write(
        dir.join("mesh.mtl"),
        format!("newmtl material0\nKd 1 1 1\nmap_Kd {texture_name}\n"),
    )
    .unwrap();
    obj
}

#[test]
fn obj_map_kd_in_every_supported_format() {
    let img = blocks(32);
    for (format, ext, tolerance) in [
        (ImageFormat::Png, "png", 0),
        (ImageFormat::Jpeg, "jpg", 24),
        (ImageFormat::WebP, "webp", 0),
        (ImageFormat::Bmp, "bmp", 0),
        (ImageFormat::Tga, "tga", 0),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let name = format!("tex.{ext}");
        std::fs::write(dir.path().join(&name), encode(&img, format)).unwrap();
        let obj = write_obj_with_texture(dir.path(), &name);
        let (mesh, warnings) = io::load_with_warnings(&obj).unwrap();
        assert!(warnings.is_empty(), "{ext}: {warnings:?}");
        let tex = mesh
            .texture
            .as_ref()
            .unwrap_or_else(|| panic!("{ext}: texture not loaded"));
        assert_eq!(tex.dimensions(), (32, 32), "{ext}");
        let d = max_channel_diff(tex, &img);
        assert!(d <= tolerance, "{ext}: texels differ by up to {d}");
    }
}

/// A GLB of `quad()` whose base-colour image is `image_bytes` in a buffer view.
fn glb_with_image(image_bytes: &[u8], mime: &str) -> Vec<u8> {
    let mut bin = Vec::new();
    let mesh = quad();
    for p in &mesh.v {
        for c in [p.x, p.y, p.z] {
            bin.extend_from_slice(&(c as f32).to_le_bytes());
        }
    }
    let uv_offset = bin.len();
    for t in mesh.uv.as_ref().unwrap() {
        // glTF v points down the image.
        bin.extend_from_slice(&t.x.to_le_bytes());
        bin.extend_from_slice(&(1.0 - t.y).to_le_bytes());
    }
    let index_offset = bin.len();
    for tri in &mesh.f {
        for &i in tri {
            bin.extend_from_slice(&(i as u16).to_le_bytes());
        }
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let image_offset = bin.len();
    bin.extend_from_slice(image_bytes);
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"TEXCOORD_0":1}},"indices":2,"material":0}}]}}],
"materials":[{{"pbrMetallicRoughness":{{"baseColorTexture":{{"index":0}}}}}}],
"textures":[{{"source":0}}],
"images":[{{"bufferView":3,"mimeType":"{mime}"}}],
"accessors":[
 {{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
 {{"bufferView":1,"componentType":5126,"count":4,"type":"VEC2"}},
 {{"bufferView":2,"componentType":5123,"count":6,"type":"SCALAR"}}],
"bufferViews":[
 {{"buffer":0,"byteOffset":0,"byteLength":{uv_offset}}},
 {{"buffer":0,"byteOffset":{uv_offset},"byteLength":{}}},
 {{"buffer":0,"byteOffset":{index_offset},"byteLength":12}},
 {{"buffer":0,"byteOffset":{image_offset},"byteLength":{}}}],
"buffers":[{{"byteLength":{}}}]}}"#,
        index_offset - uv_offset,
        image_bytes.len(),
        bin.len()
    );
    crate::common::glb(json, &bin)
}

#[test]
fn glb_with_a_jpeg_base_colour_loads_its_texture() {
    let img = blocks(32);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("jpeg.glb");
    std::fs::write(
        &path,
        glb_with_image(&encode(&img, ImageFormat::Jpeg), "image/jpeg"),
    )
    .unwrap();
    let (mesh, warnings) = io::load_with_warnings(&path).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(mesh.f.len(), 2);
    let tex = mesh.texture.as_ref().expect("JPEG base colour not loaded");
    assert_eq!(tex.dimensions(), (32, 32));
    let d = max_channel_diff(tex, &img);
    assert!(d <= 24, "texels differ by up to {d}");
    // The UVs map texel rows the OBJ way (v up): the corner (0, 1) is image row 0.
    let uv = mesh.uv.as_ref().unwrap();
    assert!(
        uv.iter()
            .any(|t| (t.y - 1.0).abs() < 1e-6 && t.x.abs() < 1e-6)
    );
}

/// Loads an OBJ (in a new folder) whose material names the texture `name` holding
/// `bytes`, which cannot be used: no texture, and one warning, naming the file. Returns
/// the folder, the OBJ, the mesh and the warning.
fn load_with_texture_file(
    name: &str,
    bytes: &[u8],
) -> (tempfile::TempDir, std::path::PathBuf, Mesh, String) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join(name), bytes).unwrap();
    let obj = write_obj_with_texture(dir.path(), name);
    let (mesh, warnings) = io::load_with_warnings(&obj).unwrap();
    assert!(mesh.texture.is_none());
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(warnings[0].contains(name), "{}", warnings[0]);
    let warning = warnings[0].clone();
    (dir, obj, mesh, warning)
}

#[test]
fn corrupt_or_missing_textures_warn_and_keep_the_geometry() {
    // A file named .jpg holding garbage.
    let (_dir, obj, mesh, warning) =
        load_with_texture_file("broken.jpg", b"\xff\xd8\xff\xe0 not really a jpeg");
    assert_eq!(mesh.f.len(), 2);
    assert!(mesh.uv.is_some());
    assert!(warning.contains("cannot be decoded"), "{warning}");
    assert!(warning.contains("mesh.obj"), "{warning}");
    // `load` prints it and succeeds.
    assert!(io::load(&obj).unwrap().texture.is_none());

    // An unsupported format (GIF is not built in).
    load_with_texture_file("t.gif", b"GIF89a\x01\x00\x01\x00\x00\x00\x00;");

    // A missing texture file and a missing material library.
    let dir = tempfile::tempdir().unwrap();
    let obj = write_obj_with_texture(dir.path(), "nowhere.png");
    let (mesh, warnings) = io::load_with_warnings(&obj).unwrap();
    assert!(mesh.texture.is_none());
    assert!(
        warnings.len() == 1 && warnings[0].contains("nowhere.png"),
        "{warnings:?}"
    );
    std::fs::remove_file(dir.path().join("mesh.mtl")).unwrap();
    let (mesh, warnings) = io::load_with_warnings(&obj).unwrap();
    assert_eq!(mesh.f.len(), 2);
    assert!(
        warnings.len() == 1 && warnings[0].contains("mesh.mtl"),
        "{warnings:?}"
    );

    // A GLB whose JPEG is corrupt.
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("bad.glb");
    let mut jpeg = encode(&blocks(32), ImageFormat::Jpeg);
    jpeg.truncate(40);
    std::fs::write(&glb, glb_with_image(&jpeg, "image/jpeg")).unwrap();
    let (mesh, warnings) = io::load_with_warnings(&glb).unwrap();
    assert_eq!(mesh.f.len(), 2);
    assert!(mesh.texture.is_none());
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].contains("bad.glb") && warnings[0].contains("image 0"),
        "{}",
        warnings[0]
    );

    // A texture file whose header claims a huge image is refused, not allocated.
    let mut bmp = encode(&blocks(8), ImageFormat::Bmp);
    bmp[18..22].copy_from_slice(&1_000_000i32.to_le_bytes()); // width
    bmp[22..26].copy_from_slice(&1_000_000i32.to_le_bytes()); // height
    load_with_texture_file("huge.bmp", &bmp);
}
