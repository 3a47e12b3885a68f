#!/usr/bin/env bash
# Validate GLB/glTF files with the Khronos glTF-Validator.
#
# Usage: scripts/validate-gltf.sh FILE...
# Installs the npm package `gltf-validator` (pinned version) into a cache folder outside the
# repository the first time (needs node + npm and the npm registry), then runs
# scripts/validate-gltf.mjs on the arguments; exits non-zero if any file has errors.
# Cache: $STABLESCORE_NPM_CACHE (default ~/.cache/stablescore/npm).
set -euo pipefail

VERSION="2.0.0-dev.3.10"
PREFIX="${STABLESCORE_NPM_CACHE:-$HOME/.cache/stablescore/npm}"
PKG="$PREFIX/node_modules/gltf-validator"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

if [ $# -eq 0 ]; then
  echo "usage: $0 FILE.glb|FILE.gltf..." >&2
  exit 2
fi
command -v node >/dev/null || { echo "$0: node is not installed" >&2; exit 2; }

installed="$(node -p "require('$PKG/package.json').version" 2>/dev/null || true)"
if [ "$installed" != "$VERSION" ]; then
  command -v npm >/dev/null || { echo "$0: npm is needed to install gltf-validator" >&2; exit 2; }
  mkdir -p "$PREFIX"
  echo "installing gltf-validator@$VERSION into $PREFIX" >&2
  npm install --silent --no-audit --no-fund --prefix "$PREFIX" "gltf-validator@$VERSION" >&2
fi

GLTF_VALIDATOR_DIR="$PKG" exec node "$HERE/validate-gltf.mjs" "$@"
