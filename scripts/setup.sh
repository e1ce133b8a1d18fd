#!/usr/bin/env bash
# Set up .venv with everything aec-events needs (idempotent). torch goes first and alone, so an
# importable torch (a CPU or a CUDA build you installed) is kept. Otherwise torch 2.13.0 comes
# from the configured index; on Linux, PyPI's build is the CUDA one (several GB): set
# TORCH_INDEX_URL to PyTorch's CPU-only index to get the small CPU build instead.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
. .venv/bin/activate
python -m pip install --quiet --upgrade pip >/dev/null 2>&1 || true
python -c "import torch" 2>/dev/null || python -m pip install --quiet torch==2.13.0 ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"}
python -m pip install --quiet -e ".[test]"
