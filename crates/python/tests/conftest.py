"""Shared pieces of the stablescore Python tests: a small pair of meshes (a closed
cylinder and a bent, stretched copy, the identity as ground truth, as the CLI tests use),
and the CLI binary to compare with."""

import os
import pathlib
import subprocess

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[3]


def cylinder(nu=24, nv=12, height=2.0, radius=0.3):
    """A closed cylinder along +Y: (vertices, faces) arrays."""
    v = []
    for j in range(nv + 1):
        for i in range(nu):
            a = 2 * np.pi * i / nu
            v.append([radius * np.cos(a), height * j / nv, radius * np.sin(a)])
    f = []
    for j in range(nv):
        for i in range(nu):
            a, b = j * nu + i, j * nu + (i + 1) % nu
            f += [[a, b, b + nu], [a, b + nu, a + nu]]
    bottom, top = len(v), len(v) + 1
    v += [[0, 0, 0], [0, height, 0]]
    for i in range(nu):
        f.append([bottom, (i + 1) % nu, i])
        f.append([top, nv * nu + i, nv * nu + (i + 1) % nu])
    return np.array(v, dtype=np.float64), np.array(f, dtype=np.int64)


def bend(v):
    """The target: bent sideways along its height and stretched."""
    t = v.copy()
    t[:, 0] += 0.25 * t[:, 1] ** 2
    t[:, 1] *= 1.1
    return t


def write_obj(path, v, f):
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="session")
def pair():
    v, f = cylinder()
    return (v, f), (bend(v), f)


@pytest.fixture(scope="session")
def pair_files(tmp_path_factory, pair):
    d = tmp_path_factory.mktemp("pair")
    (sv, sf), (tv, tf) = pair
    write_obj(d / "source.obj", sv, sf)
    write_obj(d / "target.obj", tv, tf)
    (d / "gt.txt").write_text("".join(f"{i}\n" for i in range(len(sv))))
    return d


@pytest.fixture(scope="session")
def cli():
    """The stablescore binary of this checkout (STABLESCORE_BIN, or target/release)."""
    path = pathlib.Path(os.environ.get("STABLESCORE_BIN", REPO / "target/release/stablescore"))
    if not path.is_file():
        pytest.fail(f"no CLI binary at {path}: run `cargo build --release` first")

    def run(*args):
        done = subprocess.run([str(path), *map(str, args)], capture_output=True, text=True)
        return done

    return run
