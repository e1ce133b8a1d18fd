"""The encoder's learning stage (DESIGN §2, middle column; paper §3.2-3.3): a GASSOM per scale
encodes the input vectors of a fixation's samples, learns from them, and returns each sample's
reward, Eq. 7: R = -(1/2P) sum over scales and patches of the reconstruction error.
"""

from __future__ import annotations

import numpy as np
import torch

from .input_vectors import INPUT_DIM, PATCHES_PER_SCALE, SCALES, input_vectors
from .gassom import Gassom, GassomParams


def reward_from_errors(errors: dict[str, torch.Tensor]) -> np.ndarray:
    """Eq. 7 per sample from {scale: (samples, patches) errors}."""
    total = sum(e.sum(-1) for e in errors.values())
    return -(total / (len(errors) * PATCHES_PER_SCALE)).double().numpy()


class Encoder:
    def __init__(self, n_subspaces: int, overrides: dict, seed: int):
        params = GassomParams(n_subspaces=n_subspaces, dim=INPUT_DIM, **overrides)
        self.gassoms = {s: Gassom(params, seed=int(seed) + i) for i, s in enumerate(SCALES)}
        self.scale_errors = np.zeros((0, len(SCALES)))  # of the last step: (samples, scales)

    def vectors(self, windows: np.ndarray) -> dict:
        """Eq. 2 for (4, n, 110, 110) windows [L pre, L post, R pre, R post]."""
        return input_vectors(*windows)

    def step(self, vectors: dict) -> np.ndarray:
        """Encode and learn one fixation's samples; their rewards."""
        errors = {s: self.gassoms[s].step(torch.from_numpy(vectors[s])) for s in SCALES}
        self.scale_errors = torch.stack([e.mean(-1) for e in errors.values()], -1).double().numpy()
        return reward_from_errors(errors)

    def state_dict(self) -> dict:
        return {"gassoms": {s: g.state_dict() for s, g in self.gassoms.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.gassoms = {s: Gassom.from_state_dict(g) for s, g in state["gassoms"].items()}
