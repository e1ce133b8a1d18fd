"""The fit (Eq. 8) of each snapshot of a run's averaged parameters, one by one, not the
last-quarter mean that evaluation takes: how each policy's terms wander along training.
    python scripts/fit_history.py POLICY_OR_CHECKPOINT [EVERY]   (every EVERY-th snapshot; 8)
"""
import sys

import numpy as np

from aec_events.controller import POLICIES
from aec_events.metrics import FIT_TERMS, evaluation_grid, quadratic_fit, rmse
from aec_events.geometry import listing_l2
from aec_events.policy_file import _net, load_policy, net_means

policy = load_policy(sys.argv[1])
every = int(sys.argv[2]) if len(sys.argv) > 2 else 8
grid = evaluation_grid(21)
P, T, V = grid.T
targets = listing_l2(P, T, V, policy.offset_deg)
snapshots = policy.snapshots
if not snapshots or not len(snapshots.get("iteration", [])):
    sys.exit(f"{sys.argv[1]}: no snapshots")
for index, name in enumerate(POLICIES):
    x = P if name == "cycloversion" else V
    shift = policy.offset_deg if name == "cyclovergence" else 0.0  # the fit is of the shape, as evaluation's
    print(f"{name}: iteration, RMSE (deg, 21^3 grid), " + " ".join(FIT_TERMS))
    for k in range(0, len(snapshots["iteration"]), every):
        torsion = net_means(_net(snapshots[name][k], policy.anchors[name]), grid)
        fit = quadratic_fit(np.radians(x), np.radians(T), np.radians(torsion + shift))
        print(f"  {snapshots['iteration'][k]:7d} {rmse(torsion, targets[index]):.3f} "
              + " ".join(f"{v:+.3f}" for v in fit.values()))
