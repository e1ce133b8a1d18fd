"""Each policy's RMSE and fit f (Eq. 8) evaluated over the last quarter, half and three quarters
of a run's snapshots (evaluation takes the last quarter): whether a longer average of the same
run would have been the better, policy by policy.
    python scripts/tail_fractions.py POLICY_OR_CHECKPOINT [...] [--grid N]   (N per axis; 31)
"""
import sys

from aec_events.controller import POLICIES
from aec_events.metrics import evaluation_grid, l2_shape
from aec_events.policy_file import _net, load_policy, net_means, tail_average

FRACTIONS = (0.25, 0.5, 0.75)
args = sys.argv[1:]
n = 31
if "--grid" in args:
    i = args.index("--grid")
    n, args = int(args[i + 1]), args[:i] + args[i + 2:]
grid = evaluation_grid(n)
print("run: per policy, RMSE (deg) / f over the last " + ", ".join(f"{f:g}" for f in FRACTIONS) + " of its snapshots")
for path in args:
    policy = load_policy(path)
    cells = []
    for name in POLICIES:
        row = []
        for fraction in FRACTIONS:
            vector = tail_average(policy.snapshots, name, None, fraction=fraction)
            if vector is None:
                sys.exit(f"{path}: no snapshots")
            error, fit = l2_shape(name, net_means(_net(vector, policy.anchors[name]), grid), grid, policy.offset_deg)
            row.append(f"{error:.3f} / {fit['f']:+.2f}")
        cells.append(f"{name} " + "  ".join(row))
    print(f"{path}\n  " + "\n  ".join(cells))
