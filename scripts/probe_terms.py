"""Reward landscape along one term of the fit (Eq. 8) around the current policy of a checkpoint.

For each fixation (frozen code), the policy's torsion law plus delta x term(state) is applied at
the new gaze and at the pre-saccadic one, as a policy with that much more of the term would
command them; the paired reward difference to delta 0 is averaged over fixations. Terms are
Eq. 8's in radians: a (1), b (x), c (y), d (x^2), e (y^2), f (x y), with x the pan for Cs and
the vergence for Cg, y the tilt; deltas are changes of the coefficient (rad per rad^k).
    python scripts/probe_terms.py CHECKPOINT cs|cg a|b|c|d|e|f -0.05,0,0.05 [FIXATIONS]
"""
import sys

import numpy as np

from aec_events.metrics import FIT_TERMS
from probes import commands, frozen_run, policy_torsion, rewards

path, which, term = sys.argv[1], sys.argv[2], sys.argv[3]
deltas = np.array([float(d) for d in sys.argv[4].split(",")])
n_fix = int(sys.argv[5]) if len(sys.argv) > 5 else 100
if which not in ("cs", "cg") or term not in FIT_TERMS or not np.any(deltas == 0):
    sys.exit("usage: probe_terms.py CHECKPOINT cs|cg a|b|c|d|e|f DELTAS (with 0) [FIXATIONS]")


def term_deg(state_deg) -> float:
    """The term's value (rad) at a gaze (P, T, V deg), in degrees of torsion per unit coefficient."""
    pan, tilt, vergence = np.radians(state_deg)
    x, y = (pan if which == "cs" else vergence), tilt
    return float(np.degrees(dict(zip(FIT_TERMS, (1.0, x, y, x * x, y * y, x * y)))[term]))


index = 0 if which == "cs" else 1
tr, frozen = frozen_run(path)
diffs = []
for _ in range(n_fix):
    delivery = tr.source.next()
    states = delivery.joints_pre.as_array(), delivery.joints_post.as_array()
    pre, post = (np.array([policy_torsion(tr, s)] * len(deltas)) for s in states)
    pre[:, index] += deltas * term_deg(states[0])
    post[:, index] += deltas * term_deg(states[1])
    r = rewards(tr, frozen, delivery, commands(post, pre))
    diffs.append(r - r[deltas == 0][0])
tr.source.close()
diffs = np.array(diffs)
print("term", which, term, "deltas", deltas.tolist())
print("mean dR x1e3", np.round(diffs.mean(0) * 1e3, 3).tolist())
print("sem x1e3", np.round(diffs.std(0) / np.sqrt(len(diffs)) * 1e3, 3).tolist())
