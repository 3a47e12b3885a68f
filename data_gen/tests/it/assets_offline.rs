//! The offline set-up path: `STABLESCORE_ANNY_WHEEL=/path/to/anny-0.6.2-py3-none-any.whl`
//! fills an empty cache from that wheel (hash-checked, unzipped) without calling pip.
//!
//! The checks run in a child process of this test binary (environment variables are
//! process-wide), with `PATH` emptied so that no `pip`, `pip3` or `python` can be found:
//! if the loader fell back to pip, it would fail. Skips, saying why, when no wheel is
//! cached (`~/.cache/stablescore/anny-0.6.2-py3-none-any.whl` or `$STABLESCORE_CACHE`).

use std::path::PathBuf;
use std::process::Command;

use stablescore_data_gen::TemplateModel;
use stablescore_data_gen::assets::{WHEEL_NAME, cache_dir, ensure_assets};

const CHILD: &str = "STABLESCORE_OFFLINE_TEST_CHILD";

/// The cached wheel, if any: where `ensure_assets` keeps it, or the variable's own wheel.
fn cached_wheel() -> Option<PathBuf> {
    let p = cache_dir().join(WHEEL_NAME);
    if p.exists() {
        return Some(p);
    }
    std::env::var_os("STABLESCORE_ANNY_WHEEL")
        .map(PathBuf::from)
        .filter(|p| p.exists())
}

fn run_child(test: &str, cache: &std::path::Path, wheel: &std::path::Path) -> std::process::Output {
    // The test's full name inside this binary (its module path without the crate).
    let module = module_path!().split_once("::").map_or("", |(_, m)| m);
    let test = if module.is_empty() {
        test.to_string()
    } else {
        format!("{module}::{test}")
    };
    Command::new(std::env::current_exe().expect("test binary"))
        .args(["--exact", &test, "--nocapture", "--test-threads", "1"])
        .env(CHILD, "1")
        .env("STABLESCORE_CACHE", cache)
        .env("STABLESCORE_ANNY_WHEEL", wheel)
        .env("PATH", "")
        .output()
        .expect("run the test binary")
}

#[test]
fn a_wheel_given_by_path_fills_an_empty_cache_without_pip() {
    if std::env::var_os(CHILD).is_some() {
        return; // the parent's checks, not the child's
    }
    let Some(wheel) = cached_wheel() else {
        eprintln!(
            "SKIPPED: no cached wheel at {} (run `cargo run --release -- demo` once, or \
             `pip download --no-deps anny==0.6.2 -d DIR`, then set STABLESCORE_ANNY_WHEEL)",
            cache_dir().join(WHEEL_NAME).display()
        );
        return;
    };
    let cache = tempfile::tempdir().expect("temp dir");
    let out = run_child(
        "child_loads_the_template_from_the_wheel",
        cache.path(),
        &wheel,
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "child failed:\n{stdout}\n{stderr}");
    // The child really ran its checks (not filtered out).
    assert!(stdout.contains("1 passed"), "{stdout}");
    assert!(
        stderr.contains("offline child: template with"),
        "child did not load the template:\n{stderr}"
    );
    // The cache holds the extracted assets but no downloaded wheel (used in place).
    assert!(cache.path().join("anny-0.6.2/.complete").exists());
    assert!(!cache.path().join(WHEEL_NAME).exists());

    // A wrong file given by path is refused by its hash, naming it, still without pip.
    let bad_dir = tempfile::tempdir().expect("temp dir");
    let bad = bad_dir.path().join(WHEEL_NAME);
    std::fs::write(&bad, b"not a wheel").expect("write");
    let cache = tempfile::tempdir().expect("temp dir");
    let out = run_child("child_refuses_a_bad_wheel", cache.path(), &bad);
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 passed"));
}

/// Runs only as the child of the test above.
#[test]
fn child_loads_the_template_from_the_wheel() {
    if std::env::var_os(CHILD).is_none() {
        return;
    }
    assert_eq!(std::env::var_os("PATH").unwrap_or_default(), "");
    let paths = ensure_assets().expect("assets from STABLESCORE_ANNY_WHEEL without pip");
    let model = TemplateModel::load_from(&paths).expect("template from the extracted assets");
    assert!(model.faces.len() > 10_000, "{} faces", model.faces.len());
    eprintln!(
        "offline child: template with {} body faces from {}",
        model.faces.len(),
        paths.cache.display()
    );
}

/// Runs only as the child of the test above.
#[test]
fn child_refuses_a_bad_wheel() {
    if std::env::var_os(CHILD).is_none() {
        return;
    }
    let e = ensure_assets().unwrap_err().to_string();
    assert!(
        e.contains("SHA-256 mismatch") && e.contains(WHEEL_NAME),
        "{e}"
    );
    assert!(!e.contains("pip download"), "fell back to pip: {e}");
}
