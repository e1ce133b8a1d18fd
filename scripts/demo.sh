#!/usr/bin/env bash
# Set everything up, train a short embedded run on events (camera offset +15 deg, seed 0), then
# show its result beside the shipped canonical policy of the same setting trained to the end
# (events-o+15-seed0): both evaluation tables and both pictures.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
aec-events train --iterations "${ITERATIONS:-10000}" --offset 15 --seed 0 --out runs/demo "$@"

echo
echo "== this run: runs/demo/policy.pt (picture: runs/demo/policies.png)"
aec-events eval runs/demo/policy.pt
echo
if aec-events eval events-o+15-seed0 --plot runs/demo/shipped.png > runs/demo/shipped.txt 2>&1; then
  echo "== shipped: events-o+15-seed0 (picture: runs/demo/shipped.png)"
  cat runs/demo/shipped.txt
  echo
  echo "The same setting trained to the end (iterations in its first line): where this run is heading, RMSE <= 0.5 deg and f near -0.5 / +0.5."
else
  echo "== the shipped policy events-o+15-seed0 is not in this checkout, so there is nothing to compare with:"
  cat runs/demo/shipped.txt
fi
