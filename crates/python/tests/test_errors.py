"""Bad input raises a clear Python exception (never a crash), with the CLI's message."""

import numpy as np
import pytest

import stablescore as ss
from conftest import write_obj

FAST = dict(guidance="none", iters=5, progress=False)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda v, f: (v[:, :2], f), r"source vertices: expected an \(n, 3\) array, got shape \(314, 2\)"),
        (lambda v, f: (v[0], f), r"source vertices: expected an \(n, 3\) array, got shape \(3,\)"),
        (lambda v, f: (v, f[:, :2]), r"source faces: expected an array of shape \(n, 3\), got shape \(624, 2\)"),
        (lambda v, f: (v.astype(str), f), r"source vertices: expected numbers"),
        (lambda v, f: (v, f.astype(np.float64)), r"source faces: expected integer indices, got an array of dtype float64"),
        (lambda v, f: (np.where(np.arange(len(v))[:, None] == 5, np.nan, v), f), r"source: non-finite coordinate \(NaN or inf\) at vertex 5"),
        (lambda v, f: (v, np.where(np.arange(len(f))[:, None] == 3, 999, f)), r"source: face 3 refers to vertex 999, but there are only 314 vertices"),
        (lambda v, f: (v, np.where(np.arange(len(f))[:, None] == 2, -1, f)), r"source: face 2 refers to vertex -1"),
        (lambda v, f: (v, f[:0]), r"source: mesh has no faces"),
        (lambda v, f: (np.zeros_like(v), f), r"source: mesh has zero total area"),
        (lambda v, f: (v, f, f), r"source: a mesh as a tuple is \(vertices, faces\), got 3 items"),
    ],
)
def test_bad_arrays_raise_value_error(pair, make, message):
    (sv, sf), target = pair
    with pytest.raises(ValueError, match=message):
        ss.register(make(sv, sf), target, **FAST)


def test_the_messages_are_the_clis(pair, tmp_path, cli):
    (sv, sf), (tv, tf) = pair
    bad = sv.copy()
    bad[5] = np.nan
    write_obj(tmp_path / "nan.obj", bad, sf)
    write_obj(tmp_path / "target.obj", tv, tf)
    done = cli("register", tmp_path / "nan.obj", tmp_path / "target.obj", "--out", tmp_path / "o")
    assert done.returncode == 1
    assert "non-finite coordinate (NaN or inf) at vertex 5" in done.stderr, done.stderr
    with pytest.raises(ValueError) as e:
        ss.Mesh(bad, sf)
    assert "non-finite coordinate (NaN or inf) at vertex 5" in str(e.value)
    with pytest.raises(ValueError) as e:
        ss.load_mesh(tmp_path / "nan.obj")
    assert "nan.obj" in str(e.value) and "vertex 5" in str(e.value)


def test_wrong_types_raise_type_error(pair):
    _, target = pair
    with pytest.raises(TypeError, match="expected a path, a stablescore.Mesh"):
        ss.register(42, target, **FAST)
    with pytest.raises(TypeError, match="plan: expected None"):
        ss.register(target, target, plan=3, **FAST)


def test_file_errors_raise_os_error(pair, tmp_path):
    _, target = pair
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        ss.load_mesh(tmp_path / "missing.obj")
    with pytest.raises(OSError, match="not a regular file"):
        ss.register(str(tmp_path), target, **FAST)
    with pytest.raises(FileNotFoundError, match="plan"):
        ss.register(target, target, plan=tmp_path / "nope.toml", **FAST)
    with pytest.raises(FileNotFoundError, match="landmarks"):
        ss.register(target, target, landmarks=tmp_path / "nope.txt", **FAST)


def test_malformed_files_raise_value_error_naming_the_file(tmp_path, pair):
    _, target = pair
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(ValueError, match=r"bad.obj: .*vertex"):
        ss.load_mesh(tmp_path / "bad.obj")
    (tmp_path / "plan.toml").write_text("guidance = 'sideways'\n")
    with pytest.raises(ValueError, match="plan.toml"):
        ss.register(target, target, plan=tmp_path / "plan.toml", **FAST)
    with pytest.raises(ValueError, match="plan"):
        ss.Plan.from_toml("stages = 3")


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(iters=0), "iterations must be at least 1"),
        (dict(guidance="magic"), "guidance: unknown"),
        (dict(backend="cuda"), "backend: unknown"),
        (dict(backend="wgpu"), "not in the Python package"),
        (dict(orientation="sideways"), "unknown orientation"),
        (dict(up="+w"), "w"),
        (dict(views="north"), "views"),
        (dict(landmarks=np.array([[0, 1], [2, 9999]])), "target vertex 9999 is out of range"),
        (dict(landmarks=np.array([[0.5, 1.0]])), "landmarks: expected integer indices"),
        (dict(landmarks=np.array([1, 2, 3])), r"landmarks: expected an array of shape \(n, 2\)"),
    ],
)
def test_bad_options_raise_value_error(pair, kw, message):
    source, target = pair
    args = dict(FAST, **kw)
    with pytest.raises(ValueError, match=message):
        ss.register(source, target, **args)


def test_geodesic_error_refuses_mismatched_or_bad_maps(pair):
    (sv, sf), (tv, tf) = pair
    n = len(sv)
    with pytest.raises(ValueError, match="predicted points but"):
        ss.geodesic_error((tv, tf), np.arange(n - 1), np.arange(n))
    with pytest.raises(ValueError, match="out of range"):
        ss.geodesic_error((tv, tf), np.full(n, n + 5), np.arange(n))
    with pytest.raises(ValueError, match="gt: entry 0 is -1"):
        ss.geodesic_error((tv, tf), np.arange(n), np.full(n, -1))
    with pytest.raises(ValueError, match="not finite"):
        bary = np.full((n, 3), np.nan)
        ss.geodesic_error((tv, tf), (np.zeros(n, dtype=np.int64), bary), np.arange(n))
