#!/usr/bin/env bash
# Set everything up, then train a short embedded run on events (camera offset +15 deg) and show
# the evaluation table and the picture of the learned policies against Listing's law.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
aec-events train --iterations "${ITERATIONS:-10000}" --offset 15 --seed 0 --out runs/demo "$@"
