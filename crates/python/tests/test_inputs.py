"""Every form a mesh can be given in, and the array conversions."""

import pathlib

import numpy as np
import pytest

import stablescore as ss

FAST = dict(guidance="none", iters=30, progress=False)


class Duck:
    """Any object with .vertices and .faces (what trimesh.Trimesh offers)."""

    def __init__(self, v, f):
        self.vertices, self.faces = v, f


def test_load_mesh_gives_arrays_of_the_documented_dtypes(pair_files, pair):
    m = ss.load_mesh(pair_files / "source.obj")
    (v, f), _ = pair
    assert m.vertices.dtype == np.float64 and m.vertices.shape == v.shape
    assert m.faces.dtype == np.int64 and m.faces.shape == f.shape
    np.testing.assert_allclose(m.vertices, v, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m.faces, f)
    assert m.uv is None and m.uv_faces is None and m.texture is None
    assert len(m) == len(v)
    assert m.area > 0
    assert "source.obj" in repr(m)


def test_every_mesh_form_gives_the_same_registration(pair_files, pair):
    (sv, sf), (tv, tf) = pair
    src, tgt = pair_files / "source.obj", pair_files / "target.obj"
    forms = {
        "str": (str(src), str(tgt)),
        "pathlib": (pathlib.Path(src), pathlib.Path(tgt)),
        "Mesh": (ss.load_mesh(src), ss.load_mesh(tgt)),
        "tuple": ((sv, sf), (tv, tf)),
        "Mesh(arrays)": (ss.Mesh(sv, sf), ss.Mesh(tv, tf)),
        "duck": (Duck(sv, sf), Duck(tv, tf)),
    }
    results = {k: ss.register(s, t, **FAST).registered_vertices for k, (s, t) in forms.items()}
    ref = results["tuple"]
    assert np.isfinite(ref).all() and ref.shape == sv.shape
    for k, r in results.items():
        # The OBJ files carry 17 significant digits: the same doubles.
        np.testing.assert_array_equal(r, ref, err_msg=k)


def test_safe_conversions_are_made_float32_int32_and_strided(pair):
    (sv, sf), (tv, tf) = pair
    ref = ss.register((sv, sf), (tv, tf), **FAST).registered_vertices
    wide = np.zeros((len(sv), 6))
    wide[:, ::2] = sv  # a strided view: not contiguous
    assert not wide[:, ::2].flags["C_CONTIGUOUS"]
    got = ss.register((wide[:, ::2], np.asfortranarray(sf)), (tv, tf.astype(np.int32)), **FAST)
    np.testing.assert_array_equal(got.registered_vertices, ref)
    f32 = ss.register((sv.astype(np.float32), sf.astype(np.uint32)), (tv, tf), **FAST)
    # float32 input is rounded once: close, not equal.
    assert np.abs(f32.registered_vertices - ref).max() < 1e-3


def test_a_round_trip_through_trimesh(pair, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    (sv, sf), (tv, tf) = pair
    src = trimesh.Trimesh(sv, sf, process=False)
    tgt = trimesh.Trimesh(tv, tf, process=False)
    reg = ss.register(src, tgt, **FAST)
    out = trimesh.Trimesh(reg.registered_vertices, reg.registered.faces, process=False)
    assert out.vertices.shape == sv.shape
    ss.Mesh(out.vertices, out.faces).save(tmp_path / "registered.ply")
    back = trimesh.load(tmp_path / "registered.ply", process=False)
    np.testing.assert_allclose(back.vertices, reg.registered_vertices, atol=1e-6)
