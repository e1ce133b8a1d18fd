"""Reward landscape around the current policy of a checkpoint: paired differences per fixation.

For each fixation (frozen code), render the post-saccadic windows with the policy's torsion plus
a set of deltas on Cg (or Cs), and report the mean paired reward difference to delta 0.
"""
import sys, numpy as np, torch
from aec_events.embedded import EmbeddedTrainer, POLICIES
from aec_events.encoding import input_vectors, SCALES
from aec_events.geometry import PRINCIPAL_POINT
from emulator import render_window
from emulator.renderer import project_to_eye

path, which = sys.argv[1], sys.argv[2]
deltas = np.array([float(d) for d in sys.argv[3].split(",")])
n_fix = int(sys.argv[4]) if len(sys.argv) > 4 else 100
tr = EmbeddedTrainer.resume(path)
diffs = []
for _ in range(n_fix):
    f = tr.schedule.next_fixation()
    sp, so = f.pre_commanded.as_array(), f.post_commanded.as_array()
    tp = [tr.actors[n].mean(sp) for n in POLICIES]
    to = [tr.actors[n].mean(so) for n in POLICIES]
    (Rl, cl), (Rr, cr) = tr.head.poses(f.pre_actual, *tp)
    lp = render_window(f.scene, Rl, cl, project_to_eye(f.target_m, Rl, cl))
    rp = render_window(f.scene, Rr, cr, project_to_eye(f.target_m, Rr, cr))
    lo, ro = [], []
    for d in deltas:
        cs, cg = to[0] + (d if which == "cs" else 0), to[1] + (d if which == "cg" else 0)
        (Rl, cl), (Rr, cr) = tr.head.poses(f.post_actual, cs, cg)
        lo.append(render_window(f.scene, Rl, cl, PRINCIPAL_POINT)); ro.append(render_window(f.scene, Rr, cr, PRINCIPAL_POINT))
    x = input_vectors(lp, np.array(lo), rp, np.array(ro))
    err = sum(tr.gassoms[s].reconstruction_error(torch.from_numpy(x[s])).sum(-1) for s in SCALES) / 200
    r = -err.numpy()
    diffs.append(r - r[deltas == 0][0])
diffs = np.array(diffs)
print("deltas", deltas.tolist())
print("mean dR x1e3", np.round(diffs.mean(0) * 1e3, 2).tolist())
print("sem x1e3", np.round(diffs.std(0) / np.sqrt(len(diffs)) * 1e3, 2).tolist())
