"""How the cycloversion's fit moves over training in runs of the same seed and of different
seeds: the fit (Eq. 8) of every snapshot of the shipped canonical runs (events and frames at
every offset), and the correlation of the time courses of b, e, f and the RMSE between runs,
from iteration FROM on. Each extra policy (a run's policy.pt or checkpoint) is set beside every
seed's canonical runs: the mean correlation of its time courses with theirs.
    python scripts/seed_courses.py [--from ITERATION] [--grid N] [EXTRA_POLICY ...]
"""
import argparse
import itertools
import re

import numpy as np

from aec_events.metrics import evaluation_grid, l2_shape
from aec_events.policy_file import _net, load_policy, net_means
from aec_events.pretrained import pretrained_path, shipped_names

CANONICAL = re.compile(r"(events|frames)-o([+-]\d+)-seed(\d+)")
COLUMNS = {"b": 2, "e": 3, "f": 4, "rmse": 1}


def course(path, grid) -> np.ndarray:
    """(snapshots, 5): iteration, RMSE (deg), b, e, f of the cycloversion of each snapshot."""
    policy = load_policy(path)
    snapshots, rows = policy.snapshots, []
    for k, iteration in enumerate(snapshots["iteration"]):
        torsion = net_means(_net(snapshots["cycloversion"][k], policy.anchors["cycloversion"]), grid)
        error, fit = l2_shape("cycloversion", torsion, grid, policy.offset_deg)
        rows.append((iteration, error, fit["b"], fit["e"], fit["f"]))
    return np.array(rows)


def correlation(a: np.ndarray, b: np.ndarray, column: int, start: int) -> float:
    """Pearson r of two runs' time courses of one column over their common snapshots from start."""
    common = np.intersect1d(a[a[:, 0] >= start, 0], b[:, 0])
    x = a[np.isin(a[:, 0], common), column]
    y = b[np.isin(b[:, 0], common), column]
    return float(np.corrcoef(x, y)[0, 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("extra", nargs="*", help="policies to set beside each seed's runs")
    parser.add_argument("--from", dest="start", type=int, default=40_000, help="first iteration (40000)")
    parser.add_argument("--grid", type=int, default=11, help="points per grid axis (11)")
    args = parser.parse_args()
    grid = evaluation_grid(args.grid)
    runs = {name: course(pretrained_path(name), grid) for name in shipped_names() if CANONICAL.fullmatch(name)}
    seed = {name: int(CANONICAL.fullmatch(name).group(3)) for name in runs}
    print(f"cycloversion, time courses from iteration {args.start}: mean r (lowest) over run pairs")
    for term, column in COLUMNS.items():
        pairs = {True: [], False: []}
        for a, b in itertools.combinations(sorted(runs), 2):
            pairs[seed[a] == seed[b]].append(correlation(runs[a], runs[b], column, args.start))
        print(f"  {term:4s} same seed {np.mean(pairs[True]):+.2f} ({min(pairs[True]):+.2f}, "
              f"{len(pairs[True])} pairs), different seeds {np.mean(pairs[False]):+.2f} "
              f"(sd {np.std(pairs[False]):.2f}, {len(pairs[False])} pairs)")
    for path in args.extra:
        mine = course(path, grid)
        last = mine[-1]
        print(f"{path}: last snapshot b {last[2]:+.3f} e {last[3]:+.3f} f {last[4]:+.3f} RMSE {last[1]:.3f}")
        for term, column in COLUMNS.items():
            by_seed = {s: np.mean([correlation(mine, runs[n], column, args.start) for n in runs if seed[n] == s])
                       for s in sorted(set(seed.values()))}
            print(f"  {term:4s} mean r with the runs of seed " + ", ".join(f"{s}: {r:+.2f}" for s, r in by_seed.items()))


if __name__ == "__main__":
    main()
