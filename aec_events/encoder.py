"""The encoder's learning stage (paper §3.2-3.3): a GASSOM per scale encodes the input vectors
of a fixation's windows, learns from them, and scores each torsion command with its reward,
Eq. 7: R = -(1/2P) sum over scales and patches of the reconstruction error.

``Encoder`` learns from every fixation it scores; ``FrozenEncoder`` scores under a fixed code
(probes, evaluation).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from .gassom import Gassom, GassomParams
from .input_vectors import INPUT_DIM, PATCHES_PER_SCALE, SCALES, input_vectors
from .messages import Reward


def reward_from_errors(errors: dict[str, torch.Tensor]) -> np.ndarray:
    """Eq. 7 per sample from {scale: (samples, patches) errors}."""
    total = sum(e.sum(-1) for e in errors.values())
    return -(total / (len(errors) * PATCHES_PER_SCALE)).double().numpy()


class Encoder:
    """``seconds``: time spent making input vectors ("encode") and in the GASSOMs ("gassom")."""

    def __init__(self, n_subspaces: int, overrides: dict, seed: int):
        params = GassomParams(n_subspaces=n_subspaces, dim=INPUT_DIM, **overrides)
        self.gassoms = {s: Gassom(params, seed=int(seed) + i) for i, s in enumerate(SCALES)}
        self.seconds = {"encode": 0.0, "gassom": 0.0}

    def score(self, windows: np.ndarray, commands: list, t_us: int) -> list[Reward]:
        """The Rewards, stamped ``t_us``, of n commands from their (4, n, 110, 110) windows
        [L pre, L post, R pre, R post] (Eq. 2 per window, then Eq. 7)."""
        t0 = time.perf_counter()
        x = input_vectors(*windows)
        t1 = time.perf_counter()
        errors = {s: self.errors(s, torch.from_numpy(x[s])) for s in SCALES}
        scale_errors = torch.stack([e.mean(-1) for e in errors.values()], -1).double().numpy()
        rewards = reward_from_errors(errors)
        self.seconds["encode"] += t1 - t0
        self.seconds["gassom"] += time.perf_counter() - t1
        return [Reward(t_us, c.iteration, float(r), tuple(map(float, e)))
                for c, r, e in zip(commands, rewards, scale_errors)]

    def errors(self, scale: str, x: torch.Tensor) -> torch.Tensor:
        """Reconstruction errors (samples, patches) of one scale's inputs, learning from them."""
        return self.gassoms[scale].step(x)

    def state_dict(self) -> dict:
        return {"gassoms": {s: g.state_dict() for s, g in self.gassoms.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.gassoms = {s: Gassom.from_state_dict(g) for s, g in state["gassoms"].items()}


class FrozenEncoder(Encoder):
    """An encoder that scores without learning: the code stays as loaded."""

    @classmethod
    def of(cls, state: dict) -> "FrozenEncoder":
        """From a state dict holding ``gassoms`` (a training checkpoint, an encoder.pt)."""
        encoder = cls.__new__(cls)
        encoder.seconds = {"encode": 0.0, "gassom": 0.0}
        encoder.load_state_dict(state)
        return encoder

    def errors(self, scale: str, x: torch.Tensor) -> torch.Tensor:
        return self.gassoms[scale].reconstruction_error(x)
