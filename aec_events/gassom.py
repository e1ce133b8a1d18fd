"""GASSOM: generative adaptive subspace self-organizing map (paper §3.2, Eq. 3-6).

N two-dimensional subspaces B_k (orthonormal columns) sit on a square map. The output for a unit
input x is the vector of squared projection lengths P_k = ||B_k^T x||^2 (Eq. 3); the
reconstruction error is E = ||x||^2 - max_k P_k (Eq. 5-6). Learning follows the lab's GASSOM: a
hidden Markov chain over subspaces along each patch's sequence (the samples of a fixation), with
emission ``exp(-P/(2 sw^2)) exp(-(1-P)/(2 sn^2))`` and transition ``a/N + (1-a) G/rowsum``; the
forward filter's most probable subspace is the winner; every subspace moves towards the inputs in
a Gaussian map neighbourhood of the winner, then is re-orthonormalized.

Batching: one call takes a whole fixation (samples x patches x 400), so each stage is a few large
matrix products. The map's Gaussian kernel is separable, so the transition is two 30 x 30
products instead of a 900 x 900 one. A subspace's step is the mean of its neighbourhood-weighted
gradients when their weights sum above 1 (batch-SOM style), so the step size does not depend on
the batch size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, asdict

import numpy as np
import torch

torch.set_flush_denormal(True)  # shrinking neighbourhood weights underflow into slow denormals


@dataclass
class GassomParams:
    n_subspaces: int = 900
    dim: int = 400
    sigma_n: float = 0.2
    sigma_w: float = 2.0
    transition_sigma: float = 1.25
    transition_a: float = 0.4
    lr_start: float = 0.1     # lr(t) = (lr_start - lr_end) exp(-t/tau) + lr_end
    lr_end: float = 0.01
    nb_start: float = 5.0     # sigma_h(t) = (nb_start - nb_end) exp(-t/tau) + nb_end (map units)
    nb_end: float = 0.3
    tau: float = 5000.0       # in updates' samples along the sequence (iterations)
    weight_floor: float = 1e-4  # neighbourhood weights below this are dropped

    def __post_init__(self):
        side = math.isqrt(max(self.n_subspaces, 0))  # exact for any int (np.sqrt fails past int64)
        if self.n_subspaces < 1 or side * side != self.n_subspaces:
            raise ValueError(f"n_subspaces must be a square, got {self.n_subspaces}")
        if self.dim < 1:
            raise ValueError(f"dim must be >= 1, got {self.dim}")
        for name in ("sigma_n", "sigma_w", "transition_sigma", "nb_start", "nb_end", "tau"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("lr_start", "lr_end", "weight_floor"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.transition_a <= 1:
            raise ValueError(f"transition_a must be in [0, 1], got {self.transition_a}")


class Gassom:
    """One scale's GASSOM. ``bases`` is (dim, 2, N): the two basis vectors of every subspace,
    laid out so that one matrix product gives all projections; ``t`` counts learned samples."""

    def __init__(self, params: GassomParams | None = None, seed: int = 0):
        self.params = p = params or GassomParams()
        side = int(round(np.sqrt(p.n_subspaces)))  # a square: GassomParams checks it
        self.side = side
        g = torch.Generator().manual_seed(seed)
        self.bases = _orthonormalize(torch.randn(p.dim, 2, p.n_subspaces, generator=g))
        self.t = 0
        r = torch.arange(side, dtype=torch.float32)
        self._map_d2_1d = (r[:, None] - r[None, :]) ** 2  # squared distance along one map axis
        kernel = torch.exp(-self._map_d2_1d / (2 * p.transition_sigma ** 2))
        self._kernel_1d = kernel
        rowsum = kernel.sum(1)
        self._inv_rowsum = 1.0 / (rowsum[:, None] * rowsum[None, :]).reshape(-1)

    # --- Eq. 3, 5, 6 -----------------------------------------------------------------------
    def projections(self, x: torch.Tensor, inputs: torch.Tensor | None = None) -> torch.Tensor:
        """B_k^T x for inputs (..., dim): (..., 2, N). With ``inputs`` (d,), indices of input
        dimensions: for x (..., d), the projection of the vector that holds x there and 0
        elsewhere."""
        bases = self.bases if inputs is None else self.bases[inputs]
        c = x.reshape(-1, bases.shape[0]) @ bases.reshape(bases.shape[0], -1)
        return c.reshape(*x.shape[:-1], 2, self.params.n_subspaces)

    def energies(self, x: torch.Tensor) -> torch.Tensor:
        """Eq. 3: squared projection lengths (..., N)."""
        return energies_of(self.projections(x))

    def reconstruction_error(self, x: torch.Tensor, energies: torch.Tensor | None = None) -> torch.Tensor:
        """Eq. 5 with the best subspace of Eq. 6: ||x||^2 - max_k P_k."""
        energies = self.energies(x) if energies is None else energies
        return (x * x).sum(-1) - energies.max(-1).values

    # --- learning --------------------------------------------------------------------------
    def schedule(self) -> tuple[float, float]:
        p = self.params
        decay = float(np.exp(-self.t / p.tau))
        return (p.lr_start - p.lr_end) * decay + p.lr_end, (p.nb_start - p.nb_end) * decay + p.nb_end

    def transition(self, posterior: torch.Tensor, stay: torch.Tensor | None = None) -> torch.Tensor:
        """T^T p for posteriors (B, N) that sum to one: a/N + (1-a) G (p / rowsum). ``stay``
        (B, 1): each row's weight of the neighbourhood term instead of 1 - a (the event
        encoder's time-aware transition), the rest uniform."""
        a = self.params.transition_a
        q = (posterior * self._inv_rowsum).reshape(-1, self.side, self.side)
        q = self._kernel_1d @ q @ self._kernel_1d  # the kernel is symmetric
        if stay is not None:
            return (1 - stay) / self.params.n_subspaces + stay * q.reshape(posterior.shape)
        return a / self.params.n_subspaces + (1 - a) * q.reshape(posterior.shape)

    def emissions(self, energies: torch.Tensor) -> torch.Tensor:
        """The emission of each subspace for energies (..., N), up to a factor per input."""
        p = self.params
        # log e = -P/(2 sw^2) - (1-P)/(2 sn^2) = const + P (1/(2 sn^2) - 1/(2 sw^2))
        gain = 1 / (2 * p.sigma_n ** 2) - 1 / (2 * p.sigma_w ** 2)
        log_e = energies * gain
        return torch.exp(log_e - log_e.max(-1, keepdim=True).values)

    def forward_filter_winners(self, energies: torch.Tensor) -> torch.Tensor:
        """Most probable subspace at each step of sequences (T, B, N) -> (T, B) indices."""
        emissions = self.emissions(energies)  # of all steps at once; each step then only filters
        winners = []
        post = None
        for e in emissions:  # the sequence is one fixation: 10 steps
            post = e if post is None else self.transition(post).mul_(e)
            post = post / post.sum(-1, keepdim=True)
            winners.append(post.argmax(-1))
        return torch.stack(winners)

    def learn(self, x: torch.Tensor, projections: torch.Tensor, winners: torch.Tensor,
              energies: torch.Tensor | None = None) -> None:
        """One update from inputs (M, dim), their projections (M, 2, N) and winners (M,)."""
        if energies is None:
            energies = energies_of(projections)
        p = self.params
        lr, nb_sigma = self.schedule()
        if lr == 0:   # a frozen code: not even re-orthonormalized
            return
        table = torch.exp(-self._map_d2_1d / (2 * nb_sigma ** 2))
        table = torch.where(table >= p.weight_floor, table, torch.zeros((), dtype=table.dtype))
        reach = int((table[0] > 0).sum())  # map cells per axis a winner's neighbourhood touches
        if reach ** 2 <= p.n_subspaces // 50:
            self._learn_sparse(x, projections, winners, table, lr)
            return
        rows, cols = table[winners // self.side], table[winners % self.side]  # (M, side) each
        mass = (rows.T @ cols).reshape(-1)                               # sum_b h_bk
        weight = (rows[:, :, None] * cols[:, None, :]).reshape(len(winners), -1)  # h: (M, N)
        weight.mul_(energies.sqrt().add_(1e-6).reciprocal_())            # h / ||c||
        wc = torch.empty_like(projections)                                # (M, 2, N)
        torch.mul(weight, projections[:, 0], out=wc[:, 0])
        torch.mul(weight, projections[:, 1], out=wc[:, 1])
        toward_x = (x.T @ wc.reshape(len(x), -1)).reshape(p.dim, 2, -1)  # sum_b w x c^T
        # c = B^T x, so sum_b w c c^T = B^T sum_b w x c^T: 400 x 900 products, not 1000 x 900
        b0, b1 = self.bases[:, 0], self.bases[:, 1]
        moments = ((b0 * toward_x[:, 0]).sum(0), (b1 * toward_x[:, 0]).sum(0), (b1 * toward_x[:, 1]).sum(0))
        self._apply(slice(None), toward_x, moments, mass, lr)

    def _learn_sparse(self, x, projections, winners, table, lr) -> None:
        """Late in training a winner's neighbourhood is a few subspaces: the same update over
        the (sample, subspace) pairs with non-zero weight only, as one sparse product."""
        p = self.params
        offsets = torch.nonzero(table[0] > 0).squeeze(1)  # distances with non-zero weight
        dy, dx = torch.meshgrid(torch.cat([-offsets[1:].flip(0), offsets]),
                                torch.cat([-offsets[1:].flip(0), offsets]), indexing="ij")
        wy = winners[:, None] // self.side + dy.reshape(1, -1)
        wx = winners[:, None] % self.side + dx.reshape(1, -1)
        inside = (wy >= 0) & (wy < self.side) & (wx >= 0) & (wx < self.side)
        sample = torch.arange(len(winners))[:, None].expand_as(wy)[inside]
        wy, wx = wy[inside], wx[inside]
        subspace = wy * self.side + wx
        profile = table[0]  # weight by map distance along one axis
        h = profile[(wy - winners[sample] // self.side).abs()] * profile[(wx - winners[sample] % self.side).abs()]
        c = projections[sample, :, subspace]                              # (pairs, 2)
        wc = (h / (c.norm(dim=1) + 1e-6))[:, None] * c
        active, slot = torch.unique(subspace, return_inverse=True)
        k = len(active)
        rows = torch.cat([2 * slot, 2 * slot + 1])
        cols = torch.cat([sample, sample])
        weights = torch.sparse_coo_tensor(torch.stack([rows, cols]), torch.cat([wc[:, 0], wc[:, 1]]),
                                          (2 * k, len(x)), check_invariants=False)
        toward_x = torch.sparse.mm(weights, x).reshape(k, 2, p.dim).permute(2, 1, 0)
        zeros = torch.zeros(k, dtype=x.dtype)
        moments = tuple(zeros.index_add(0, slot, wc[:, i] * c[:, j]) for i, j in ((0, 0), (0, 1), (1, 1)))
        self._apply(active, toward_x, moments, zeros.index_add(0, slot, h), lr)

    def _apply(self, index, toward_x, moments, mass, lr) -> None:
        """B_k += lr / max(1, mass_k) * (sum_b w x c^T - B_k sum_b w c c^T), re-orthonormalized."""
        m00, m01, m11 = moments
        b = self.bases[:, :, index]
        b0, b1 = b[:, 0], b[:, 1]
        grad0 = toward_x[:, 0] - (b0 * m00 + b1 * m01)
        grad1 = toward_x[:, 1] - (b0 * m01 + b1 * m11)
        step = lr / torch.clamp(mass, min=1.0)
        self.bases[:, :, index] = _orthonormalize(torch.stack([b0 + grad0 * step, b1 + grad1 * step], 1))

    def step(self, x: torch.Tensor) -> torch.Tensor:
        """Encode a fixation's inputs (T, B, dim), learn from them, return the reconstruction
        errors (T, B) under the code that saw them."""
        c = self.projections(x)
        energies = energies_of(c)
        errors = (x * x).sum(-1) - energies.max(-1).values
        winners = self.forward_filter_winners(energies)
        n = self.params.n_subspaces
        self.learn(x.reshape(-1, self.params.dim), c.reshape(-1, 2, n), winners.reshape(-1),
                   energies.reshape(-1, n))
        self.t += x.shape[0]
        return errors

    def state_dict(self) -> dict:
        return {"params": asdict(self.params), "bases": self.bases.clone(), "t": self.t}

    @classmethod
    def from_state_dict(cls, state: dict) -> "Gassom":
        g = cls(GassomParams(**state["params"]))
        g.bases = state["bases"].clone()
        g.t = int(state["t"])
        return g


def energies_of(projections: torch.Tensor) -> torch.Tensor:
    """Eq. 3 from projections (..., 2, N): the squared lengths (..., N)."""
    c0, c1 = projections[..., 0, :], projections[..., 1, :]
    return c0 * c0 + c1 * c1


def _orthonormalize(bases: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt on the two basis vectors of every subspace (dim, 2, N)."""
    b0 = bases[:, 0]
    b0 = b0 / b0.norm(dim=0, keepdim=True).clamp_min(1e-12)
    b1 = bases[:, 1] - (b0 * bases[:, 1]).sum(0, keepdim=True) * b0
    b1 = b1 / b1.norm(dim=0, keepdim=True).clamp_min(1e-12)
    return torch.stack([b0, b1], 1)
