#!/usr/bin/env bash
# Whole `register` against pyFM on the same pairs, back to back (docs/benchmarks.md, Speed).
#   python3 -m venv /tmp/pyfm && /tmp/pyfm/bin/pip install pyfmaps robust_laplacian
#   scripts/speed_vs_pyfm.sh [OUT] [PAIR ...]      PAIR: A,B of ../shared/data/scape/shapes
# Needs a release build (cargo build --release). Run on a quiet machine.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/speed_vs_pyfm}
shift || true
PAIRS=("$@")
[ ${#PAIRS[@]} -gt 0 ] || PAIRS=(mesh052,mesh067 mesh059,mesh052)
S=../shared/data/scape/shapes
B=./target/release/stablescore
PY=${PYFM_PYTHON:-/tmp/pyfm/bin/python}
mkdir -p "$OUT"
for pair in "${PAIRS[@]}"; do
  a=${pair%,*}; b=${pair#*,}
  /usr/bin/time -f "register $a-$b: %e s wall, %U s user, %M KB" \
    "$B" register "$S/$a.off" "$S/$b.off" --out "$OUT/$a-$b" 2>&1 | grep -E "orientation|wall"
  /usr/bin/time -f "pyfm $a-$b: %e s wall, %U s user, %M KB" \
    "$PY" -W ignore scripts/pyfm_time.py "$S/$a.off" "$S/$b.off" "$OUT/$a-$b.pyfm.txt" 2>&1 | tail -2
  python3 - "$OUT/$a-$b/report.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
parts = []
for s in r["stages"]:
    m = s["metrics"]
    extra = f" ({m['proxy_iteration_ms']:.2f} ms/iter)" if "proxy_iteration_ms" in m else ""
    parts.append(f"{s['stage']} {s['seconds']:.2f}{extra}")
print("  stages (s): " + ", ".join(parts))
PY
done
