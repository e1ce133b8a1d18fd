"""The torsion controller (DESIGN §2, right column; paper §3.4): two policies, their sampling
and the actor-only natural-gradient update from one fixation's rewards.

For each fixation it draws ``n`` torsion samples at the new gaze (and, for the policies in
``explore_pre``, at the pre-saccadic gaze; the others hold their mean there), then learns from
the samples' rewards with the fixation baseline (learner.fixation_advantages), the explored
pre-saccadic torsion credited at its own state in the same regression.
"""

from __future__ import annotations

import numpy as np
import torch

from .geometry import eye_torsions as _eye_torsions
from .learner import ActorParams, NaturalActor, fixation_advantages, natural_gradient_update

POLICIES = ("cycloversion", "cyclovergence")
EXPLORED = {"none": (), "cycloversion": ("cycloversion",), "both": POLICIES}
LEARNED = {"both": POLICIES, "cycloversion": ("cycloversion",), "cyclovergence": ("cyclovergence",)}

# Per-policy defaults, measured (README, "How the defaults were chosen"): cyclovergence has a
# strong signal and must travel 15 deg, and only the Fisher estimate over many fixations
# learns its vergence dependence (V T / 2, not a mean-vergence c T); cycloversion has a weak
# one, is anchored at the primary position and learned best from each fixation alone.
POLICY_DEFAULTS = {"cycloversion": {"lr_actor": 20.0, "anchor_primary": True},
                   "cyclovergence": {"lr_actor": 20.0, "estimator": "fisher"}}


def actor_params(overrides: dict, policy: str) -> ActorParams:
    """Per-policy defaults, then shared overrides ``key``, then per-policy ones ``policy.key``
    (e.g. ``cycloversion.lr_actor``)."""
    shared = {k: v for k, v in overrides.items() if "." not in k}
    own = {k.split(".", 1)[1]: v for k, v in overrides.items() if k.startswith(policy + ".")}
    return ActorParams(**{**POLICY_DEFAULTS[policy], **shared, **own})


def eye_torsions(samples: dict) -> tuple[np.ndarray, np.ndarray]:
    """(C_L, C_R) per sample from {policy: (mean, actions)} (Eq. 4)."""
    return _eye_torsions(samples["cycloversion"][1], samples["cyclovergence"][1])


class Controller:
    """``learned``: the policies that explore and learn; another one is held at zero torsion
    (the paper's real-robot experiment learns cyclovergence alone)."""

    def __init__(self, actor_overrides: dict, explore_pre: str, seed: int, learn: str = "both"):
        self.generator = torch.Generator().manual_seed(int(seed))
        self.actors = {name: NaturalActor(actor_params(actor_overrides, name), generator=self.generator)
                       for name in POLICIES}
        self.learned = LEARNED[learn]
        self.explored_pre = tuple(p for p in EXPLORED[explore_pre] if p in self.learned)

    def torsion_samples(self, state_pre, state_post, n: int):
        """({policy: (mean, n actions)} at the pre-saccadic gaze, the same at the new gaze)."""
        post = {name: (self.actors[name].sample(state_post, n, self.generator) if name in self.learned
                       else (0.0, np.zeros(n))) for name in POLICIES}
        pre = {name: self._pre(name, state_pre, n) for name in POLICIES}
        return pre, post

    def _pre(self, name: str, state_pre, n: int):
        if name not in self.learned:
            return 0.0, np.zeros(n)
        if name in self.explored_pre:
            return self.actors[name].sample(state_pre, n, self.generator)
        mu = self.actors[name].mean(state_pre)
        return mu, np.full(n, mu)

    def learn(self, state_pre, state_post, samples_pre: dict, samples: dict, rewards) -> None:
        learned, explored = self.learned, self.explored_pre
        pre = ((tuple(learned.index(p) for p in explored), state_pre,
                [samples_pre[p][0] for p in explored], [samples_pre[p][1] for p in explored]),)
        natural_gradient_update([self.actors[p] for p in learned], state_post,
                                [samples[p][0] for p in learned], [samples[p][1] for p in learned],
                                fixation_advantages(rewards), more=pre if explored else ())

    def state_dict(self) -> dict:
        return {"actors": {name: a.state_dict() for name, a in self.actors.items()},
                "torch_rng": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        for name, a in state["actors"].items():
            self.actors[name].load_state_dict(a)
        self.generator.set_state(state["torch_rng"])
