//! Asset extraction from the cached wheel into a fresh cache directory (no network: the wheel
//! is linked from the main cache, which `ensure_assets` fills once).

use stablescore_data_gen::assets::{WHEEL_NAME, ensure_assets, ensure_assets_in};

#[test]
fn extraction_is_complete_idempotent_and_concurrent_safe() {
    let main = ensure_assets().expect("assets");
    let wheel = main.cache.join(WHEEL_NAME);
    if !wheel.exists() {
        // Assets came from STABLESCORE_ANNY_WHEEL elsewhere; nothing to link.
        eprintln!("no cached wheel at {}; skipping", wheel.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let local = dir.path().join(WHEEL_NAME);
    if std::fs::hard_link(&wheel, &local).is_err() {
        std::fs::copy(&wheel, &local).unwrap();
    }
    // Two extractions racing on the same empty cache both succeed.
    let d = dir.path().to_path_buf();
    let d2 = d.clone();
    let t = std::thread::spawn(move || ensure_assets_in(&d2).map(|p| p.mpfb2));
    let a = ensure_assets_in(&d).unwrap();
    let b = t.join().unwrap().unwrap();
    assert_eq!(a.mpfb2, b);
    assert!(a.base_obj().exists());
    assert!(a.rig("default").exists() && a.weights("mixamo").exists());
    assert!(
        a.targets()
            .join("macrodetails/universal-male-old-maxmuscle-maxweight.target.gz")
            .exists()
    );
    assert!(a.topology.join("notoes.obj").exists());
    assert!(
        !a.mpfb2.join("textures").exists(),
        "textures are not extracted"
    );
    // No temporary folders left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Idempotent and fast once the marker exists.
    let t0 = std::time::Instant::now();
    ensure_assets_in(&d).unwrap();
    assert!(t0.elapsed().as_millis() < 100);
}

#[test]
fn corrupt_wheel_is_rejected_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join(WHEEL_NAME), b"garbage").unwrap();
    let e = ensure_assets_in(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("SHA-256 mismatch") && e.contains(WHEEL_NAME),
        "{e}"
    );
}
