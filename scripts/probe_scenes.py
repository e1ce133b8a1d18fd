"""Per scene: its events and what the reward prefers under a checkpoint's frozen code.

Each image of FOLDER (default: the default photographs) is made the only texture; on fixations
whose L2 cyclovergence (its gaze part, V T / 2 with the offset's sign) is at least MIN_L2 deg,
the paired reward of Eq. 1's cyclovergence with its gaze-dependent part scaled by k (k = 0: a
constant cyclovergence, no L2) is compared with k = 1, with the cycloversion at Eq. 1's. Also
per scene: post-saccadic events in the 110 px foveal window per eye and fixation, and the share
of the window's 10 px cells that saw no event.
    python scripts/probe_scenes.py CHECKPOINT [FOLDER] [--fixations N] [--min-l2 DEG] [--json OUT]
"""
import argparse
from pathlib import Path

import numpy as np

from aec_events.geometry import listing_l2
from aec_events.scenes import foveal_counts
from probes import commands, per_scene, rewards

GAINS = (0.0, 0.5, 1.0, 1.5)


def probe(run, frozen, n_fix: int, min_l2: float) -> dict:
    o = run.config.offset_deg
    rows, counts, seen = [], [], 0
    while len(rows) < n_fix:
        delivery = run.source.next()
        seen += 1
        sp, so = delivery.joints_pre.as_array(), delivery.joints_post.as_array()
        if abs(float(listing_l2(*so, o)[1]) + o) < min_l2:
            continue

        def law(s, k):
            cs, cg = (float(v) for v in listing_l2(*s, o))
            return cs, -o + k * (cg + o)
        laws = [(law(sp, k), law(so, k)) for k in GAINS]
        rows.append(rewards(run, frozen, delivery, commands([post for _, post in laws], [pre for pre, _ in laws])))
        if delivery.events is not None:
            eyes = [foveal_counts(delivery.events.post_left), foveal_counts(delivery.events.post_right)]
            counts.append(np.mean(eyes, axis=0))
    d = np.array(rows) - np.array(rows)[:, [GAINS.index(1.0)]]
    result = {"fixations": len(rows), "seen": seen,
              "dR_x1e3": {f"k={k}": [float(c.mean() * 1e3), float(c.std() / np.sqrt(len(c)) * 1e3)]
                          for k, c in zip(GAINS, d.T)}}
    # the gain the reward prefers: the vertex of a parabola through the mean dR of each k
    a, b, _ = np.polyfit(GAINS, d.mean(axis=0), 2)
    result["preferred_k"] = float(-b / (2 * a)) if a < 0 else None
    if counts:
        result["events_per_eye"], result["empty_cells"] = (float(v) for v in np.mean(counts, axis=0))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("folder", nargs="?")
    parser.add_argument("--fixations", type=int, default=60)
    parser.add_argument("--min-l2", type=float, default=1.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    def describe(name, r):
        k0, k15 = r["dR_x1e3"]["k=0.0"], r["dR_x1e3"]["k=1.5"]
        return (f"{name:<22} events/eye {r.get('events_per_eye', float('nan')):8.0f}  empty "
                f"{r.get('empty_cells', float('nan')):.2f}  dR(k=0) {k0[0]:+.2f}+-{k0[1]:.2f}  dR(k=1.5) "
                f"{k15[0]:+.2f}+-{k15[1]:.2f}  k* {r['preferred_k']}")
    per_scene(args.checkpoint, args.folder, lambda run, frozen: probe(run, frozen, args.fixations, args.min_l2),
              describe, args.json)


if __name__ == "__main__":
    main()
