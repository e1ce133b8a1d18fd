"""Paired reward of scaled torsion laws under a checkpoint's frozen code (frames).

Is a flat learned law (fit f below 0.5) what the reward prefers, or a learner that lags? For
fixations whose L2 torsion is large, the same scene and gaze are rendered with the policy's
other net and, for one net, its offset-aware Eq. 1 value with the gaze-dependent part scaled
by k; the reward is compared with k = 1 (Eq. 1 exactly) and with the policy's own.
    python scripts/probe_gain.py CHECKPOINT cs|cg 0.6,0.8,1,1.2 [FIXATIONS [MIN_L2_DEG [MIN_VERGENCE_DEG]]]
                                 [--texture-orientation random]   (scenes other than training's)
"""
import sys

import numpy as np

from aec_events.geometry import listing_l2
from probes import commands, frozen_run, policy_torsion, rewards

args = sys.argv[1:]
orientation = None
if "--texture-orientation" in args:
    k = args.index("--texture-orientation")
    orientation = args.pop(k + 1)
    args.pop(k)
sys.argv[1:] = args
tr, frozen = frozen_run(sys.argv[1])
if orientation is not None:
    tr.source.eyes.schedule.texture_orientation = orientation
which = 0 if sys.argv[2] == "cs" else 1
gains = [float(k) for k in sys.argv[3].split(",")]
n_fix = int(sys.argv[4]) if len(sys.argv) > 4 else 100
min_l2 = float(sys.argv[5]) if len(sys.argv) > 5 else 1.0
min_vergence = float(sys.argv[6]) if len(sys.argv) > 6 else 0.0
o = tr.config.offset_deg
constant = (0.0, -o)  # Eq. 1's part that does not depend on the gaze


def law(s, k):
    torsion = list(policy_torsion(tr, s))
    torsion[which] = constant[which] + k * (float(listing_l2(*s, o)[which]) - constant[which])
    return torsion


rows, seen = [], 0
while len(rows) < n_fix:
    delivery = tr.source.next()
    seen += 1
    sp, so = delivery.joints_pre.as_array(), delivery.joints_post.as_array()
    if abs(float(listing_l2(*so, o)[which]) - constant[which]) < min_l2 or so[2] < min_vergence:
        continue
    laws = [(law(sp, k), law(so, k)) for k in gains] + [(policy_torsion(tr, sp), policy_torsion(tr, so))]
    rows.append(rewards(tr, frozen, delivery, commands([post for _, post in laws], [pre for pre, _ in laws])))
tr.source.close()
d = np.array(rows) - np.array(rows)[:, [gains.index(1.0)]]
print(f"{len(rows)} of {seen} fixations with |gaze part of Eq. 1| >= {min_l2} deg, vergence >= {min_vergence} deg")
for name, col in zip([f"k={k}" for k in gains] + ["policy"], d.T):
    print(f"{name:<8} dR vs Eq. 1 x1e3: {col.mean() * 1e3:+.2f} +- {col.std() / np.sqrt(len(col)) * 1e3:.2f}")
