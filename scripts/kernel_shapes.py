"""How a per-fixation update spreads over the gaze space: a fixation that changes the
cycloversion by c at its state s changes it by c K(s', s) / K(s, s) at every other state s'.
K is the net's kernel g(s')^T M^-1 g(s) (g = dmu/dtheta): M = I for the Euclidean minimum norm
(``estimator=fixation``), M = the states' Fisher plus its ridge for ``fixation_fisher``. Over
uniformly drawn gazes the mean step removes a fraction q of an error of shape h per fixation
(x lr x the reward's curvature), q = h^T A h / h^T h with A = K diag(1 / K(s, s)) / n: printed
for the shapes of the fit (constant, pan, tilt, pan^2, tilt^2, pan x tilt: Listing's law) at the
run's initial weights and at the snapshots nearest the given iterations.

    python scripts/kernel_shapes.py POLICY_FILE [ITERATION ...]   (default 30000)
"""
import sys

import numpy as np
import torch

from aec_events.build import build_controller
from aec_events.config import TrainConfig
from aec_events.learner import ridged, state_gradients
from aec_events.policy import TorsionNet, load_parameters_vector
from aec_events.policy_file import load_policy

rng = np.random.default_rng(0)
N = 600
STATES = np.c_[rng.uniform(-20, 20, N), rng.uniform(-20, 20, N), rng.uniform(3, 15, N)]
P, T = np.radians(STATES[:, 0]), np.radians(STATES[:, 1])
SHAPES = {"const": np.ones(N), "pan": P, "tilt": T, "pan^2": P ** 2, "tilt^2": T ** 2, "pan x tilt": P * T}


def removed_fractions(g: np.ndarray, ridge: float | None) -> dict:
    """q of each shape; ``ridge`` None: the Euclidean kernel, else the Fisher metric's ridge
    (relative to its mean diagonal)."""
    kernel = g @ g.T if ridge is None else g @ np.linalg.solve(ridged(g.T @ g / N, ridge), g.T)
    a = kernel / np.diag(kernel)[None, :] / N
    return {k: float(h @ a @ h / (h @ h)) for k, h in SHAPES.items()}


def main() -> None:
    policy = load_policy(sys.argv[1])
    wanted = [int(v) for v in sys.argv[2:]] or [30000]
    config = TrainConfig.from_dict(policy.config)
    initial = build_controller(config).actors["cycloversion"]
    ridge = initial.params.fisher_damping
    nets = [("initial", initial.net)]
    iterations = np.asarray(policy.snapshots["iteration"])
    for it in wanted:
        k = int(np.argmin(np.abs(iterations - it)))
        net = TorsionNet(anchor_primary=initial.net.anchor_primary)
        load_parameters_vector(net, torch.as_tensor(policy.snapshots["cycloversion"][k]).float())
        nets.append((f"{iterations[k]}", net))
    print(f"{sys.argv[1]}: the fraction of an error of each shape one fixation removes (x lr x curvature)")
    print(f"{'weights':>8} {'kernel':>16} " + " ".join(f"{k:>10}" for k in SHAPES))
    for label, net in nets:
        g = state_gradients(net, STATES)
        for name, r in (("euclidean", None), (f"fisher, ridge {ridge:g}", ridge)):
            q = removed_fractions(g, r)
            print(f"{label:>8} {name:>16} " + " ".join(f"{v:10.3f}" for v in q.values()))


if __name__ == "__main__":
    main()
