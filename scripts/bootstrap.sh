#!/usr/bin/env bash
# Create or update .venv idempotently and install what Arborist needs on a fresh machine.
#   scripts/bootstrap.sh            runtime (demo)
#   scripts/bootstrap.sh --test     runtime + dev tools + Chromium for browser tests
set -euo pipefail
cd "$(dirname "$0")/.."

WITH_TEST=0
[[ "${1:-}" == "--test" ]] && WITH_TEST=1
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}

# --- Debian packages (open3d needs libusb and GL/X libraries; browser tests need chromium) ---
apt_pkgs=(libusb-1.0-0 libgl1 libegl1 libx11-6 libgomp1)
if [[ $WITH_TEST == 1 ]]; then apt_pkgs+=(chromium); fi
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if (( ${#missing[@]} )); then
  echo "bootstrap: installing Debian packages: ${missing[*]}"
  SUDO=""
  if [[ $(id -u) != 0 ]]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# --- virtual environment ---
if [[ ! -x "$VENV/bin/python" ]]; then
  echo "bootstrap: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check -q)

extra=""
[[ $WITH_TEST == 1 ]] && extra="[dev,ray]"
stamp_src=$(cat pyproject.toml scripts/bootstrap.sh | sha256sum | cut -c1-16)
stamp="$VENV/.arborist-stamp${extra:+-dev}"
if [[ -f "$stamp" && "$(cat "$stamp")" == "$stamp_src" ]]; then
  exit 0
fi

# CPU torch first: a plain 'torch' requirement would pull a multi-GB CUDA build.
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
  echo "bootstrap: installing $TORCH_SPEC (CPU)"
  "${PIP[@]}" install "$TORCH_SPEC"
fi
echo "bootstrap: installing arborist$extra"
"${PIP[@]}" install -e ".$extra"
echo "$stamp_src" > "$stamp"
