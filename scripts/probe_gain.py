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
import torch

from aec_events.embedded import EmbeddedTrainer
from aec_events.encoder import reward_from_errors
from aec_events.input_vectors import SCALES, input_vectors
from aec_events.geometry import PRINCIPAL_POINT, listing_l2
from emulator import render_window
from emulator.renderer import project_to_eye

args = sys.argv[1:]
orientation = None
if "--texture-orientation" in args:
    k = args.index("--texture-orientation")
    orientation = args.pop(k + 1)
    args.pop(k)
sys.argv[1:] = args
tr = EmbeddedTrainer.resume(sys.argv[1])
if orientation is not None:
    tr.schedule.texture_orientation = orientation
which = 0 if sys.argv[2] == "cs" else 1
gains = [float(k) for k in sys.argv[3].split(",")]
n_fix = int(sys.argv[4]) if len(sys.argv) > 4 else 100
min_l2 = float(sys.argv[5]) if len(sys.argv) > 5 else 1.0
min_vergence = float(sys.argv[6]) if len(sys.argv) > 6 else 0.0
o = tr.config.offset_deg
constant = (0.0, -o)  # Eq. 1's part that does not depend on the gaze


def policy(s):
    return [tr.actors["cycloversion"].mean(s), tr.actors["cyclovergence"].mean(s)]


def law(s, k):
    torsion = policy(s)
    torsion[which] = constant[which] + k * (float(listing_l2(*s, o)[which]) - constant[which])
    return torsion


def reward(f, torsion_pre, torsion_post):
    (Rl, cl), (Rr, cr) = tr.head.poses(f.pre_actual, *torsion_pre)
    lp = render_window(f.scene, Rl, cl, project_to_eye(f.target_m, Rl, cl))
    rp = render_window(f.scene, Rr, cr, project_to_eye(f.target_m, Rr, cr))
    (Rl, cl), (Rr, cr) = tr.head.poses(f.post_actual, *torsion_post)
    x = input_vectors(lp, render_window(f.scene, Rl, cl, PRINCIPAL_POINT),
                      rp, render_window(f.scene, Rr, cr, PRINCIPAL_POINT))
    return float(reward_from_errors({s: tr.gassoms[s].reconstruction_error(torch.from_numpy(x[s]))
                                     for s in SCALES}))


rows, seen = [], 0
while len(rows) < n_fix:
    f = tr.schedule.next_fixation()
    seen += 1
    sp, so = f.pre_commanded.as_array(), f.post_commanded.as_array()
    if abs(float(listing_l2(*so, o)[which]) - constant[which]) < min_l2 or so[2] < min_vergence:
        continue
    r = [reward(f, law(sp, k), law(so, k)) for k in gains]
    rows.append(r + [reward(f, policy(sp), policy(so))])
d = np.array(rows) - np.array(rows)[:, [gains.index(1.0)]]
print(f"{len(rows)} of {seen} fixations with |gaze part of Eq. 1| >= {min_l2} deg, vergence >= {min_vergence} deg")
for name, col in zip([f"k={k}" for k in gains] + ["policy"], d.T):
    print(f"{name:<8} dR vs Eq. 1 x1e3: {col.mean() * 1e3:+.2f} +- {col.std() / np.sqrt(len(col)) * 1e3:.2f}")
