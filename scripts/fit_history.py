"""The fit (Eq. 8) of each snapshot of a run's averaged parameters, one by one, not the
last-quarter mean that evaluation takes: how each policy's terms wander along training.
    python scripts/fit_history.py POLICY_OR_CHECKPOINT [EVERY]   (every EVERY-th snapshot; 8)
"""
import sys

from aec_events.controller import POLICIES
from aec_events.metrics import FIT_TERMS, evaluation_grid, l2_shape
from aec_events.policy_file import _net, load_policy, net_means

policy = load_policy(sys.argv[1])
every = int(sys.argv[2]) if len(sys.argv) > 2 else 8
grid = evaluation_grid(21)
snapshots = policy.snapshots
if not snapshots or not len(snapshots.get("iteration", [])):
    sys.exit(f"{sys.argv[1]}: no snapshots")
for name in POLICIES:
    print(f"{name}: iteration, RMSE (deg, 21^3 grid), " + " ".join(FIT_TERMS))
    for k in range(0, len(snapshots["iteration"]), every):
        torsion = net_means(_net(snapshots[name][k], policy.anchors[name]), grid)
        error, fit = l2_shape(name, torsion, grid, policy.offset_deg)
        print(f"  {snapshots['iteration'][k]:7d} {error:.3f} "
              + " ".join(f"{v:+.3f}" for v in fit.values()))
