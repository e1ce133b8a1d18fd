"""Evaluation against Listing's law (paper §4.2-4.3; DESIGN §9), used by the CLI, tests and
README alike.

The evaluated policy of a run is the Polyak average of its last quarter: the mean of the
averaged parameters at the snapshots taken over the last ``TAIL_FRACTION`` of training. The
policies keep moving at the reward's noise level instead of settling (DESIGN §6: "evaluate
averaged parameters"); over the last quarter the fluctuation averages out (README).

Grid: pan and tilt -20..20 deg, vergence 3..15 deg, 100 points per axis (the paper's 10^6).
RMSE (deg) of the policy mean to Eq. 1, offset-aware (Cg target = V T/2 - o), beside the
zero-torsion RMSE; the same RMSE over the gaze states training visited; and the quadratic fit
``C = a + b x + c y + d x^2 + e y^2 + f x y`` in radians, x = pan (Cs) or vergence (Cg),
y = tilt, Cg fitted after adding back o. Listing's law gives f = -0.5 (Cs) and +0.5 (Cg).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from .geometry import listing_l2
from .policy import TorsionNet, load_parameters_vector

POLICY_FORMAT = "aec-events-policy/1"
PAN_RANGE = TILT_RANGE = (-20.0, 20.0)
VERGENCE_RANGE = (3.0, 15.0)
FIT_TERMS = ("a", "b", "c", "d", "e", "f")
TAIL_FRACTION = 0.25


def tail_average(snapshots: dict, name: str, fallback: torch.Tensor,
                 fraction: float = TAIL_FRACTION) -> torch.Tensor:
    """Mean parameters of policy ``name`` over the snapshots of the last ``fraction`` of
    training; ``fallback`` (the running average) when the run kept no snapshots."""
    stack = snapshots.get(name) if snapshots else None
    iterations = list(snapshots.get("iteration", [])) if snapshots else []
    if stack is None or len(stack) == 0:
        return fallback
    stack = torch.stack(list(stack)) if not isinstance(stack, torch.Tensor) else stack
    last = iterations[-1] if iterations else len(stack)
    tail = [k for k, it in enumerate(iterations) if it >= (1 - fraction) * last] or [len(stack) - 1]
    return stack[tail].mean(0)


def evaluation_grid(n: int = 100) -> np.ndarray:
    """(n^3, 3) states (P, T, V) in degrees."""
    axes = [np.linspace(*r, n) for r in (PAN_RANGE, TILT_RANGE, VERGENCE_RANGE)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def net_means(net: TorsionNet, states_deg: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return net(torch.as_tensor(np.asarray(states_deg), dtype=torch.float32)).double().numpy()


def quadratic_fit(x_rad, y_rad, c_rad) -> dict[str, float]:
    """Least-squares a..f of Eq. 8."""
    A = np.stack([np.ones_like(x_rad), x_rad, y_rad, x_rad ** 2, y_rad ** 2, x_rad * y_rad], 1)
    coef, *_ = np.linalg.lstsq(A, c_rad, rcond=None)
    return dict(zip(FIT_TERMS, map(float, coef)))


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


@dataclass
class Policy:
    """Learned torsion policies: means in degrees for commanded (P, T, V) in degrees."""
    cycloversion_net: TorsionNet
    cyclovergence_net: TorsionNet
    config: dict
    visited_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    snapshots: dict = field(default_factory=dict)
    train_stats: dict = field(default_factory=dict)
    anchors: dict = field(default_factory=dict)

    @staticmethod
    def _states(P, T, V) -> np.ndarray:
        P, T, V = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (P, T, V)))
        states = np.stack([P, T, V], -1)
        if not np.all(np.isfinite(states)):
            raise ValueError("policy input angles must be finite (got NaN or inf)")
        return states

    def learned(self, name: str) -> bool:
        """A run that learns one policy holds the other at zero torsion (``learn``)."""
        return self.config.get("learn", "both") in ("both", name)

    def cycloversion(self, P, T, V) -> np.ndarray:
        return self._means("cycloversion", self.cycloversion_net, P, T, V)

    def cyclovergence(self, P, T, V) -> np.ndarray:
        return self._means("cyclovergence", self.cyclovergence_net, P, T, V)

    def _means(self, name, net, P, T, V) -> np.ndarray:
        states = self._states(P, T, V)
        if not self.learned(name):
            return np.zeros(states.shape[:-1])
        return net_means(net, states.reshape(-1, 3)).reshape(states.shape[:-1])

    @property
    def offset_deg(self) -> float:
        return float(self.config.get("offset_deg", 0.0))


def _net(vector: torch.Tensor, anchor_primary: bool = False) -> TorsionNet:
    net = TorsionNet(anchor_primary=anchor_primary)
    load_parameters_vector(net, vector.clone().float())
    return net


def _anchors(state: dict) -> dict[str, bool]:
    """Which nets are anchored at the primary position: stored with the run's resolved actor
    parameters, so a later change of defaults cannot change how an old file loads."""
    if "actor_params" in state:
        return {n: bool(p.get("anchor_primary", False)) for n, p in state["actor_params"].items()}
    if "actors" in state:
        return {n: bool(a["params"].get("anchor_primary", False)) for n, a in state["actors"].items()}
    raise KeyError("actor_params")


def load_policy(path) -> Policy:
    """Load a policy file (or a training checkpoint: its averaged policies)."""
    state = read_checkpoint(Path(path))
    fmt = state.get("format")
    try:
        if fmt == POLICY_FORMAT:
            averages = state["policies"]
        elif fmt == "aec-events-checkpoint/1":
            averages = {name: tail_average(state.get("snapshots", {}), name, a["average"])
                        for name, a in state["actors"].items()}
        else:
            raise CheckpointError(f"{path}: unknown format {fmt!r}")
        anchors = _anchors(state)
        return Policy(_net(averages["cycloversion"], anchors["cycloversion"]),
                      _net(averages["cyclovergence"], anchors["cyclovergence"]),
                      dict(state["config"]), state.get("visited_states", torch.zeros(0, 3)).numpy(),
                      state.get("snapshots", {}), dict(state.get("train_stats", {})), anchors)
    except (KeyError, RuntimeError, TypeError) as exc:
        raise CheckpointError(f"{path}: damaged policy ({type(exc).__name__}: {exc})") from None


def policy_state(trainer) -> dict:
    """The small shippable file of a run: averaged policies, config, history, timing."""
    state = trainer.state_dict()
    iterations, wall = int(state["iteration"]), float(state["wall_seconds"])
    rewards = state["fixation_rewards"].numpy()
    return {"format": POLICY_FORMAT, "config": state["config"],
            "policies": {n: tail_average(state["snapshots"], n, a["average"])
                         for n, a in state["actors"].items()},
            "actor_params": {n: a["params"] for n, a in state["actors"].items()},
            "visited_states": state["visited_states"].float(),
            "snapshots": state["snapshots"],
            "train_stats": {"iterations": iterations, "wall_seconds": wall,
                            "iterations_per_second": iterations / max(wall, 1e-9),
                            "stage_seconds": state["stage_seconds"],
                            "final_reward": float(rewards[-100:].mean()) if len(rewards) else float("nan")}}


def save_policy(trainer, path) -> None:
    write_checkpoint(Path(path), policy_state(trainer))


def evaluate(policy: Policy, n: int = 100) -> dict:
    """The DESIGN §9 metrics of a policy."""
    o = policy.offset_deg
    grid = evaluation_grid(n)
    P, T, V = grid.T
    cs_l2, cg_l2 = listing_l2(P, T, V, o)
    cs = policy.cycloversion(P, T, V)
    cg = policy.cyclovergence(P, T, V)
    out = {
        "offset_deg": o,
        "grid_points": int(len(grid)),
        "cycloversion": {"rmse_deg": rmse(cs, cs_l2), "zero_torsion_rmse_deg": rmse(0.0, cs_l2),
                         "fit": quadratic_fit(np.radians(P), np.radians(T), np.radians(cs))},
        "cyclovergence": {"rmse_deg": rmse(cg, cg_l2), "zero_torsion_rmse_deg": rmse(0.0, cg_l2),
                          "fit": quadratic_fit(np.radians(V), np.radians(T), np.radians(cg + o))},
    }
    visited = np.asarray(policy.visited_states, dtype=float)
    if len(visited):
        vs_l2, vg_l2 = listing_l2(*visited.T, o)
        out["cycloversion"]["visited_rmse_deg"] = rmse(policy.cycloversion(*visited.T), vs_l2)
        out["cyclovergence"]["visited_rmse_deg"] = rmse(policy.cyclovergence(*visited.T), vg_l2)
        out["visited_states"] = int(len(visited))
    out["config"] = {k: policy.config.get(k) for k in ("input", "offset_deg", "motor_noise_deg",
                                                       "seed", "iterations", "vergence_sampling",
                                                       "texture_orientation")}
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
    snapshot (its last-quarter average), on a coarser grid: the curve, not the headline."""
    snaps = policy.snapshots
    if not snaps or not len(snaps.get("iteration", [])):
        return {"iteration": [], "cycloversion": [], "cyclovergence": []}
    grid = evaluation_grid(n)
    cs_l2, cg_l2 = listing_l2(*grid.T, policy.offset_deg)
    iterations = list(snaps["iteration"])
    hist = {"iteration": iterations, "cycloversion": [], "cyclovergence": []}
    anchors = policy.anchors or {"cycloversion": False, "cyclovergence": False}
    for name, target in (("cycloversion", cs_l2), ("cyclovergence", cg_l2)):
        stack = snaps[name] if isinstance(snaps[name], torch.Tensor) else torch.stack(list(snaps[name]))
        for k in range(len(iterations)):
            if not policy.learned(name):  # held at zero
                hist[name].append(rmse(0.0, target))
                continue
            vec = tail_average({"iteration": iterations[:k + 1], name: stack[:k + 1]}, name, stack[k])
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


def format_table(result: dict) -> str:
    rows = [f"{'policy':<14} {'RMSE to L2':>10} {'zero torsion':>12} {'visited':>8}   "
            + " ".join(f"{t:>7}" for t in FIT_TERMS)]
    for name in ("cycloversion", "cyclovergence"):
        r = result[name]
        rows.append(f"{name:<14} {r['rmse_deg']:>10.3f} {r['zero_torsion_rmse_deg']:>12.3f} "
                    f"{r.get('visited_rmse_deg', float('nan')):>8.3f}   "
                    + " ".join(f"{r['fit'][t]:>7.3f}" for t in FIT_TERMS))
    cfg = result["config"]
    head = (f"input={cfg['input']} offset={cfg['offset_deg']} deg motor_noise={cfg['motor_noise_deg']}"
            f" deg seed={cfg['seed']} iterations={cfg['iterations']}  (RMSE in deg; fit in rad, "
            f"Listing: f = -0.5 / +0.5)")
    return "\n".join([head] + rows)


def _policy_panels(fig, ax_map, ax_sections, x, tilt, learned, law, name, law_name, xlabel,
                   ylabel, spread) -> None:
    """A contour map of a learned policy (mean over its ignored input) against the law, and
    sections at five tilts with the spread over the ignored input as a band."""
    levels = np.arange(-4, 4.01, 0.4)
    cf = ax_map.contourf(x, tilt, learned.mean(-1).T, levels=levels, cmap="RdBu_r", extend="both")
    ax_map.contour(x, tilt, law.T, levels=levels, colors="k", linewidths=0.6)
    fig.colorbar(cf, ax=ax_map, label="deg")
    ax_map.set(title=f"{name}: learned (colour), {law_name} (lines)", xlabel=xlabel, ylabel="tilt T (deg)")
    for t in (-20, -10, 0, 10, 20):
        k = np.argmin(np.abs(tilt - t))
        mean, sd = learned[:, k].mean(-1), learned[:, k].std(-1)
        line, = ax_sections.plot(x, mean, label=f"T={t:+d}")
        ax_sections.fill_between(x, mean - sd, mean + sd, color=line.get_color(), alpha=0.2)
        ax_sections.plot(x, law[:, k], "--", color=line.get_color())
    ax_sections.set(title=f"{name.split(' ')[0]} sections (dashed: {law_name}; band: sd over {spread})",
                    xlabel=xlabel, ylabel=ylabel)
    ax_sections.legend(fontsize=8)


def plot_policies(policy: Policy, path, n: int = 41) -> None:
    """Learned policies against Listing's law (after the paper's Fig. 7) and RMSE history."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    o = policy.offset_deg
    pan = np.linspace(*PAN_RANGE, n)
    tilt = np.linspace(*TILT_RANGE, n)
    verg = np.linspace(*VERGENCE_RANGE, n)
    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    # Cycloversion over pan x tilt, mean and spread over vergence.
    PP, TT, VV = np.meshgrid(pan, tilt, np.linspace(*VERGENCE_RANGE, 10), indexing="ij")
    cs = policy.cycloversion(PP, TT, VV)
    cs_l2, _ = listing_l2(PP[..., 0], TT[..., 0], 0)
    _policy_panels(fig, axes[0, 0], axes[0, 1], pan, tilt, cs, cs_l2, "cycloversion", "Listing",
                   "pan P (deg)", "Cs (deg)", "vergence")
    # Cyclovergence over vergence x tilt (offset added back), spread over pan.
    VV, TT, PP = np.meshgrid(verg, tilt, np.linspace(*PAN_RANGE, 10), indexing="ij")
    cg = policy.cyclovergence(PP, TT, VV) + o
    _, cg_l2 = listing_l2(0, TT[..., 0], VV[..., 0], 0)
    _policy_panels(fig, axes[1, 0], axes[1, 1], verg, tilt, cg, cg_l2,
                   f"cyclovergence + offset ({o:+g} deg)", "L2", "vergence V (deg)", "Cg + o (deg)", "pan")
    hist = rmse_history(policy)
    ax = axes[0, 2]
    if hist["iteration"]:
        ax.plot(hist["iteration"], hist["cycloversion"], label="cycloversion")
        ax.plot(hist["iteration"], hist["cyclovergence"], label="cyclovergence")
        ax.set_yscale("log")
        ax.axhline(0.5, color="k", ls=":", lw=0.8)
        ax.legend()
    ax.set(title="RMSE to L2 during training (21^3 grid)", xlabel="iteration", ylabel="deg")
    ax = axes[1, 2]
    visited = np.asarray(policy.visited_states)
    if len(visited):
        ax.hist(visited[:, 2], bins=40, color="grey")
        ax.axvspan(*VERGENCE_RANGE, color="tab:blue", alpha=0.1, label="evaluation grid")
        ax.legend()
    ax.set(title="vergence visited in training", xlabel="V (deg)", ylabel="fixations")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
