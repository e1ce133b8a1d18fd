"""The learner alone on a synthetic reward with known optimum:
R = -k_cs (a_s - Cs* - xi_s)^2 - k_cg (a_g - Cg* - xi_g)^2 + fixation nuisance + sample noise,
states drawn like training; xi: each fixation's own best torsion about Listing's law (N(0, xi_cs)
and N(0, xi_cg) deg), as a scene prefers some torsion by chance. Shows whether the actor can learn Listing-shaped policies at the reward's real
scale (k ~ 1-2e-3 per deg^2, as probe_reward.py measures), and how well the fits' f settle (the
RMSE and f of the averaged policies along the run). ``ramp=F`` models a code that matures
during training: both curvatures grow linearly from 0 to their values over the first F
fixations (a GASSOM that learns slowly gives a weak torsion signal early on). At the end it
prints the policies as evaluation takes them: the mean of the averaged parameters' snapshots
(119 over the run) of its last quarter.
    python scripts/synthetic_learner.py [fixations=N] [offset=O] [seed=S] [k=..] [k_cs=..]
                 [k_cg=..] [samples=N] [pairs=1] [noise=..] [xi_cs=..] [xi_cg=..] [ramp=F]
                 [states=POLICY_FILE] [area=1] [ACTOR_KEY=VALUE ...]   (as --actor of train)
``states=POLICY_FILE``: the gaze of each fixation is the one that run visited, in its order
(the world's saccades instead of independent uniform ones). ``area=1`` (with ``pairs=1``): each
saccade asks for the cycloversion change that makes the target's pre- and post-saccadic images
agree, Listing's change plus minus half the cross product of the two gaze vectors (pan, tilt in
rad) -- the torsion a minimal rotation of the eye adds (docs/experiments.md)."""
import sys
import numpy as np
import torch
from aec_events.controller import POLICIES, actor_params
from aec_events.geometry import listing_l2
from aec_events.learner import NaturalActor, fixation_advantages, natural_gradient_update
from aec_events.metrics import evaluation_grid, l2_shape
from aec_events.policy_file import TAIL_FRACTION, _net, net_means
from saccade_geometry import second_order_torsion   # scripts/, beside this one

overrides = dict(kv.split("=") for kv in sys.argv[1:] if "=" in kv)
def _value(k, v):
    if k == "anchor_primary":
        return v == "1"
    try:
        return float(v)
    except ValueError:
        return v


overrides = {k: _value(k, v) for k, v in overrides.items()}
k_curv = float(overrides.pop("k", 2e-3))
k_cs = float(overrides.pop("k_cs", k_curv))
k_cg = float(overrides.pop("k_cg", k_curv))
ramp = float(overrides.pop("ramp", 0))
noise = float(overrides.pop("noise", 3e-3))
xi = float(overrides.pop("xi_cs", 0.0)), float(overrides.pop("xi_cg", 0.0))
fixations = int(overrides.pop("fixations", 3000))
pairs = bool(float(overrides.pop("pairs", 0)))  # the cycloversion scored on its pre/post change
n_samples = int(overrides.pop("samples", 10))   # torsion samples a fixation (training: iterations_per_fixation)
o = float(overrides.pop("offset", 0.0))
seed = int(overrides.pop("seed", 0))
visited = overrides.pop("states", None)
area = bool(float(overrides.pop("area", 0)))
if visited is not None:
    visited = torch.load(visited, weights_only=False)["visited_states"].numpy().astype(float)
    fixations = min(fixations, len(visited))
rng = np.random.default_rng(seed)
gen = torch.Generator().manual_seed(seed)
actors = {n: NaturalActor(actor_params(overrides, n), generator=gen) for n in POLICIES}
grid = evaluation_grid(15)
snapshots = {n: [] for n in POLICIES}   # the averaged parameters, as training keeps them


def report(label, cs_net, cg_net, terms=False):
    (cs, f_cs), (cg, f_cg) = (l2_shape(n, net_means(net, grid), grid, o) for n, net in zip(POLICIES, (cs_net, cg_net)))
    print(f"{label}: Cs RMSE {cs:.2f} f {f_cs['f']:+.2f}  Cg RMSE {cg:.2f} f {f_cg['f']:+.2f}"
          + (f"  (Cs fit {' '.join(f'{k} {v:+.3f}' for k, v in f_cs.items())})" if terms else ""))


state = None
for f in range(fixations):
    s = visited[f] if visited is not None else np.array([rng.uniform(-25, 25), rng.uniform(-25, 25), rng.uniform(3, 15)])
    s_pre, state = (state if state is not None else s), s   # a saccade from the last gaze to s
    target = np.asarray(listing_l2(*s, o)) + (rng.normal(size=2) * xi if any(xi) else 0.0)
    samples = {n: actors[n].sample(s, n_samples, gen) for n in POLICIES}
    maturity = min(1.0, (f + 1) / ramp) if ramp > 0 else 1.0
    cs_error, more = samples["cycloversion"].actions - target[0], ()
    if pairs:   # the eyes compare the pre- with the post-saccadic view: only the change is scored
        pre = actors["cycloversion"].sample(s_pre, n_samples, gen)
        cs_error = cs_error - (pre.actions - listing_l2(*s_pre, o)[0])
        if area:
            cs_error = cs_error - second_order_torsion(s_pre[:2], s[:2])
        more = (((0,), s_pre, [pre.mean], [pre.actions]),)
    r = -maturity * (k_cs * cs_error ** 2 + k_cg * (samples["cyclovergence"].actions - target[1]) ** 2)
    r = r + noise * rng.normal(size=n_samples) + 0.1 * rng.normal()
    natural_gradient_update([actors[n] for n in POLICIES], s, [samples[n].mean for n in POLICIES],
                            [samples[n].actions for n in POLICIES], fixation_advantages(r), more=more)
    if (f + 1) % max(1, fixations // 119) == 0:
        for n in POLICIES:
            snapshots[n].append(actors[n].average.clone())
    if (f + 1) % (fixations // 20) == 0:
        report(f"fixation {f + 1}", *(actors[n].averaged_net() for n in POLICIES))
for fraction in (TAIL_FRACTION, 0.5):   # the evaluated average, and a longer one beside it
    tail = {n: torch.stack(v[int((1 - fraction) * len(v)):]).mean(0) for n, v in snapshots.items()}
    label = "evaluated (last-quarter average)" if fraction == TAIL_FRACTION else f"last-{fraction:g} average"
    report(label, *(_net(tail[n], actors[n].params.anchor_primary) for n in POLICIES), terms=True)
