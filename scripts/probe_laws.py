"""Paired reward of torsion laws under a checkpoint's frozen code.

For each fixation the same scene and gaze are rendered under several laws (pre- and
post-saccadic torsion both from the law), and the reward is compared with the policy's own.
    python scripts/probe_laws.py CHECKPOINT [FIXATIONS]
"""
import sys

import numpy as np

from aec_events.geometry import listing_l2
from probes import commands, frozen_run, policy_torsion, rewards

tr, frozen = frozen_run(sys.argv[1])
n_fix = int(sys.argv[2]) if len(sys.argv) > 2 else 100
o = tr.config.offset_deg
pol = lambda s: policy_torsion(tr, s)  # noqa: E731
l2 = lambda s: tuple(float(v) for v in listing_l2(*s, o))  # noqa: E731
laws = {
    "policy": pol,
    "Cs policy, Cg L2": lambda s: (pol(s)[0], l2(s)[1]),
    "Cs L2, Cg policy": lambda s: (l2(s)[0], pol(s)[1]),
    "Cs 0, Cg policy": lambda s: (0.0, pol(s)[1]),
    "L2 both": l2,
    "Cs 0, Cg -o": lambda s: (0.0, -o),
}
out = []
for _ in range(n_fix):
    delivery = tr.source.next()
    sp, so = delivery.joints_pre.as_array(), delivery.joints_post.as_array()
    out.append(rewards(tr, frozen, delivery, commands([law(so) for law in laws.values()],
                                                      [law(sp) for law in laws.values()])))
tr.source.close()
d = np.array(out) - np.array(out)[:, [0]]
for name, col in zip(laws, d.T):
    print(f"{name:<20} dR vs policy x1e3: {col.mean() * 1e3:+.2f} +- {col.std() / np.sqrt(len(col)) * 1e3:.2f}")
