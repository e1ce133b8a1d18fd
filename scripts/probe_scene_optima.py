"""Per scene: where each fixation's reward puts its best post-saccadic torsion, under a
checkpoint's frozen code, and how far those optima scatter from fixation to fixation.

Each image of FOLDER (default: the default photographs) is made the only texture. On each
fixation, the torsion of one policy (cs or cg) at the new gaze is shifted by each of SHIFTS deg
from Eq. 1's (the pre-saccadic torsion and the other policy at Eq. 1's), the paired rewards are
scored, and a parabola through them gives the fixation's optimum (its vertex) where it curves
down. Per scene: the fixations, the share with a top, the median optimum and the spread of the
optima (half the 16-84 % range, deg), the median curvature; a scene whose optima scatter widely
pulls a learner that follows its recent fixations off the law.
    python scripts/probe_scene_optima.py CHECKPOINT cs|cg [FOLDER] [--fixations N] [--shifts -2,-1,0,1,2] [--json OUT]
"""
import argparse
from pathlib import Path

import numpy as np

from aec_events.geometry import listing_l2
from probes import commands, per_scene, rewards


def optima(run, frozen, which: int, shifts: np.ndarray, n_fix: int) -> dict:
    o = run.config.offset_deg
    tops, curvatures = [], []
    for _ in range(n_fix):
        delivery = run.source.next()
        pre = tuple(float(v) for v in listing_l2(*delivery.joints_pre.as_array(), o))
        law = np.array([float(v) for v in listing_l2(*delivery.joints_post.as_array(), o)])
        post = np.tile(law, (len(shifts), 1))
        post[:, which] += shifts
        r = rewards(run, frozen, delivery, commands(post, [pre] * len(shifts)))
        a, b, _ = np.polyfit(shifts, r, 2)
        curvatures.append(-2 * a)
        if a < 0:
            tops.append(float(np.clip(-b / (2 * a), 2 * shifts.min(), 2 * shifts.max())))
    q16, q50, q84 = np.percentile(tops, [16, 50, 84]) if tops else (np.nan,) * 3
    return {"fixations": n_fix, "with_top": len(tops) / n_fix, "median_optimum_deg": float(q50),
            "spread_deg": float((q84 - q16) / 2), "median_curvature_per_deg2": float(np.median(curvatures)),
            "optima_deg": tops}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("policy", choices=("cs", "cg"))
    parser.add_argument("folder", nargs="?")
    parser.add_argument("--fixations", type=int, default=60)
    parser.add_argument("--shifts", default="-2,-1,0,1,2", help="shifts of the torsion, deg (default -2,-1,0,1,2)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    shifts = np.array([float(s) for s in args.shifts.split(",")])
    which = ("cs", "cg").index(args.policy)
    per_scene(args.checkpoint, args.folder, lambda run, frozen: optima(run, frozen, which, shifts, args.fixations),
              lambda name, r: f"{name:<22} top in {r['with_top']:.0%}  optimum {r['median_optimum_deg']:+.2f} deg  "
              f"spread {r['spread_deg']:.2f} deg  curvature {r['median_curvature_per_deg2'] * 1e3:.2f}e-3 per deg^2",
              args.json)


if __name__ == "__main__":
    main()
