#!/usr/bin/env bash
# Download the CC0 MakeHuman/MPFB2 assets (inside the PyPI wheel `anny` 0.6.2) into the
# stablescore cache and check the wheel's SHA-256. Extraction happens on first use
# (stablescore_data_gen::assets::ensure_assets). The assets are never stored in the repository.
#
# Usage: scripts/fetch_assets.sh            (cache: $STABLESCORE_CACHE or ~/.cache/stablescore)
set -euo pipefail

VERSION="0.6.2"
WHEEL="anny-${VERSION}-py3-none-any.whl"
SHA256="bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
CACHE="${STABLESCORE_CACHE:-$HOME/.cache/stablescore}"

mkdir -p "$CACHE"
if [ ! -f "$CACHE/$WHEEL" ]; then
    tmp="$(mktemp -d "$CACHE/.download-XXXXXX")"
    trap 'rm -rf "$tmp"' EXIT
    if command -v pip >/dev/null 2>&1; then PIP=(pip)
    elif command -v pip3 >/dev/null 2>&1; then PIP=(pip3)
    else PIP=(python3 -m pip)
    fi
    "${PIP[@]}" download --no-deps --disable-pip-version-check "anny==${VERSION}" -d "$tmp"
    mv "$tmp/$WHEEL" "$CACHE/$WHEEL"
fi
echo "${SHA256}  $CACHE/$WHEEL" | sha256sum -c -
echo "assets wheel ready in $CACHE (extracted on first use)"
