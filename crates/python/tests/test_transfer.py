"""The transfers on the files a registration saved."""

import numpy as np

import stablescore as ss


def write_colored_ply(path, v, f, rgb):
    head = [
        "ply", "format ascii 1.0", f"element vertex {len(v)}",
        "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue",
        f"element face {len(f)}", "property list uchar int vertex_indices", "end_header",
    ]
    rows = [f"{x} {y} {z} {r} {g} {b}" for (x, y, z), (r, g, b) in zip(v, rgb)]
    rows += [f"3 {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(head + rows) + "\n")


def test_vertex_colours_go_through_the_map_and_retopo_reports(pair, pair_files, tmp_path):
    (sv, sf), (tv, tf) = pair
    # The target coloured by height: red at the bottom, blue at the top.
    h = (tv[:, 1] - tv[:, 1].min()) / np.ptp(tv[:, 1])
    rgb = np.stack([255 * (1 - h), np.zeros_like(h), 255 * h], axis=1).astype(int)
    write_colored_ply(tmp_path / "target.ply", tv, tf, rgb)
    reg = ss.register(pair_files / "source.obj", tmp_path / "target.ply", guidance="none", iters=60, progress=False)
    reg.save(tmp_path / "reg")
    out = ss.transfer_texture(
        pair_files / "source.obj", tmp_path / "target.ply", tmp_path / "reg" / "correspondence.txt",
        tmp_path / "tex", vertex_colors=True,
    )
    assert out["vertex_colors"] is True
    colored = [p for p in out["files"] if p.endswith(".ply")]
    assert colored, out["files"]
    # The colour follows height: the bottom ring of the source came out red, the top blue.
    got = ss.load_mesh(colored[0]).colors
    assert got is not None and got.shape == (len(sv), 3)
    bottom, top = slice(0, 24), slice(12 * 24, 13 * 24)
    assert (got[bottom, 0] > got[bottom, 2]).all(), got[bottom]
    assert (got[top, 2] > got[top, 0]).all(), got[top]
    report = ss.retopo(tmp_path / "reg" / "registered.obj", pair_files / "source.obj", tmp_path / "target.ply", tmp_path / "retopo")
    assert report["n_vertices"] == len(sv)
    assert all(__import__("os").path.isfile(p) for p in report["files"])
