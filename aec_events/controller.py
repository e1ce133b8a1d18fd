"""The torsion controller (paper §3.4): two policies, their sampling, and the actor-only
natural-gradient update from one fixation's rewards.

For each fixation, given its pre- and post-saccadic ``Joints``, it draws ``n`` torsion samples
at the new gaze (and, for the policies in ``explore_pre``, at the pre-saccadic gaze; the others
hold their mean there) and returns them as ``n`` ``TorsionCommand``s. Given the ``n``
``Reward``s of those commands it learns with the fixation baseline
(learner.fixation_advantages), the explored pre-saccadic torsion credited at its own state in
the same regression.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .learner import ActorParams, NaturalActor, PolicySample, fixation_advantages, natural_gradient_update
from .messages import Joints, Reward, TorsionCommand

POLICIES = ("cycloversion", "cyclovergence")
EXPLORED = {"none": (), "cycloversion": ("cycloversion",), "both": POLICIES}
LEARNED = {"both": POLICIES, "cycloversion": ("cycloversion",), "cyclovergence": ("cyclovergence",)}

# Per-policy defaults (docs/defaults.md): the cyclovergence has a strong signal, must travel
# the whole offset and needs the Fisher estimate over many fixations to learn its vergence
# dependence; the cycloversion has a weak one, is anchored at the primary position and is
# learned best from each fixation alone.
POLICY_DEFAULTS = {"cycloversion": {"lr_actor": 20.0, "anchor_primary": True},
                   "cyclovergence": {"lr_actor": 20.0, "estimator": "fisher"}}


def actor_params(overrides: dict, policy: str) -> ActorParams:
    """Per-policy defaults, then shared overrides ``key``, then per-policy ones ``policy.key``
    (e.g. ``cycloversion.lr_actor``)."""
    shared = {k: v for k, v in overrides.items() if "." not in k}
    own = {k.split(".", 1)[1]: v for k, v in overrides.items() if k.startswith(policy + ".")}
    return ActorParams(**{**POLICY_DEFAULTS[policy], **shared, **own})


@dataclass(frozen=True)
class FixationSamples:
    """A fixation's torsion samples: each policy's at the pre-saccadic gaze and at the new one,
    and the two commanded gazes (P, T, V in deg) they were drawn at."""
    fixation: int
    state_pre: np.ndarray
    state_post: np.ndarray
    pre: dict[str, PolicySample]
    post: dict[str, PolicySample]


def torsion_commands(samples: FixationSamples, t_us: int) -> list[TorsionCommand]:
    """The samples as the commands of iterations k n .. k n + n - 1 of fixation k."""
    k = samples.fixation
    (cs_pre, cg_pre), (cs, cg) = ([s[p].actions for p in POLICIES] for s in (samples.pre, samples.post))
    n = len(cs)
    return [TorsionCommand(t_us, k * n + i, float(cs[i]), float(cg[i]), float(cs_pre[i]),
                           float(cg_pre[i]), k) for i in range(n)]


class Controller:
    """``learned``: the policies that explore and learn; another one is held at zero torsion
    (the paper's real-robot experiment learns cyclovergence alone). ``pending``: the samples of
    the fixations commanded and not yet learned, by fixation."""

    def __init__(self, actor_overrides: dict, explore_pre: str, seed: int, learn: str = "both",
                 samples_per_fixation: int = 10):
        self.generator = torch.Generator().manual_seed(int(seed))
        self.actors = {name: NaturalActor(actor_params(actor_overrides, name), generator=self.generator)
                       for name in POLICIES}
        self.learned = LEARNED[learn]
        self.explored_pre = tuple(p for p in EXPLORED[explore_pre] if p in self.learned)
        self.samples_per_fixation = samples_per_fixation
        self.pending: dict[int, FixationSamples] = {}

    # --- messages -------------------------------------------------------------------------------
    def commands(self, pre: Joints, post: Joints) -> list[TorsionCommand]:
        """The torsion commands of the fixation that ``post`` begins."""
        samples = self.sample(post.fixation, pre.as_array(), post.as_array())
        self.pending[post.fixation] = samples
        return torsion_commands(samples, post.t_us)

    def learn(self, rewards: list[Reward]) -> FixationSamples:
        """Learn from the rewards of one fixation's commands (one per iteration, any order);
        the samples they scored."""
        n = self.samples_per_fixation
        k = rewards[0].iteration // n
        by_iteration = {r.iteration - k * n: r.reward for r in rewards}
        if sorted(by_iteration) != list(range(n)):
            raise ValueError(f"fixation {k}: rewards of iterations {sorted(r.iteration for r in rewards)}, "
                             f"expected {k * n}..{k * n + n - 1}")
        samples = self.pending.pop(k)
        self.update(samples, np.array([by_iteration[i] for i in range(n)]))
        return samples

    def forget(self, before: int) -> list[int]:
        """Drop the pending samples of the fixations before ``before`` (their rewards will never
        come); their ids."""
        gone = [k for k in self.pending if k < before]
        for k in gone:
            del self.pending[k]
        return gone

    # --- sampling and learning ------------------------------------------------------------------
    def sample(self, fixation: int, state_pre, state_post) -> FixationSamples:
        n = self.samples_per_fixation
        post = {name: (self.actors[name].sample(state_post, n, self.generator)
                       if name in self.learned else PolicySample(0.0, np.zeros(n))) for name in POLICIES}
        pre = {name: self._pre(name, state_pre, n) for name in POLICIES}
        return FixationSamples(fixation, np.asarray(state_pre), np.asarray(state_post), pre, post)

    def _pre(self, name: str, state_pre, n: int) -> PolicySample:
        if name not in self.learned:
            return PolicySample(0.0, np.zeros(n))
        if name in self.explored_pre:
            return self.actors[name].sample(state_pre, n, self.generator)
        mu = self.actors[name].mean(state_pre)
        return PolicySample(mu, np.full(n, mu))

    def update(self, samples: FixationSamples, rewards: np.ndarray) -> None:
        learned, explored = self.learned, self.explored_pre
        pre = ((tuple(learned.index(p) for p in explored), samples.state_pre,
                [samples.pre[p].mean for p in explored], [samples.pre[p].actions for p in explored]),)
        natural_gradient_update([self.actors[p] for p in learned], samples.state_post,
                                [samples.post[p].mean for p in learned],
                                [samples.post[p].actions for p in learned],
                                fixation_advantages(rewards), more=pre if explored else ())

    def state_dict(self) -> dict:
        return {"actors": {name: a.state_dict() for name, a in self.actors.items()},
                "torch_rng": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        for name, a in state["actors"].items():
            self.actors[name].load_state_dict(a)
        self.generator.set_state(state["torch_rng"])
