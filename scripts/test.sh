#!/usr/bin/env bash
# Set everything up, then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
# one worker a core; a test file stays on one worker, so its module fixtures are built once
python -m pytest tests -n auto --dist loadfile "$@"
