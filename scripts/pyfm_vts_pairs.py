#!/usr/bin/env python3
"""The functional-map peer of the `.vts` tiers (docs/benchmarks.md): pyFM as
scripts/pyfm_time.py runs it (WKS, a 35 x 35 map, ZoomOut 20 to 100 by 5) on every pair of a
list, scored with the project's metric: edge-graph geodesic error on the target between the
predicted and the true vertex of every template point, / sqrt(target area), x100.

    python3 -m venv /tmp/pyfm && /tmp/pyfm/bin/pip install pyfmaps robust_laplacian
    /tmp/pyfm/bin/python scripts/pyfm_vts_pairs.py ../shared/data/smal configs/smal-test-pairs.txt

Pairs are `A B` lines of mesh names under SET (`SET/A.off`, ground truth
`SET/corres/basename(A).vts`). Outside the project's run time (benchmarks only).
"""
import os
import sys

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from pyFM.mesh import TriMesh
from pyFM.functional import FunctionalMapping


# pyFM's orientation term (0 as in scripts/pyfm_time.py; PYFM_W_ORIENT=0.1 penalises
# orientation-reversing maps, i.e. left-right mirrors).
W_ORIENT = float(os.environ.get("PYFM_W_ORIENT", "0"))


def read_off(path):
    tok = open(path).read().split()
    n, m = int(tok[1]), int(tok[2])
    v = np.array(tok[4:4 + 3 * n], float).reshape(n, 3)
    f = np.array(tok[4 + 3 * n:4 + 3 * n + 4 * m], int).reshape(m, 4)[:, 1:]
    return v, f


def pyfm_map(src, tgt):
    """Per source vertex, a target vertex (pyFM maps its second mesh onto its first)."""
    m1 = TriMesh(tgt, area_normalize=True, center=True)
    m2 = TriMesh(src, area_normalize=True, center=True)
    fm = FunctionalMapping(m1, m2)
    fm.preprocess(n_descr=100, descr_type="WKS", subsample_step=5, k_process=100, verbose=False)
    fm.fit(K=(35, 35), w_descr=1e0, w_lap=1e-2, w_dcomm=1e-1, w_orient=W_ORIENT, optinit="zeros", verbose=False)
    fm.zoomout_refine(FM=fm.FM_12[:20, :20], nit=16, step=5, verbose=False)
    return np.asarray(fm.get_p2p())


def errors(v, f, pred, truth):
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    g = sp.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(len(v),) * 2).tocsr()
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    uniq, inv = np.unique(truth, return_inverse=True)
    d = dijkstra(g, indices=uniq)
    out = d[inv, pred]
    out[~np.isfinite(out)] = np.nanmax(np.where(np.isfinite(d), d, np.nan))
    return 100.0 * out / np.sqrt(area)


def main():
    root, pairs = sys.argv[1], sys.argv[2]
    means = []
    for line in open(pairs):
        line = line.split("#")[0].split()
        if len(line) != 2:
            continue
        a, b = line
        base = lambda n: os.path.basename(n)
        vts = lambda n: np.loadtxt(f"{root}/corres/{base(n)}.vts", int) - 1
        vb, fb = read_off(f"{root}/{b}.off")
        p2p = pyfm_map(f"{root}/{a}.off", f"{root}/{b}.off")
        err = errors(vb, fb, p2p[vts(a)], vts(b))
        means.append(err.mean())
        print(f"{base(a)}-{base(b)} mean {err.mean():.2f} median {np.median(err):.2f}", flush=True)
    m = np.array(means)
    print(f"pairs {len(m)} mean {m.mean():.2f} median {np.median(m):.2f} worst {m.max():.2f}")


if __name__ == "__main__":
    main()
