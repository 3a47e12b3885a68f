#!/usr/bin/env python3
"""Copies gen-pairs pairs with both bodies laid along +X (their +Y sent to +X) and each target
turned about X by a per-pair angle in 20-340 degrees (seeded), the SCAPE files' convention:
    scripts/lay_along_x.py PAIRS_IN PAIRS_OUT
Prints each pair's turn. Used by docs/benchmarks.md ("Intrinsic orientation proposals")."""
import sys, os, shutil, math, random
src, dst = sys.argv[1], sys.argv[2]
os.makedirs(dst, exist_ok=True)
rng = random.Random(5)
def lay(p):  # +Y -> +X: (x, y, z) -> (y, -x, z)
    x, y, z = p; return (y, -x, z)
def rx(p, a):
    x, y, z = p; c, s = math.cos(a), math.sin(a); return (x, c*y - s*z, s*y + c*z)
for d in sorted(os.listdir(src)):
    if not d.startswith('pair_'): continue
    os.makedirs(f'{dst}/{d}', exist_ok=True)
    a = math.radians(rng.uniform(20, 340))
    for name, turn in (('source.obj', 0.0), ('target.obj', a)):
        out = []
        for l in open(f'{src}/{d}/{name}'):
            if l.startswith('v '):
                p = tuple(float(t) for t in l.split()[1:4])
                q = rx(lay(p), turn)
                l = 'v %.6f %.6f %.6f\n' % q
            out.append(l)
        open(f'{dst}/{d}/{name}', 'w').writelines(out)
    shutil.copy(f'{src}/{d}/gt.txt', f'{dst}/{d}/gt.txt')
    print(d, round(math.degrees(a)))
if os.path.exists(f'{src}/pairs.json'): shutil.copy(f'{src}/pairs.json', f'{dst}/pairs.json')
