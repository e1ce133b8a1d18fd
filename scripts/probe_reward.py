"""Reward landscape around the current policy of a checkpoint: paired differences per fixation.

For each fixation (frozen code), make the post-saccadic windows with the policy's torsion plus
a set of deltas on Cg (or Cs), and report the mean paired reward difference to delta 0. Frames
are rendered per delta; events are the fixation's own, remapped per delta.
    python scripts/probe_reward.py CHECKPOINT cs|cg -2,-1,0,1,2 [FIXATIONS [nearest|bilinear]]
"""
import sys

import numpy as np

from probes import commands, frozen_run, policy_torsion, rewards

path, which = sys.argv[1], sys.argv[2]
deltas = np.array([float(d) for d in sys.argv[3].split(",")])
n_fix = int(sys.argv[4]) if len(sys.argv) > 4 else 100
tr, frozen = frozen_run(path)
interpolation = sys.argv[5] if len(sys.argv) > 5 else tr.config.event_interpolation
diffs = []
for _ in range(n_fix):
    delivery = tr.source.next()
    pre = policy_torsion(tr, delivery.joints_pre.as_array())
    post = np.array([policy_torsion(tr, delivery.joints_post.as_array())] * len(deltas))
    post[:, 0 if which == "cs" else 1] += deltas
    r = rewards(tr, frozen, delivery, commands(post, [pre] * len(deltas)), interpolation)
    diffs.append(r - r[deltas == 0][0])
tr.source.close()
diffs = np.array(diffs)
print("deltas", deltas.tolist())
print("mean dR x1e3", np.round(diffs.mean(0) * 1e3, 2).tolist())
print("sem x1e3", np.round(diffs.std(0) / np.sqrt(len(diffs)) * 1e3, 2).tolist())
