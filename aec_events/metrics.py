"""Evaluation against Listing's law (paper §4.2-4.3; docs/evaluation.md), used by the CLI,
tests and docs alike.

Grid: pan and tilt -20..20 deg, vergence 3..15 deg, 100 points per axis (the paper's 10^6).
RMSE (deg) of the policy mean to Eq. 1, offset-aware (Cg target = V T/2 - o), beside the
zero-torsion RMSE; the same RMSE over the gaze states training visited; and the quadratic fit
``C = a + b x + c y + d x^2 + e y^2 + f x y`` in radians, x = pan (Cs) or vergence (Cg),
y = tilt, Cg fitted after adding back o. Listing's law gives f = -0.5 (Cs) and +0.5 (Cg).
"""

from __future__ import annotations

import numpy as np
import torch

from .controller import POLICIES
from .geometry import listing_l2
from .policy import TorsionNet
from .policy_file import Policy, _net, net_means, tail_average

PAN_RANGE = TILT_RANGE = (-20.0, 20.0)
VERGENCE_RANGE = (3.0, 15.0)
FIT_TERMS = ("a", "b", "c", "d", "e", "f")


def evaluation_grid(n: int = 100) -> np.ndarray:
    """(n^3, 3) states (P, T, V) in degrees."""
    axes = [np.linspace(*r, n) for r in (PAN_RANGE, TILT_RANGE, VERGENCE_RANGE)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def fit_design(x_rad, y_rad) -> np.ndarray:
    """The columns of Eq. 8's a..f: 1, x, y, x^2, y^2, x y (points, 6)."""
    return np.stack([np.ones_like(x_rad), x_rad, y_rad, x_rad ** 2, y_rad ** 2, x_rad * y_rad], 1)


def quadratic_fit(x_rad, y_rad, c_rad) -> dict[str, float]:
    """Least-squares a..f of Eq. 8."""
    coef, *_ = np.linalg.lstsq(fit_design(x_rad, y_rad), c_rad, rcond=None)
    return dict(zip(FIT_TERMS, map(float, coef)))


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def l2_shape(name: str, torsion_deg: np.ndarray, grid: np.ndarray, offset_deg: float) -> tuple[float, dict]:
    """(RMSE in deg to Eq. 1, fit a..f of Eq. 8) of one policy's torsion over the states ``grid``
    (P, T, V deg): x the pan for the cycloversion, the vergence for the cyclovergence, whose fit
    is of its shape (the offset added back)."""
    P, T, V = grid.T
    index = POLICIES.index(name)
    x, shift = (P, 0.0) if index == 0 else (V, offset_deg)
    error = rmse(torsion_deg, listing_l2(P, T, V, offset_deg)[index])
    return error, quadratic_fit(np.radians(x), np.radians(T), np.radians(torsion_deg + shift))


def evaluate(policy: Policy, n: int = 100) -> dict:
    """The metrics of a policy (docs/evaluation.md)."""
    o = policy.offset_deg
    grid = evaluation_grid(n)
    P, T, V = grid.T
    out = {"offset_deg": o, "grid_points": int(len(grid))}
    for name, target, torsion in zip(POLICIES, listing_l2(P, T, V, o),
                                     (policy.cycloversion(P, T, V), policy.cyclovergence(P, T, V))):
        error, fit = l2_shape(name, torsion, grid, o)
        out[name] = {"rmse_deg": error, "zero_torsion_rmse_deg": rmse(0.0, target), "fit": fit}
    visited = np.asarray(policy.visited_states, dtype=float)
    if len(visited):
        vs_l2, vg_l2 = listing_l2(*visited.T, o)
        out["cycloversion"]["visited_rmse_deg"] = rmse(policy.cycloversion(*visited.T), vs_l2)
        out["cyclovergence"]["visited_rmse_deg"] = rmse(policy.cyclovergence(*visited.T), vg_l2)
        out["visited_states"] = int(len(visited))
    out["config"] = {k: policy.config.get(k) for k in ("input", "offset_deg", "motor_noise_deg",
                                                       "seed", "iterations", "vergence_sampling",
                                                       "texture_orientation", "offset_change",
                                                       "baseline_change")}
    if policy.train_stats:
        out["train"] = {k: policy.train_stats[k] for k in ("iterations", "wall_seconds",
                                                          "iterations_per_second")
                        if k in policy.train_stats}
    if policy.snapshots:
        # from which snapshot on both policies stay within 0.5 deg (21^3 grid)
        out["iterations_to_rmse_0.5"] = iterations_to(rmse_history(policy), 0.5)
    return out


def coarse_rmse(cs_net: TorsionNet | None, cg_net: TorsionNet | None, offset_deg: float, n: int = 11) -> dict:
    """RMSE to L2 on a coarse grid; a net of None is a policy held at zero."""
    grid = evaluation_grid(n)
    cs_l2, cg_l2 = listing_l2(*grid.T, offset_deg)
    means = [np.zeros(len(grid)) if net is None else net_means(net, grid) for net in (cs_net, cg_net)]
    return {"cs_rmse": f"{rmse(means[0], cs_l2):.2f}", "cg_rmse": f"{rmse(means[1], cg_l2):.2f}"}


def rmse_history(policy: Policy, n: int = 21) -> dict:
    """RMSE to L2 of the policy that evaluation would give had training stopped at each
    snapshot (its last-quarter average since the configuration then in force began), against
    the offset in force there, on a coarser grid: the curve, not the headline; with the
    zero-torsion RMSE on that grid at the policy's offset (``zero_torsion_rmse_deg``)."""
    from .config import config_at, in_force_since
    snaps = policy.snapshots
    grid = evaluation_grid(n)
    cs_l2, cg_l2 = listing_l2(*grid.T, policy.offset_deg)
    zero = {"cycloversion": rmse(0.0, cs_l2), "cyclovergence": rmse(0.0, cg_l2)}
    if not snaps or not len(snaps.get("iteration", [])):
        return {"iteration": [], "cycloversion": [], "cyclovergence": [], "zero_torsion_rmse_deg": zero}
    config = policy.run_config
    iterations = list(snaps["iteration"])
    targets = {}   # offset in force -> (Cs, Cg) of L2 on the grid
    hist = {"iteration": iterations, "cycloversion": [], "cyclovergence": [], "zero_torsion_rmse_deg": zero}
    anchors = policy.anchors or {"cycloversion": False, "cyclovergence": False}
    for index, name in enumerate(POLICIES):
        stack = snaps[name] if isinstance(snaps[name], torch.Tensor) else torch.stack(list(snaps[name]))
        for k, iteration in enumerate(iterations):
            offset = config_at(config, iteration).offset_deg
            target = targets.setdefault(offset, listing_l2(*grid.T, offset))[index]
            if not policy.learned(name):  # held at zero
                hist[name].append(rmse(0.0, target))
                continue
            vec = tail_average({"iteration": iterations[:k + 1], name: stack[:k + 1]}, name, stack[k],
                               since=in_force_since(config, iteration))
            hist[name].append(rmse(net_means(_net(vec, anchors[name]), grid), target))
    return hist


def iterations_to(history: dict, threshold_deg: float = 0.5):
    """First snapshot iteration from which both policies stay within ``threshold_deg`` RMSE."""
    ok = np.logical_and(np.asarray(history["cycloversion"]) <= threshold_deg,
                        np.asarray(history["cyclovergence"]) <= threshold_deg)
    if not len(ok) or not ok[-1]:
        return None
    first = len(ok) - int(np.argmin(ok[::-1])) if not ok.all() else 0
    return int(history["iteration"][first])


def iterations_to_recover(history: dict, start: int, threshold_deg: float = 0.5):
    """Iterations from ``start`` (a re-calibration's, or 0: the run's) to the first snapshot at
    or after it from which both policies stay within ``threshold_deg`` RMSE to the end (None:
    they do not)."""
    keep = [k for k, it in enumerate(history["iteration"]) if it >= start]
    first = iterations_to({key: [history[key][k] for k in keep] for key in ("iteration", "cycloversion", "cyclovergence")},
                          threshold_deg)
    return None if first is None else first - start


def format_table(result: dict) -> str:
    rows = [f"{'policy':<14} {'RMSE to L2':>10} {'zero torsion':>12} {'visited':>8}   "
            + " ".join(f"{t:>7}" for t in FIT_TERMS)]
    for name in ("cycloversion", "cyclovergence"):
        r = result[name]
        rows.append(f"{name:<14} {r['rmse_deg']:>10.3f} {r['zero_torsion_rmse_deg']:>12.3f} "
                    f"{r.get('visited_rmse_deg', float('nan')):>8.3f}   "
                    + " ".join(f"{r['fit'][t]:>7.3f}" for t in FIT_TERMS))
    cfg = result["config"]
    change = cfg.get("offset_change")
    offset = (f"offset={result['offset_deg']} deg (from {cfg['offset_deg']} at {change[0]})" if change
              else f"offset={cfg['offset_deg']} deg")
    head = (f"input={cfg['input']} {offset} motor_noise={cfg['motor_noise_deg']}"
            f" deg seed={cfg['seed']} iterations={cfg['iterations']}  (RMSE in deg; fit in rad, "
            f"Listing: f = -0.5 / +0.5)")
    return "\n".join([head] + rows)


# --- results over seeds (a sweep's table, the report's page) ------------------------------------
OVER_SEEDS = ("Over the seeds (mean +- sd of the finished runs; worst: the largest RMSE, the f farthest "
              "from Listing's -0.5 / +0.5; the bars: RMSE <= 0.5 deg, f in [-0.6, -0.4] / [0.4, 0.6])")


def over_seeds(rows: list[dict], keys: list[str]) -> list[dict]:
    """Per setting of ``keys`` (the grid's fields but the seed), of result rows (``result_row``:
    seed, status, cs_/cg_rmse_deg, cs_/cg_f, bars): the seeds done, each policy's RMSE and fit
    f as mean +- sd over the finished runs, the worst seed of each (the largest RMSE; the f
    farthest from Listing's -0.5 / +0.5) and how many meet the bars; a dict per setting."""
    cells: dict = {}
    for row in rows:
        cells.setdefault(tuple(row.get(k) for k in keys), []).append(row)
    out = []
    for setting, cell in cells.items():
        done = [r for r in cell if r["status"] == "done"]
        summary = {**dict(zip(keys, setting)), "seeds done": f"{len(done)} of {len(cell)}"}
        for metric, label, worst in (
                ("cs_rmse_deg", "Cs RMSE (deg)", lambda r: r["cs_rmse_deg"]),
                ("cs_f", "Cs f", lambda r: abs(r["cs_f"] + 0.5)),
                ("cg_rmse_deg", "Cg RMSE (deg)", lambda r: r["cg_rmse_deg"]),
                ("cg_f", "Cg f", lambda r: abs(r["cg_f"] - 0.5))):
            values = [r[metric] for r in done]
            if not values:
                summary[label] = summary[f"worst {label}"] = "-"
                continue
            bad = max(done, key=worst)
            summary[label] = (f"{np.mean(values):.3f} +- {np.std(values, ddof=1):.3f}" if len(values) > 1
                              else f"{values[0]:.3f}")
            summary[f"worst {label}"] = f"{bad[metric]:.3f} (seed {bad['seed']})"
        summary["bars met"] = f"{sum(r['bars'] == 'yes' for r in done)} of {len(done)}"
        out.append(summary)
    return out
