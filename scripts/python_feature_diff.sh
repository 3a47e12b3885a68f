#!/usr/bin/env bash
# Packages whose features differ between the Python crate's own resolution (what maturin
# builds) and the workspace's test build (`cargo test --release --workspace`); each such
# package, and everything above it, would compile twice in CI. Prints nothing when they agree.
set -euo pipefail
cd "$(dirname "$0")/.."
tree() { cargo tree "$@" --prefix none -f '{p} [{f}]' 2>/dev/null | sort -u; }
python3 - <(tree -p stablescore-python -e normal,build) <(tree --workspace -e normal,build,dev) <<'PY'
import sys
def load(path):
    out = {}
    for line in open(path):
        line = line.strip().removesuffix(' (*)')
        if ' [' not in line:
            continue
        name, feats = line.rsplit(' [', 1)
        out[' '.join(name.split()[:2])] = set(filter(None, feats.rstrip(']').split(',')))
    return out
py, ws = load(sys.argv[1]), load(sys.argv[2])
for k in sorted(py):
    if k in ws and py[k] != ws[k] and not k.startswith('stablescore-python'):
        print(k, 'only for the Python crate:', sorted(py[k] - ws[k]), 'only in the workspace:', sorted(ws[k] - py[k]))
PY
