#!/usr/bin/env python3
"""Midpoint subdivision of a triangle OBJ (each face -> 4 per level), for the large-mesh
timing in docs/benchmarks.md (Speed): a 26.7k-face template mesh becomes 428k faces at 2 levels.

    python3 scripts/subdivide_obj.py IN.obj OUT.obj LEVELS

Reads `v` and `f` lines only (the first three corners of a face); writes positions and faces.
"""
import sys


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    src, dst, levels = sys.argv[1], sys.argv[2], int(sys.argv[3])
    verts, faces = [], []
    with open(src) as f:
        for line in f:
            if line.startswith("v "):
                verts.append(tuple(map(float, line.split()[1:4])))
            elif line.startswith("f "):
                faces.append(tuple(int(t.split("/")[0]) - 1 for t in line.split()[1:4]))
    for _ in range(levels):
        mid = {}

        def midpoint(a, b):
            key = (a, b) if a < b else (b, a)
            if key not in mid:
                verts.append(tuple((x + y) / 2 for x, y in zip(verts[a], verts[b])))
                mid[key] = len(verts) - 1
            return mid[key]

        out = []
        for a, b, c in faces:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            out += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
        faces = out
    tmp = dst + ".tmp"
    with open(tmp, "w") as o:
        o.write("".join("v %.7f %.7f %.7f\n" % p for p in verts))
        o.write("".join("f %d %d %d\n" % (a + 1, b + 1, c + 1) for a, b, c in faces))
    import os

    os.replace(tmp, dst)
    print(len(verts), "vertices", len(faces), "faces")


if __name__ == "__main__":
    main()
