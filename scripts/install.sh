#!/usr/bin/env bash
# Installs symrl-robot into ./.venv (Python >= 3.11). Idempotent: a second run is quick.
# Without a GPU it installs the CPU build of torch first, so nothing pulls a multi-GB CUDA
# build; set TORCH_INDEX_URL to take torch from another index (e.g. PyTorch's CPU index).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || { echo "symrl-robot needs Python >= 3.11 (found $("$PYTHON" --version))" >&2; exit 1; }
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
PIP=(.venv/bin/python -m pip --disable-pip-version-check -q)
if ! .venv/bin/python -c 'import torch' 2>/dev/null; then
  if command -v nvidia-smi >/dev/null 2>&1; then
    "${PIP[@]}" install 'torch>=2.3'
  elif [ -n "${TORCH_INDEX_URL:-}" ]; then
    "${PIP[@]}" install torch==2.13.0 --index-url "$TORCH_INDEX_URL"
  else
    "${PIP[@]}" install torch==2.13.0
  fi
fi
"${PIP[@]}" install -e '.[test]'
echo "installed: $(.venv/bin/symrl-robot --help >/dev/null && echo symrl-robot) in .venv"
