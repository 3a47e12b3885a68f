#!/usr/bin/env python3
"""A functional-map peer for the speed table: pyFM's WKS descriptors, a fitted map and ZoomOut
(k 20 to 100 by 5), from mesh files to a vertex map, as its README runs it.

    python3 -m venv /tmp/pyfm && /tmp/pyfm/bin/pip install pyfmaps robust_laplacian
    /usr/bin/time -f "%e s" /tmp/pyfm/bin/python scripts/pyfm_time.py SOURCE.off TARGET.off OUT.txt

Writes one source vertex index per target vertex (0-based, pyFM's direction) and prints the stage times. Outside
the project's run time (benchmarks only): the project itself never runs Python.
"""
import sys
import time

t0 = time.time()
from pyFM.mesh import TriMesh  # noqa: E402
from pyFM.functional import FunctionalMapping  # noqa: E402

t_import = time.time() - t0
source, target, out = sys.argv[1:4]
t = time.time()
m1 = TriMesh(source, area_normalize=True, center=True)
m2 = TriMesh(target, area_normalize=True, center=True)
fm = FunctionalMapping(m1, m2)
# k_process 100: ZoomOut below grows the map to 100 x 100.
fm.preprocess(n_descr=100, descr_type="WKS", subsample_step=5, k_process=100, verbose=False)
fm.fit(K=(35, 35), w_descr=1e0, w_lap=1e-2, w_dcomm=1e-1, w_orient=0, optinit="zeros", verbose=False)
t_fit = time.time() - t
t = time.time()
# ZoomOut from k 20 to 100 by 5.
fm.zoomout_refine(FM=fm.FM_12[:20, :20], nit=16, step=5, verbose=False)
p2p = fm.get_p2p()
t_zoom = time.time() - t
# pyFM's map goes from the second mesh to the first: per target vertex, a source vertex.
with open(out, "w") as f:
    f.write("\n".join(str(int(i)) for i in p2p) + "\n")
print(f"pyFM: import {t_import:.2f} s, descriptors + fit {t_fit:.2f} s, zoomout {t_zoom:.2f} s")
