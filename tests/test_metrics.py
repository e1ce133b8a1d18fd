import numpy as np
import torch

from aec_events.policy_file import Policy
from aec_events.metrics import evaluate, evaluation_grid, quadratic_fit
from aec_events.policy import TorsionNet


def zero_policy(offset=0.0):
    nets = []
    for _ in range(2):
        net = TorsionNet()
        with torch.no_grad():
            for p in net.parameters():
                p.zero_()
        nets.append(net)
    return Policy(nets[0], nets[1], {"offset_deg": offset})


def test_grid_is_the_papers():
    grid = evaluation_grid(100)
    assert grid.shape == (10 ** 6, 3)
    assert np.allclose(grid.min(0), (-20, -20, 3)) and np.allclose(grid.max(0), (20, 20, 15))


def test_zero_torsion_baseline_is_eq1_on_the_grid():
    r = evaluate(zero_policy())
    assert np.isclose(r["cycloversion"]["rmse_deg"], r["cycloversion"]["zero_torsion_rmse_deg"])
    # Eq. 1 on the grid: sqrt(mean((P T / 2)^2)) = 1.187 deg (exact Listing's law, not Eq. 1,
    # gives 1.24)
    P, T = np.meshgrid(np.radians(np.linspace(-20, 20, 100)), np.radians(np.linspace(-20, 20, 100)))
    assert np.isclose(r["cycloversion"]["zero_torsion_rmse_deg"], np.degrees(np.sqrt(np.mean((P * T / 2) ** 2))))
    assert abs(r["cycloversion"]["zero_torsion_rmse_deg"] - 1.19) < 0.01
    assert abs(r["cyclovergence"]["zero_torsion_rmse_deg"] - 1.00) < 0.03
    assert all(abs(v) < 1e-9 for v in r["cycloversion"]["fit"].values())
    # with an offset, the target moves by -o and the fit adds o back
    r15 = evaluate(zero_policy(15.0), n=20)
    assert r15["cyclovergence"]["rmse_deg"] > 14.9
    assert np.isclose(np.degrees(r15["cyclovergence"]["fit"]["a"]), 15.0)


def test_quadratic_fit_recovers_listing(rng):
    x, y = rng.uniform(-0.35, 0.35, (2, 500))
    fit = quadratic_fit(x, y, -0.5 * x * y + 0.01)
    assert np.isclose(fit["f"], -0.5) and np.isclose(fit["a"], 0.01)
    assert all(abs(fit[k]) < 1e-9 for k in "bcde")


def test_the_evaluated_policy_is_the_mean_of_the_last_snapshots():
    from aec_events.policy_file import tail_average
    snapshots = {"iteration": [10, 20, 30, 40], "cycloversion": torch.tensor([[0.0], [1.0], [2.0], [4.0]])}
    assert np.isclose(tail_average(snapshots, "cycloversion", torch.tensor([9.0]), fraction=0.5).item(), 7 / 3)
    assert tail_average(snapshots, "cycloversion", torch.tensor([9.0]), fraction=0.25).item() == 3.0
    assert tail_average(snapshots, "cycloversion", torch.tensor([9.0]), fraction=0.1).item() == 4.0
    assert tail_average({}, "cycloversion", torch.tensor([9.0])).item() == 9.0  # no snapshots
