#!/usr/bin/env bash
# Installs symrl-robot into ./.venv (Python >= 3.11). Idempotent: a second run is quick.
#   bash scripts/install.sh          what a user needs
#   bash scripts/install.sh --test   the same and the test tools (pytest, playwright, ruff)
# Without a GPU, torch comes from PyTorch's own CPU wheel index, so nothing pulls the
# multi-GB CUDA build; where that index cannot be reached, from the ordinary index (whose
# torch is the CPU build on machines that mirror it so). TORCH_INDEX_URL overrides the index.
set -euo pipefail
cd "$(dirname "$0")/.."
EXTRA=""
case "${1:-}" in
  --test) EXTRA="[test]" ;;
  "") ;;
  *) echo "usage: bash scripts/install.sh [--test]" >&2; exit 2 ;;
esac
PYTHON=${PYTHON:-python3}
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || { echo "symrl-robot needs Python >= 3.11 (found $("$PYTHON" --version))" >&2; exit 1; }
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
PIP=(.venv/bin/python -m pip --disable-pip-version-check -q)
TORCH='torch==2.13.0'
if ! .venv/bin/python -c 'import torch' 2>/dev/null; then
  if command -v nvidia-smi >/dev/null 2>&1; then
    "${PIP[@]}" install "$TORCH"
  elif ! "${PIP[@]}" install "$TORCH" --timeout 20 --retries 1 \
      --index-url "${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}" 2>/dev/null; then
    echo "PyTorch's CPU index could not be reached; installing torch from the default index"
    "${PIP[@]}" install "$TORCH"
  fi
fi
"${PIP[@]}" install -e ".${EXTRA}"
echo "installed: $(.venv/bin/symrl-robot --version) in .venv${EXTRA:+ (with the test tools)}"
