import numpy as np
import torch

from aec_events.gassom import Gassom, GassomParams


def planted_sequences(rng, basis, steps=10, batch=50, noise=0.05):
    """Sequences whose samples lie (up to noise) in one of the planted 2-D subspaces."""
    which = rng.integers(len(basis), size=batch)
    coef = rng.normal(size=(steps, batch, 2))
    x = np.einsum("tbi,bdi->tbd", coef, basis[which]) + noise * rng.normal(size=(steps, batch, basis.shape[1]))
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return torch.tensor(x, dtype=torch.float32)


def planted_basis(rng, n, dim):
    return np.linalg.qr(rng.normal(size=(dim, 2 * n)))[0].T.reshape(n, 2, dim).transpose(0, 2, 1)


def overlaps(planted, g):
    """||P_k^T B_n||_F^2 for every planted k and learned n: 2 when the planes coincide."""
    return np.array([[np.linalg.norm(planted[k].T @ g.bases[:, :, n].numpy()) ** 2
                      for n in range(g.params.n_subspaces)] for k in range(len(planted))])


def test_gassom_learns_a_planted_subspace(rng):
    dim = 24
    planted = planted_basis(rng, 1, dim)
    g = Gassom(GassomParams(n_subspaces=4, dim=dim, tau=1000, lr_start=0.3, nb_start=1.0, nb_end=0.2), seed=0)
    test = planted_sequences(rng, planted, batch=200)
    before = g.reconstruction_error(test).mean().item()
    assert overlaps(planted, g).max() < 1.0
    for _ in range(100):
        g.step(planted_sequences(rng, planted))
    after = g.reconstruction_error(test).mean().item()
    # the floor: the planted plane's own error on the noisy test inputs
    t = test.reshape(-1, dim).numpy()
    floor = float(np.mean(1 - np.linalg.norm(t @ planted[0], axis=1) ** 2))
    assert before > 0.5 and after < 1.2 * floor
    assert overlaps(planted, g).max() > 1.95


def test_gassom_learns_several_planted_subspaces(rng):
    dim = 24
    planted = planted_basis(rng, 4, dim)
    g = Gassom(GassomParams(n_subspaces=16, dim=dim, tau=1000, nb_start=2.0, nb_end=0.2,
                            lr_start=0.5, lr_end=0.05), seed=0)
    test = planted_sequences(rng, planted, batch=200)
    before = g.reconstruction_error(test).mean().item()
    for _ in range(150):
        g.step(planted_sequences(rng, planted))
    after = g.reconstruction_error(test).mean().item()
    assert after < 0.2 * before
    assert (overlaps(planted, g).max(1) > 1.9).sum() >= 3


def test_bases_stay_orthonormal_and_errors_bounded(rng):
    g = Gassom(GassomParams(n_subspaces=25, dim=40), seed=1)
    for _ in range(5):
        x = torch.tensor(rng.normal(size=(10, 30, 40)), dtype=torch.float32)
        x /= x.norm(dim=-1, keepdim=True)
        errors = g.step(x)
        assert torch.all((errors >= -1e-5) & (errors <= 1 + 1e-5))
    gram = torch.einsum("din,djn->nij", g.bases, g.bases)
    assert torch.allclose(gram, torch.eye(2).expand_as(gram), atol=1e-5)


def test_sparse_update_equals_dense(rng):
    """Late in training the update runs on the non-zero neighbourhood only: same result."""
    params = GassomParams(n_subspaces=100, dim=40, nb_start=0.35, nb_end=0.35)
    x = torch.tensor(rng.normal(size=(10, 30, 40)), dtype=torch.float32)
    x /= x.norm(dim=-1, keepdim=True)
    sparse = Gassom(params, seed=2)
    dense = Gassom(params, seed=2)
    c = dense.projections(x).reshape(-1, 2, 100)
    winners = dense.forward_filter_winners((c * c).sum(1).reshape(10, 30, 100)).reshape(-1)
    sparse.learn(x.reshape(-1, 40), c, winners)
    dense.params.weight_floor = 1e-4
    table = torch.exp(-dense._map_d2_1d / (2 * 0.35 ** 2))
    table = torch.where(table >= 1e-4, table, torch.zeros(()))
    h = (table[winners // 10][:, :, None] * table[winners % 10][:, None, :]).reshape(len(winners), -1)
    c0, c1 = c[:, 0], c[:, 1]
    w = h / (torch.sqrt(c0 * c0 + c1 * c1) + 1e-6)
    toward = (x.reshape(-1, 40).T @ torch.stack([w * c0, w * c1], 1).reshape(len(winners), -1)).reshape(40, 2, -1)
    dense._apply(slice(None), toward, ((w * c0 * c0).sum(0), (w * c0 * c1).sum(0), (w * c1 * c1).sum(0)),
                 h.sum(0), dense.schedule()[0])
    assert torch.allclose(sparse.bases, dense.bases, atol=1e-6)
    assert not torch.allclose(sparse.bases, Gassom(params, seed=2).bases)
