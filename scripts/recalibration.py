"""Re-calibration against learning from scratch: how many iterations a run needs after its
camera offset (or baseline) changed to come back within THRESHOLD deg RMSE of Listing's law
with both policies, beside how many a fresh run started in the new configuration needs.

    python scripts/recalibration.py CHANGED_RUN FRESH_RUN [--threshold 0.5] [--plot PNG] [--json]

Each run is a run folder (its policy.pt, else its checkpoint.pt) or a policy or checkpoint
file. The RMSE over training is the evaluation's (``metrics.rmse_history``: each snapshot's
average against the offset in force there); the PNG shows both runs' curves, the fresh one
shifted to start at the change, and the change marked.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from aec_events.config import change_starts
from aec_events.controller import POLICIES
from aec_events.metrics import iterations_to_recover, rmse_history
from aec_events.policy_file import load_policy


def run_policy(path):
    """A run folder's policy.pt, else its checkpoint.pt; or a policy or checkpoint file."""
    path = Path(path)
    if path.is_dir():
        for name in ("policy.pt", "checkpoint.pt"):
            if (path / name).is_file():
                return load_policy(path / name)
        raise FileNotFoundError(f"{path}: no policy.pt nor checkpoint.pt")
    return load_policy(path)


def measure(changed, fresh, threshold_deg: float = 0.5) -> dict:
    """Recovery of the changed run (from its change) and learning of the fresh run (from 0),
    with both runs' RMSE histories. ``changed``, ``fresh``: what ``run_policy`` reads."""
    changed_policy, fresh_policy = run_policy(changed), run_policy(fresh)
    config = changed_policy.run_config
    starts = change_starts(config)
    if not starts:
        raise ValueError(f"{changed}: its run has no offset_change nor baseline_change")
    start = max(starts.values())  # the latest change: recovery from the last knock
    after, new = changed_policy.config_at(), fresh_policy.config_at()
    mismatch = [f"{key} {getattr(after, key):g} after the change, {getattr(new, key):g} in the fresh run"
                for key in ("offset_deg", "baseline_mm") if getattr(after, key) != getattr(new, key)]
    histories = {"changed": rmse_history(changed_policy), "fresh": rmse_history(fresh_policy)}
    return {
        "threshold_deg": threshold_deg,
        "change_iteration": start,
        "changes": {name: getattr(config, name) for name in starts},
        "before": {"offset_deg": config.offset_deg, "baseline_mm": config.baseline_mm},
        "after": {"offset_deg": after.offset_deg, "baseline_mm": after.baseline_mm},
        "mismatch": mismatch,
        "recovery_iterations": iterations_to_recover(histories["changed"], start, threshold_deg),
        "fresh_iterations": iterations_to_recover(histories["fresh"], 0, threshold_deg),
        "history": histories,
    }


def plot(result: dict, path) -> None:
    """RMSE over training of both policies, the changed run's and the fresh run's (shifted to
    the change), the change marked; a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    start, threshold = result["change_iteration"], result["threshold_deg"]
    changed, fresh = result["history"]["changed"], result["history"]["fresh"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), layout="constrained", sharey=True)
    for ax, name in zip(axes, POLICIES):
        ax.plot(changed["iteration"], changed[name], label="changed run")
        ax.plot([start + it for it in fresh["iteration"]], fresh[name], "--",
                label="fresh run, from the change")
        ax.axvline(start, color="tab:red", lw=1, label=f"change at {start}")
        ax.axhline(threshold, color="k", ls=":", lw=0.8)
        ax.set(title=name, xlabel="iteration", yscale="log")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("RMSE to L2 (deg, 21^3 grid)")
    before, after = result["before"], result["after"]
    recovery, fresh_n = result["recovery_iterations"], result["fresh_iterations"]
    fig.suptitle(f"offset {before['offset_deg']:+g} -> {after['offset_deg']:+g} deg, baseline "
                 f"{before['baseline_mm']:g} -> {after['baseline_mm']:g} mm: within {threshold:g} deg "
                 f"{recovery if recovery is not None else 'never'} iterations after the change, "
                 f"fresh run {fresh_n if fresh_n is not None else 'never'}")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("changed", help="the run with --offset-change or --baseline-change")
    parser.add_argument("fresh", help="a run started in the configuration after the change")
    parser.add_argument("--threshold", type=float, default=0.5, help="RMSE bar (deg; default 0.5)")
    parser.add_argument("--plot", metavar="PNG", help="draw the RMSE over training here")
    parser.add_argument("--json", action="store_true", help="the result, histories included")
    args = parser.parse_args(argv)
    try:
        result = measure(args.changed, args.fresh, args.threshold)
    except (ValueError, FileNotFoundError) as exc:
        print(f"recalibration: error: {exc}", file=sys.stderr)
        return 2
    for line in result["mismatch"]:
        print(f"recalibration: warning: the runs differ: {line}", file=sys.stderr)
    if args.plot:
        plot(result, args.plot)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        def said(n):
            return f"{n} iterations" if n is not None else f"not within {args.threshold:g} deg by the end"
        print(f"change at iteration {result['change_iteration']} "
              f"(offset {result['before']['offset_deg']:+g} -> {result['after']['offset_deg']:+g} deg, "
              f"baseline {result['before']['baseline_mm']:g} -> {result['after']['baseline_mm']:g} mm)\n"
              f"back within {args.threshold:g} deg (both policies, to the end): {said(result['recovery_iterations'])} "
              f"after the change\nfresh run, from its start: {said(result['fresh_iterations'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
