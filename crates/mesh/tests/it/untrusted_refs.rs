//! Hostile references in mesh files: every file a mesh names must stay in its folder, be a
//! regular file and be read only as far as needed. Each test writes the hostile file.
//! Where an outside file is involved, its access time shows whether it was read at all
//! ([`ReadWatch`]), and it is a decodable image of a colour no other file here has: if
//! it had been decoded, the mesh would carry it as its texture (and the same load with
//! `allow_external_refs` shows that it would).

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::fuzz_common::ReadWatch;
use stablescore_mesh::io::{self, LoadOptions, base64};
use stablescore_mesh::{Mesh, MeshErrorKind};

/// The outside image's colour.
const SECRET: [u8; 4] = [201, 7, 99, 255];

/// Positions (3 x vec3 f32), u16 indices (padded to 44) and TEXCOORD_0 (3 x vec2).
fn triangle_blob() -> Vec<u8> {
    let mut b = Vec::new();
    for x in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        b.extend_from_slice(&x.to_le_bytes());
    }
    for i in [0u16, 1, 2, 0] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    for x in [0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0] {
        b.extend_from_slice(&x.to_le_bytes());
    }
    b
}

/// A textured triangle: buffer at `buffer_uri`, base-colour image at `image_uri`.
fn gltf(buffer_uri: &str, image_uri: &str) -> String {
    format!(
        r#"{{"asset": {{"version": "2.0"}},
        "buffers": [{{"byteLength": 68, "uri": "{buffer_uri}"}}],
        "bufferViews": [
            {{"buffer": 0, "byteOffset": 0, "byteLength": 36}},
            {{"buffer": 0, "byteOffset": 36, "byteLength": 6}},
            {{"buffer": 0, "byteOffset": 44, "byteLength": 24}}],
        "accessors": [
            {{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}},
            {{"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}},
            {{"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC2"}}],
        "images": [{{"uri": "{image_uri}"}}],
        "textures": [{{"source": 0}}],
        "materials": [{{"pbrMetallicRoughness": {{"baseColorTexture": {{"index": 0}}}}}}],
        "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0, "TEXCOORD_0": 2}},
            "indices": 1, "material": 0}}]}}],
        "nodes": [{{"mesh": 0}}]}}"#
    )
}

fn png(color: [u8; 4]) -> Vec<u8> {
    let img = image::RgbaImage::from_pixel(4, 4, image::Rgba(color));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// `root/asset/` (the mesh's folder) and `root/private/secret.png` beside it.
struct Layout {
    _tmp: tempfile::TempDir,
    asset: PathBuf,
    secret: PathBuf,
    watch: ReadWatch,
}

fn layout() -> Layout {
    let tmp = tempfile::tempdir().unwrap();
    let asset = tmp.path().join("asset");
    let private = tmp.path().join("private");
    std::fs::create_dir_all(&asset).unwrap();
    std::fs::create_dir_all(&private).unwrap();
    std::fs::write(asset.join("tri.bin"), triangle_blob()).unwrap();
    std::fs::write(asset.join("inside.png"), png([10, 200, 30, 255])).unwrap();
    let secret = private.join("secret.png");
    std::fs::write(&secret, png(SECRET)).unwrap();
    Layout {
        _tmp: tmp,
        asset,
        watch: ReadWatch::new(&secret),
        secret,
    }
}

/// Loads `path` on another thread and fails if it does not return within 20 s (a read
/// of a device or FIFO would not).
fn load_promptly(
    path: &Path,
    opts: LoadOptions,
) -> stablescore_mesh::error::Result<(Mesh, Vec<String>)> {
    let (tx, rx) = mpsc::channel();
    let p = path.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(io::load_with_options(&p, &opts));
    });
    let t = Instant::now();
    let r = rx
        .recv_timeout(Duration::from_secs(20))
        .unwrap_or_else(|_| panic!("loading {} did not return", path.display()));
    assert!(t.elapsed() < Duration::from_secs(20));
    r
}

fn texture_color(m: &Mesh) -> Option<[u8; 4]> {
    m.texture.as_ref().map(|t| t.get_pixel(0, 0).0)
}

/// A refused image: the outside file is not read, the mesh loads without a texture, and
/// one warning names the mesh, the reference and the reason.
fn assert_image_refused(l: &Layout, path: &Path, reference: &str, reason: &str) {
    l.watch.arm();
    let (m, warnings) = load_promptly(path, LoadOptions::default()).unwrap();
    assert!(
        !l.watch.was_read(),
        "{reference}: the outside file was read"
    );
    assert_eq!(texture_color(&m), None, "{reference}: texture was read");
    let w = warnings.join("\n");
    assert!(
        w.contains(&path.display().to_string()) && w.contains(reference) && w.contains(reason),
        "{reference}: warning {w:?} should name the mesh, the reference and '{reason}'"
    );
}

#[test]
fn gltf_image_outside_the_folder_is_refused_and_read_only_when_allowed() {
    let l = layout();
    let secret = l.secret.display().to_string();
    let cases = [
        (secret.clone(), "absolute path"),
        ("../private/secret.png".to_string(), "climbs above"),
        ("%2e%2e/private/secret.png".to_string(), "climbs above"),
        ("%2E%2E%2Fprivate%2Fsecret.png".to_string(), "climbs above"),
        ("sub/../../private/secret.png".to_string(), "climbs above"),
        (format!("file://{secret}"), "URI"),
    ];
    for (k, (uri, reason)) in cases.iter().enumerate() {
        let path = l.asset.join(format!("hostile_{k}.gltf"));
        std::fs::write(&path, gltf("tri.bin", uri)).unwrap();
        assert_image_refused(&l, &path, uri, reason);
    }
    // The setup would detect a read: with the opt-in the same relative files are read.
    for uri in [
        "../private/secret.png",
        "%2e%2e/private/secret.png",
        &secret,
    ] {
        let path = l.asset.join("allowed.gltf");
        std::fs::write(&path, gltf("tri.bin", uri)).unwrap();
        let opts = LoadOptions {
            allow_external_refs: true,
        };
        let (m, _) = load_promptly(&path, opts).unwrap();
        assert_eq!(texture_color(&m), Some(SECRET), "{uri}");
    }
    // A texture inside the folder is read as before (also through `sub/..`).
    let path = l.asset.join("fine.gltf");
    std::fs::write(&path, gltf("tri.bin", "sub/../inside.png")).unwrap();
    let (m, warnings) = load_promptly(&path, LoadOptions::default()).unwrap();
    assert_eq!(texture_color(&m), Some([10, 200, 30, 255]), "{warnings:?}");
}

#[cfg(unix)]
#[test]
fn symlinks_that_leave_the_folder_are_refused_and_inside_ones_followed() {
    let l = layout();
    std::os::unix::fs::symlink(&l.secret, l.asset.join("link.png")).unwrap();
    std::os::unix::fs::symlink(l.secret.parent().unwrap(), l.asset.join("linkdir")).unwrap();
    std::os::unix::fs::symlink(l.asset.join("inside.png"), l.asset.join("ok.png")).unwrap();
    for uri in ["link.png", "linkdir/secret.png"] {
        let path = l.asset.join("sym.gltf");
        std::fs::write(&path, gltf("tri.bin", uri)).unwrap();
        assert_image_refused(&l, &path, uri, "outside the mesh's folder");
    }
    let path = l.asset.join("ok.gltf");
    std::fs::write(&path, gltf("tri.bin", "ok.png")).unwrap();
    let (m, _) = load_promptly(&path, LoadOptions::default()).unwrap();
    assert_eq!(texture_color(&m), Some([10, 200, 30, 255]));
}

#[test]
fn a_buffer_outside_the_folder_is_an_error_naming_the_reference() {
    let l = layout();
    std::fs::copy(l.asset.join("tri.bin"), l.secret.with_file_name("tri.bin")).unwrap();
    let watch = ReadWatch::new(&l.secret.with_file_name("tri.bin"));
    for uri in [
        "/dev/zero",
        "../../../../../../../../dev/zero",
        "%2e%2e/private/tri.bin",
        "C:\\\\Windows\\\\tri.bin",
        "\\\\\\\\server\\\\share\\\\tri.bin",
    ] {
        let path = l.asset.join("buffer.gltf");
        std::fs::write(&path, gltf(uri, "inside.png")).unwrap();
        let err = load_promptly(&path, LoadOptions::default()).unwrap_err();
        assert!(!watch.was_read(), "{uri}: the outside buffer was read");
        let msg = err.to_string();
        assert!(matches!(err.kind, MeshErrorKind::Io(_)), "{msg}");
        assert!(
            msg.contains("buffer.gltf") && msg.contains("refused"),
            "{msg}"
        );
    }
}

#[cfg(unix)]
#[test]
fn devices_fifos_and_folders_are_never_opened_even_when_allowed() {
    let l = layout();
    let allow = LoadOptions {
        allow_external_refs: true,
    };
    // /dev/zero as buffer and image: refused at once (it would read without end).
    let path = l.asset.join("zero.gltf");
    std::fs::write(&path, gltf("/dev/zero", "inside.png")).unwrap();
    let err = load_promptly(&path, allow).unwrap_err().to_string();
    assert!(
        err.contains("not a regular file") && err.contains("device"),
        "{err}"
    );
    std::fs::write(&path, gltf("tri.bin", "/dev/zero")).unwrap();
    let (m, w) = load_promptly(&path, allow).unwrap();
    assert!(
        m.texture.is_none() && w.join(" ").contains("not a regular file"),
        "{w:?}"
    );
    // A FIFO (opening it would block until a writer comes) and a directory.
    let fifo = l.asset.join("pipe.png");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.map(|s| s.success()).unwrap_or(false) {
        std::fs::write(&path, gltf("tri.bin", "pipe.png")).unwrap();
        assert_image_refused(&l, &path, "pipe.png", "FIFO");
        std::fs::write(&path, gltf("pipe.png", "inside.png")).unwrap();
        let err = load_promptly(&path, LoadOptions::default()).unwrap_err();
        assert!(err.to_string().contains("FIFO"), "{err}");
        // The mesh file itself.
        let obj_fifo = l.asset.join("mesh.obj");
        std::process::Command::new("mkfifo")
            .arg(&obj_fifo)
            .status()
            .unwrap();
        let err = load_promptly(&obj_fifo, LoadOptions::default()).unwrap_err();
        assert!(err.to_string().contains("not a regular file"), "{err}");
    }
    std::fs::create_dir_all(l.asset.join("dir.png")).unwrap();
    std::fs::write(&path, gltf("tri.bin", "dir.png")).unwrap();
    assert_image_refused(&l, &path, "dir.png", "directory");
    // A mesh path that is a device.
    std::os::unix::fs::symlink("/dev/zero", l.asset.join("zero.obj")).unwrap();
    let err = load_promptly(&l.asset.join("zero.obj"), allow).unwrap_err();
    assert!(err.to_string().contains("not a regular file"), "{err}");
}

#[test]
fn an_external_buffer_is_read_up_to_its_byte_length_only() {
    let l = layout();
    // 68 bytes of triangle followed by a 64 GiB hole (8 GiB where the file system cannot
    // hold that): reading it whole would exhaust the memory and abort the test; only
    // byteLength (68) is read.
    let big = l.asset.join("big.bin");
    std::fs::write(&big, triangle_blob()).unwrap();
    let file = std::fs::OpenOptions::new().write(true).open(&big).unwrap();
    if file.set_len(64 << 30).is_err() {
        file.set_len(8 << 30).unwrap();
    }
    drop(file);
    let path = l.asset.join("big.gltf");
    std::fs::write(&path, gltf("big.bin", "inside.png")).unwrap();
    let (m, _) = load_promptly(&path, LoadOptions::default()).unwrap();
    assert_eq!(m.f.len(), 1);
    // Shorter than byteLength: truncated, as before.
    std::fs::write(&big, &triangle_blob()[..50]).unwrap();
    let err = load_promptly(&path, LoadOptions::default()).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Truncated(_)), "{err}");
    // A byteLength over the cap is refused before anything is read.
    let huge = gltf("big.bin", "inside.png")
        .replace("\"byteLength\": 68", "\"byteLength\": 99999999999999");
    std::fs::write(&path, huge).unwrap();
    let err = load_promptly(&path, LoadOptions::default()).unwrap_err();
    assert!(err.to_string().contains("more than"), "{err}");
}

/// An OBJ triangle with UVs, naming `mtllib`.
fn obj(mtllib: &str) -> String {
    format!(
        "mtllib {mtllib}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n"
    )
}

#[test]
fn obj_material_libraries_and_textures_stay_in_the_folder() {
    let l = layout();
    let private = l.secret.parent().unwrap().to_path_buf();
    std::fs::write(private.join("evil.mtl"), "newmtl m\nmap_Kd secret.png\n").unwrap();
    // mtllib leaving the folder: absolute and traversal.
    for lib in [
        private.join("evil.mtl").display().to_string(),
        "../private/evil.mtl".to_string(),
    ] {
        let path = l.asset.join("lib.obj");
        std::fs::write(&path, obj(&lib)).unwrap();
        assert_image_refused(&l, &path, &lib, "cannot be used");
        let (_, w) = load_promptly(&path, LoadOptions::default()).unwrap();
        assert!(w.join(" ").contains("material library"), "{w:?}");
    }
    // map_Kd leaving the folder (absolute, traversal, Windows absolute).
    for map in [
        l.secret.display().to_string(),
        "../private/secret.png".to_string(),
        "C:\\textures\\secret.png".to_string(),
    ] {
        std::fs::write(l.asset.join("m.mtl"), format!("newmtl m\nmap_Kd {map}\n")).unwrap();
        let path = l.asset.join("tex.obj");
        std::fs::write(&path, obj("m.mtl")).unwrap();
        assert_image_refused(&l, &path, "secret.png", "loaded without a texture");
    }
    // An exporter's absolute path whose file sits beside the OBJ is found there.
    std::fs::copy(l.asset.join("inside.png"), l.asset.join("beside.png")).unwrap();
    std::fs::write(
        l.asset.join("m.mtl"),
        "newmtl m\nmap_Kd /home/artist/tex/beside.png\n",
    )
    .unwrap();
    let path = l.asset.join("tex.obj");
    let (m, _) = load_promptly(&path, LoadOptions::default()).unwrap();
    assert_eq!(texture_color(&m), Some([10, 200, 30, 255]));
    // With the opt-in the outside library and texture are read.
    std::fs::write(&path, obj("../private/evil.mtl")).unwrap();
    let allow = LoadOptions {
        allow_external_refs: true,
    };
    let (m, _) = load_promptly(&path, allow).unwrap();
    assert_eq!(texture_color(&m), Some(SECRET));
}

#[test]
fn oversized_material_libraries_are_refused() {
    let l = layout();
    let lib = l.asset.join("huge.mtl");
    std::fs::write(&lib, "newmtl m\nmap_Kd inside.png\n").unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&lib)
        .unwrap()
        .set_len(io::untrusted::MAX_MTL_FILE_BYTES + 1)
        .unwrap();
    let path = l.asset.join("huge.obj");
    std::fs::write(&path, obj("huge.mtl")).unwrap();
    let (m, w) = load_promptly(&path, LoadOptions::default()).unwrap();
    assert!(m.texture.is_none());
    assert!(w.join(" ").contains("more than"), "{w:?}");
}

#[test]
fn data_uris_and_glb_chunks_are_unaffected() {
    let blob = triangle_blob();
    let doc = gltf(
        &format!(
            "data:application/octet-stream;base64,{}",
            base64::encode(&blob)
        ),
        &format!(
            "data:image/png;base64,{}",
            base64::encode(&png([1, 2, 3, 255]))
        ),
    );
    let m = io::parse_gltf(doc.as_bytes(), None).unwrap();
    assert_eq!(texture_color(&m), Some([1, 2, 3, 255]));
}
