"""Reward landscape around the current policy of a checkpoint: paired differences per fixation.

For each fixation (frozen code), make the post-saccadic windows with the policy's torsion plus
a set of deltas on Cg (or Cs), and report the mean paired reward difference to delta 0. Frames
are rendered per delta; events are the fixation's own, remapped per delta.
    python scripts/probe_reward.py CHECKPOINT cs|cg -2,-1,0,1,2 [FIXATIONS [nearest|bilinear]]
"""
import sys

import numpy as np
import torch

from aec_events.controller import POLICIES
from aec_events.embedded import EmbeddedTrainer
from aec_events.encoder import reward_from_errors
from aec_events.input_vectors import SCALES, input_vectors
from aec_events.event_windows import event_windows
from aec_events.geometry import PRINCIPAL_POINT, eye_torsions
from emulator import render_window
from emulator.renderer import project_to_eye

path, which = sys.argv[1], sys.argv[2]
deltas = np.array([float(d) for d in sys.argv[3].split(",")])
n_fix = int(sys.argv[4]) if len(sys.argv) > 4 else 100
tr = EmbeddedTrainer.resume(path)
interpolation = sys.argv[5] if len(sys.argv) > 5 else tr.config.event_interpolation
diffs = []
for _ in range(n_fix):
    f, buffers = tr.source.next()
    sp, so = f.pre_commanded.as_array(), f.post_commanded.as_array()
    tp = [tr.actors[n].mean(sp) for n in POLICIES]
    to = np.array([[tr.actors[n].mean(so) for n in POLICIES]] * len(deltas))
    to[:, POLICIES.index("cycloversion" if which == "cs" else "cyclovergence")] += deltas
    if buffers is not None:
        pre = eye_torsions(np.full(len(deltas), tp[0]), np.full(len(deltas), tp[1]))
        windows = event_windows(buffers, pre, eye_torsions(to[:, 0], to[:, 1]), interpolation=interpolation)
        x = input_vectors(*windows)
    else:
        (Rl, cl), (Rr, cr) = tr.head.poses(f.pre_actual, *tp)
        lp = render_window(f.scene, Rl, cl, project_to_eye(f.target_m, Rl, cl))
        rp = render_window(f.scene, Rr, cr, project_to_eye(f.target_m, Rr, cr))
        lo, ro = [], []
        for cs, cg in to:
            (Rl, cl), (Rr, cr) = tr.head.poses(f.post_actual, cs, cg)
            lo.append(render_window(f.scene, Rl, cl, PRINCIPAL_POINT))
            ro.append(render_window(f.scene, Rr, cr, PRINCIPAL_POINT))
        x = input_vectors(lp, np.array(lo), rp, np.array(ro))
    r = reward_from_errors({s: tr.gassoms[s].reconstruction_error(torch.from_numpy(x[s])) for s in SCALES})
    diffs.append(r - r[deltas == 0][0])
tr.source.close()
diffs = np.array(diffs)
print("deltas", deltas.tolist())
print("mean dR x1e3", np.round(diffs.mean(0) * 1e3, 2).tolist())
print("sem x1e3", np.round(diffs.std(0) / np.sqrt(len(diffs)) * 1e3, 2).tolist())
