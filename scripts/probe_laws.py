"""Paired reward of torsion laws under a checkpoint's frozen code.

For each fixation the same scene and gaze are rendered under several laws (pre- and
post-saccadic torsion both from the law), and the reward is compared with the policy's own.
    python scripts/probe_laws.py CHECKPOINT [FIXATIONS]
"""
import sys
import numpy as np
import torch
from aec_events.embedded import EmbeddedTrainer
from aec_events.encoder import reward_from_errors
from aec_events.input_vectors import input_vectors, SCALES
from aec_events.geometry import PRINCIPAL_POINT, listing_l2
from emulator import render_window
from emulator.renderer import project_to_eye

tr = EmbeddedTrainer.resume(sys.argv[1])
n_fix = int(sys.argv[2]) if len(sys.argv) > 2 else 100
o = tr.config.offset_deg
pol = lambda s: (tr.actors["cycloversion"].mean(s), tr.actors["cyclovergence"].mean(s))
l2 = lambda s: tuple(float(v) for v in listing_l2(*s, o))
laws = {
    "policy": pol,
    "Cs policy, Cg L2": lambda s: (pol(s)[0], l2(s)[1]),
    "Cs L2, Cg policy": lambda s: (l2(s)[0], pol(s)[1]),
    "Cs 0, Cg policy": lambda s: (0.0, pol(s)[1]),
    "L2 both": l2,
    "Cs 0, Cg -o": lambda s: (0.0, -o),
}
out = {k: [] for k in laws}
for _ in range(n_fix):
    f = tr.schedule.next_fixation()
    sp, so = f.pre_commanded.as_array(), f.post_commanded.as_array()
    for name, law in laws.items():
        (Rl, cl), (Rr, cr) = tr.head.poses(f.pre_actual, *law(sp))
        lp = render_window(f.scene, Rl, cl, project_to_eye(f.target_m, Rl, cl))
        rp = render_window(f.scene, Rr, cr, project_to_eye(f.target_m, Rr, cr))
        (Rl, cl), (Rr, cr) = tr.head.poses(f.post_actual, *law(so))
        lo = render_window(f.scene, Rl, cl, PRINCIPAL_POINT)
        ro = render_window(f.scene, Rr, cr, PRINCIPAL_POINT)
        x = input_vectors(lp, lo, rp, ro)
        out[name].append(float(reward_from_errors({s: tr.gassoms[s].reconstruction_error(torch.from_numpy(x[s])) for s in SCALES})))
base = np.array(out["policy"])
for name, r in out.items():
    d = np.array(r) - base
    print(f"{name:<20} dR vs policy x1e3: {d.mean() * 1e3:+.2f} +- {d.std() / np.sqrt(len(d)) * 1e3:.2f}")
