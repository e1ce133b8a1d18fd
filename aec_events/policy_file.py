"""Policy files: the learned torsion policies of a run, saved and loaded.

The evaluated policy of a run is the Polyak average of its last quarter: the mean of the
averaged parameters at the snapshots taken over the last ``TAIL_FRACTION`` of training. The
policies keep moving at the reward's noise level instead of settling; over the last quarter the
fluctuation averages out (docs/evaluation.md).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from .config import ConfigError, TrainConfig
from .controller import POLICIES
from .policy import HIDDEN, TorsionNet, load_parameters_vector

POLICY_FORMAT = "aec-events-policy/1"
TAIL_FRACTION = 0.25


def tail_average(snapshots: dict, name: str, fallback: torch.Tensor,
                 fraction: float = TAIL_FRACTION, since: int = 0) -> torch.Tensor:
    """Mean parameters of policy ``name`` over the snapshots of the last ``fraction`` of
    training since iteration ``since`` (where the configuration in force began: a policy
    learned before a re-calibration is not averaged in); ``fallback`` (the running average)
    when the run kept no snapshots."""
    stack = snapshots.get(name) if snapshots else None
    iterations = list(snapshots.get("iteration", [])) if snapshots else []
    if stack is None or len(stack) == 0:
        return fallback
    stack = torch.stack(list(stack)) if not isinstance(stack, torch.Tensor) else stack
    last = iterations[-1] if iterations else len(stack)
    first = since + (1 - fraction) * (last - since)
    tail = [k for k, it in enumerate(iterations) if it >= first] or [len(stack) - 1]
    return stack[tail].mean(0)


def run_tail_average(state: dict, name: str) -> torch.Tensor:
    """``tail_average`` of a checkpoint's (or a node's) state: its snapshots since the
    configuration in force at its last iteration began."""
    from .config import TrainConfig, in_force_since
    since = in_force_since(TrainConfig.from_dict(state["config"]), int(state["iteration"]))
    return tail_average(state.get("snapshots", {}), name, state["actors"][name]["average"], since=since)


def net_means(net: TorsionNet, states_deg: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return net(torch.as_tensor(np.asarray(states_deg), dtype=torch.float32)).double().numpy()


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
    iteration: int | None = None   # iterations trained (None: the run's configured length)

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
    def run_config(self):
        """The run's configuration (``config.TrainConfig``), as it started."""
        from .config import TrainConfig
        return TrainConfig.from_dict(self.config)

    def config_at(self, iteration: int | None = None):
        """The run's configuration in force at ``iteration`` (default: where the policy was
        taken), ``config.config_at``."""
        from .config import config_at
        config = self.run_config
        if iteration is None:
            iteration = config.iterations if self.iteration is None else self.iteration
        return config_at(config, iteration)

    @property
    def offset_deg(self) -> float:
        """The offset the policy must cancel: the one in force where it was taken."""
        return self.config_at().offset_deg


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


def _trained_iterations(state: dict) -> int | None:
    """Iterations a checkpoint or policy file was trained for (None where it does not say)."""
    iterations = state.get("iteration", state.get("train_stats", {}).get("iterations"))
    return None if iterations is None else int(iterations)


def policy_path(path_or_name) -> Path:
    """The file ``load_policy`` reads: a path that exists, else the shipped policy of that
    name (``aec_events.pretrained``)."""
    path = Path(path_or_name)
    try:
        if path.exists():
            return path
    except OSError:  # e.g. a name too long: none of ours either, said below
        pass
    from . import pretrained
    names = pretrained.shipped_names()
    if str(path_or_name) in names:
        return pretrained.pretrained_path(str(path_or_name))
    raise CheckpointError(f"{path_or_name}: no such file, nor the name of a shipped policy "
                          f"(shipped: {', '.join(names) or 'none'})")


def load_policy(path_or_name) -> Policy:
    """Load a policy file (or a training checkpoint: its averaged policies), by path or by
    the name of a shipped policy (e.g. ``events-o+15-seed0``; a path that exists wins)."""
    path = policy_path(path_or_name)
    state = read_checkpoint(path)
    fmt = state.get("format")
    if fmt not in (POLICY_FORMAT, "aec-events-checkpoint/1"):
        raise CheckpointError(f"{path}: unknown format {fmt!r}")
    try:
        if fmt == POLICY_FORMAT:
            averages = state["policies"]
        else:
            averages = {name: run_tail_average(state, name) for name in state["actors"]}
        anchors = _anchors(state)
        _check_entries(path, state, averages)
        return Policy(_net(averages["cycloversion"], anchors["cycloversion"]),
                      _net(averages["cyclovergence"], anchors["cyclovergence"]),
                      dict(state["config"]), state.get("visited_states", torch.zeros(0, 3)).numpy(),
                      state.get("snapshots", {}), dict(state.get("train_stats", {})), anchors,
                      _trained_iterations(state))
    except CheckpointError:
        raise
    except (KeyError, IndexError, AttributeError, RuntimeError, TypeError, ValueError, OverflowError) as exc:
        raise CheckpointError(f"{path}: damaged policy ({type(exc).__name__}: {str(exc)[:200]})") from None


# a net's parameters: Linear(3, HIDDEN) and Linear(HIDDEN, 1), weights and biases
N_PARAMETERS = 4 * HIDDEN + HIDDEN + 1
# the entries of a policy's train_stats that the evaluation reports
REPORTED_STATS = ("iterations", "wall_seconds", "iterations_per_second")


def _finite_tensor(value, shape) -> bool:
    """A finite floating tensor of ``shape`` (None: any length there)."""
    return (isinstance(value, torch.Tensor) and value.is_floating_point() and value.dim() == len(shape)
            and all(n is None or n == m for n, m in zip(shape, value.shape)) and bool(torch.isfinite(value).all()))


def _number(value) -> bool:
    """A finite int or float (an int too large for a float is none)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and abs(value) <= sys.float_info.max


def _check_entries(path, state: dict, averages) -> None:
    """What a Policy and its evaluation read from a file, each checked: a CheckpointError
    naming the file and the entry otherwise."""
    def damaged(what: str) -> CheckpointError:
        return CheckpointError(f"{path}: damaged policy ({what})")
    for name in POLICIES:
        if not _finite_tensor(averages.get(name), (N_PARAMETERS,)):
            raise damaged(f"the {name} parameters are not {N_PARAMETERS} finite numbers")
    try:  # the run's configuration, read again where the policy is evaluated (run_config)
        TrainConfig.from_dict(state.get("config"))
    except ConfigError as exc:
        raise damaged(str(exc)) from None
    if not _finite_tensor(state.get("visited_states", torch.zeros(0, 3)), (None, 3)):
        raise damaged("visited_states is not a finite (N, 3) tensor")
    stats = state.get("train_stats", {})
    if not isinstance(stats, dict) or not all(_number(stats[k]) for k in REPORTED_STATS if k in stats):
        raise damaged(f"train_stats {', '.join(REPORTED_STATS)} must be numbers")
    snapshots = state.get("snapshots", {})
    if not isinstance(snapshots, dict):
        raise damaged("snapshots is not a dict")
    if snapshots:
        iterations = snapshots.get("iteration", [])
        if not isinstance(iterations, (list, tuple)) or not all(
                isinstance(i, int) and not isinstance(i, bool) for i in iterations):
            raise damaged("snapshots iteration is not a list of iterations")
        for name in POLICIES:
            stack = snapshots.get(name)
            if not iterations and (stack is None or (isinstance(stack, (list, tuple, torch.Tensor))
                                                     and len(stack) == 0)):
                continue  # none taken yet
            if not (_finite_tensor(stack, (len(iterations), N_PARAMETERS))
                    or (isinstance(stack, (list, tuple)) and len(stack) == len(iterations)
                        and all(_finite_tensor(v, (N_PARAMETERS,)) for v in stack))):
                raise damaged(f"snapshots {name}: not one set of {N_PARAMETERS} finite parameters "
                              f"per snapshot iteration ({len(iterations)})")


def policy_state(trainer) -> dict:
    """The small shippable file of a run: averaged policies, config, history, timing."""
    state = trainer.state_dict()
    iterations, wall = int(state["iteration"]), float(state["wall_seconds"])
    rewards = state["fixation_rewards"].numpy()
    return {"format": POLICY_FORMAT, "config": state["config"],
            "policies": {n: run_tail_average(state, n) for n in state["actors"]},
            "actor_params": {n: a["params"] for n, a in state["actors"].items()},
            "visited_states": state["visited_states"].float(),
            "snapshots": state["snapshots"],
            "train_stats": {"iterations": iterations, "wall_seconds": wall,
                            "iterations_per_second": iterations / max(wall, 1e-9),
                            "stage_seconds": state["stage_seconds"],
                            "final_reward": float(rewards[-100:].mean()) if len(rewards) else float("nan")}}


def save_policy(trainer, path) -> None:
    write_checkpoint(Path(path), policy_state(trainer))
