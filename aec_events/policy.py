"""The two torsion policies (paper §3.3): cycloversion and cyclovergence nets.

Each is 3 -> 10 tanh -> 1 linear from the efference copy s = (P, T, V) (degrees, scaled to order
one) to the mean torsion in degrees; actions are drawn from N(mean, sigma^2) during training and
the mean is the policy at test.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

# Input scaling: P and T span +-20-25 deg, V 3-15 deg (centre 9, half-range 6).
STATE_CENTRE_DEG = (0.0, 0.0, 9.0)
STATE_SCALE_DEG = (20.0, 20.0, 6.0)
HIDDEN = 10


class TorsionNet(nn.Module):
    """``anchor_primary``: output net(P, T, V) - net(0, 0, V), i.e. torsion relative to the
    primary position (straight ahead). Listing's law fixes torsion there to zero; the reward
    cannot (a constant cycloversion rotates pre- and post-saccadic images alike and costs
    almost nothing), so the cycloversion net carries it as an inductive bias."""

    def __init__(self, hidden: int = HIDDEN, generator: torch.Generator | None = None,
                 output_init_std: float = 0.1, anchor_primary: bool = False):
        super().__init__()
        self.anchor_primary = anchor_primary
        self.hidden = nn.Linear(3, hidden)
        self.out = nn.Linear(hidden, 1)
        self.register_buffer("centre", torch.tensor(STATE_CENTRE_DEG))
        self.register_buffer("scale", torch.tensor(STATE_SCALE_DEG))
        with torch.no_grad():  # "all parameters random at start", drawn from the run's seed
            bound = 1 / np.sqrt(3)
            self.hidden.weight.uniform_(-bound, bound, generator=generator)
            self.hidden.bias.uniform_(-bound, bound, generator=generator)
            self.out.weight.normal_(0.0, output_init_std, generator=generator)
            self.out.bias.zero_()

    def forward(self, state_deg: torch.Tensor) -> torch.Tensor:
        """Mean torsion (degrees) for states (..., 3) = (P, T, V) in degrees."""
        mean = self._raw(state_deg)
        if self.anchor_primary:
            primary = torch.zeros_like(state_deg)
            primary[..., 2] = state_deg[..., 2]
            mean = mean - self._raw(primary)
        return mean

    def _raw(self, state_deg: torch.Tensor) -> torch.Tensor:
        z = (state_deg - self.centre) / self.scale
        return self.out(torch.tanh(self.hidden(z))).squeeze(-1)


def parameters_vector(net: nn.Module) -> torch.Tensor:
    return torch.nn.utils.parameters_to_vector(net.parameters()).detach().clone()


def load_parameters_vector(net: nn.Module, vector: torch.Tensor) -> None:
    torch.nn.utils.vector_to_parameters(vector, net.parameters())
