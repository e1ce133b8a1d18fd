"""How closely the firmware model computes what the float event encoder computes
(``aec-events firmware agreement``; docs/firmware.md): on the same fixations (the emulator's or
a recording's), the same torsion commands and the same GASSOMs, frozen, the winners of the
same firings, the rewards of the same samples, and the policy nets over the evaluation grid.

A firing of one encoder is the same firing of the other when it is the same block's k-th in
the fixation; a firing without its match counts as a disagreement.
"""

from __future__ import annotations

import numpy as np

from aec_events.bench import deliveries
from aec_events.build import build_controller
from aec_events.config import TrainConfig
from aec_events.event_encoder import BLOCKS, EventEncoder, EventEncoderParams, _rank
from aec_events.metrics import evaluation_grid

from .encoder import FirmwareEncoder

FROZEN = 2 ** 62   # batch_firings that never fill: the code stays as it is


def frozen_pair(config: TrainConfig, gassoms: dict | None):
    """The float event encoder and the firmware, both with ``gassoms`` (a state dict's, or the
    run's initial ones), frozen."""
    params = EventEncoderParams(**{**config.event_encoder, "batch_firings": FROZEN})
    pair = (EventEncoder(config.n_subspaces, config.gassom, config.seed, params),
            FirmwareEncoder(config.n_subspaces, config.gassom, config.seed, params))
    state = {"gassoms": gassoms or pair[0].state_dict()["gassoms"]}
    for encoder in pair:
        encoder.load_state_dict(state)
    return pair


def matched(unit_a: np.ndarray, unit_b: np.ndarray):
    """Indices (into a, into b) of the same firings: the same block's k-th."""
    key = lambda unit: unit * 1_000_000 + _rank(unit)
    _, i, j = np.intersect1d(key(unit_a), key(unit_b), return_indices=True)
    return i, j


def encoder_agreement(config: TrainConfig, fixations: int, gassoms: dict | None = None, controller=None,
                      progress=None) -> dict:
    """Winner agreement, reward correlation and differences over ``fixations`` fixations."""
    floats, ints = frozen_pair(config, gassoms)
    rewards, firings, agree, unmatched, per_scale = [], 0, 0, 0, {0: [0, 0], 1: [0, 0]}
    for k, (delivery, commands, _) in enumerate(deliveries(config, fixations, controller)):
        a = floats.score(delivery.events, commands, 0)
        b = ints.score(delivery.events, commands, 0)
        rewards += [(x.reward, y.reward) for x, y in zip(a, b)]
        i, j = matched(floats.last_firings.unit, ints.last_firings.unit)
        same = floats.last_winners[i] == ints.last_winners[j]
        total = max(len(floats.last_firings.unit), len(ints.last_firings.unit))
        firings += total
        agree += int(same.sum())
        unmatched += total - len(i)
        scale = (floats.last_firings.unit[i] % BLOCKS) >= BLOCKS // 2
        for s in (0, 1):
            per_scale[s][0] += int(same[scale == s].sum())
            per_scale[s][1] += int((scale == s).sum())
        if progress:
            progress(k + 1, fixations)
    r = np.array(rewards)
    return {"fixations": fixations, "samples": len(r), "firings": firings,
            "winner_agreement": agree / max(firings, 1), "unmatched_firings": unmatched,
            "winner_agreement_coarse": per_scale[0][0] / max(per_scale[0][1], 1),
            "winner_agreement_fine": per_scale[1][0] / max(per_scale[1][1], 1),
            "reward_pearson_r": float(np.corrcoef(r.T)[0, 1]) if len(r) > 1 else float("nan"),
            "reward_max_abs_diff": float(np.abs(r[:, 0] - r[:, 1]).max()) if len(r) else float("nan"),
            "reward_mean_float": float(r[:, 0].mean()) if len(r) else float("nan"),
            "saturated": ints.statistics()["saturated"], "aged_out": ints.statistics()["aged_out"]}


def policy_agreement(policy, grid_points: int = 100) -> dict:
    """|fixed-point - float| torsion (deg) of both nets over the evaluation grid."""
    from .policy import agreement
    return agreement(policy, evaluation_grid(grid_points))


def from_checkpoint(path) -> tuple[TrainConfig, dict, object]:
    """(config, GASSOMs, controller) of a training checkpoint: its fixations, code and policies."""
    from aec_events.checkpoint import read_checkpoint
    state = read_checkpoint(path)
    if "gassoms" not in state or "actors" not in state:
        raise ValueError(f"{path}: not a training checkpoint (it holds no GASSOMs and policies)")
    config = TrainConfig.from_dict(state["config"])
    controller = build_controller(config)
    controller.load_state_dict(state)
    return config, state["gassoms"], controller
