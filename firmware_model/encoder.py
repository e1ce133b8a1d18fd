"""The firmware encoder (``--encoder firmware``; docs/firmware.md): the event-driven encoder of
``aec_events.event_encoder`` computed as a chip would, in integers (``blocks`` and ``gassom``),
with the GASSOMs learning in float on the host.

A fixation's rewards come from the integer model alone: the torsion remap, the blocks'
integrators and firings, the input vectors, the energies, the forward filter's winners and the
reconstruction errors. The host keeps the float GASSOMs and learns them from the chip's
firings (their Q14 vectors and integer winners) with the float encoder's batch update; every
``requantize_every`` fixations it quantizes them into the chip again.
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import torch

from aec_events.address_filter import FixationEvents
from aec_events.event_encoder import BLOCKS, PATCHES_PER_SCALE, EventEncoder, EventEncoderParams, valid_events
from aec_events.event_windows import command_torsions
from aec_events.input_vectors import SCALES
from aec_events.messages import Reward

from . import formats as F
from . import gassom as qgassom
from .blocks import (BlockTables, FirmwareError, FirmwareFirings, centre_q, input_vectors_q, post_firings_q,
                     pre_halves_q, torsion_q)

# Fixations between two re-quantizations of the host's GASSOMs into the chip: one scene (its
# saccades see the same texture): at N = 900 a 2.9 MB transfer per scene instead of per fixation.
REQUANTIZE_EVERY = 10
# the parts of the work, as the resource report counts them
WORK = ("stream", "firing", "fixation")


def sample_rewards_q(errors: np.ndarray, sample: np.ndarray, scale: np.ndarray, n: int,
                     min_firings: int = 0):
    """(rewards (n,), scale errors (n, 2)) as integers in Q24: minus the mean error over each
    sample's firings (an integer division); a sample without firings gets the mean of the
    others' means, 0 if none fired; a scale likewise; with fewer than ``min_firings`` firings
    per sample on average, every sample gets the samples' mean (``event_encoder.sample_rewards``)."""
    def means(mask):
        count = np.bincount(sample[mask], minlength=n)
        total = np.zeros(n, np.int64)
        np.add.at(total, sample[mask], errors[mask].astype(np.int64))
        value = np.where(count > 0, total // np.maximum(count, 1), 0)
        fill = int(value[count > 0].sum() // (count > 0).sum()) if (count > 0).any() else 0
        return np.where(count > 0, value, fill)
    every = np.ones(len(errors), bool)
    rewards, scale_errors = -means(every), np.stack([means(scale == i) for i in range(len(SCALES))], 1)
    if len(errors) < min_firings * n:   # too quiet to score
        rewards = np.full(n, rewards.sum() // n)
        scale_errors = np.tile(scale_errors.sum(0) // n, (n, 1))
    return rewards, scale_errors


def encode_fixation(tables: BlockTables, quantized: dict, pre_left, pre_right, post_left, post_right,
                    targets_q, pre_angles_q, post_angles_q, ops: dict) -> dict:
    """One fixation through the chip: the events of its four buffers (valid: on the sensor, in
    time order), the plan's targets (Q12 px, per eye) and each sample's torsions (Q24 rad, per
    eye, before and after the saccade) in; the integers out: per firing (ordered by unit =
    (sample, scale, block), then time) ``unit``, ``tick``, ``post`` halves, input vector ``x``,
    ``winner`` and reconstruction ``error`` (Q24); per sample ``reward`` and ``scale_error``
    (Q24). ``ops``: the counters of each part of the work (``WORK``)."""
    n = len(post_angles_q[0])
    firings = post_firings_q(tables, post_left, post_right, post_angles_q, ops["stream"], ops["firing"])
    pre = pre_halves_q(tables, pre_left, pre_right, targets_q, pre_angles_q, n, ops["fixation"])
    x = input_vectors_q(pre[firings.unit], firings.post, ops["firing"])
    sample, scale = firings.unit // BLOCKS, (firings.unit % BLOCKS) // PATCHES_PER_SCALE
    errors = np.zeros(len(x), np.int64)
    winners = np.zeros(len(x), np.int64)
    for i, name in enumerate(SCALES):
        mine = np.flatnonzero(scale == i)
        if len(mine):
            q = quantized[name]
            energies = qgassom.energies(q, x[mine], counts=ops["firing"])
            errors[mine] = qgassom.reconstruction_errors(x[mine], energies, counts=ops["firing"])
            winners[mine] = qgassom.forward_filter(q, energies, firings.unit[mine], firings.tick[mine],
                                                   counts=ops["firing"])
    rewards, scale_errors = sample_rewards_q(errors, sample, scale, n, tables.min_firings)
    return {"unit": firings.unit, "tick": firings.tick, "post": firings.post, "x": x, "winner": winners,
            "error": errors, "reward": rewards, "scale_error": scale_errors}


class FirmwareEncoder(EventEncoder):
    """The event-driven encoder as the firmware model computes it. ``ops``: the operations the
    model counted, per part of the work (``WORK``); ``last_integers``: the last fixation's
    integer outputs (firing units and ticks, winners, errors, rewards: the golden vectors)."""

    def __init__(self, n_subspaces: int, overrides: dict, seed: int, params: EventEncoderParams | None = None,
                 requantize_every: int = REQUANTIZE_EVERY):
        super().__init__(n_subspaces, overrides, seed, params)
        self.tables = BlockTables.of(self.params)
        self.requantize_every = int(requantize_every)
        self.quantized_from: dict | None = None     # the float bases the chip holds
        self.quantized: dict | None = None
        self.ops = {part: Counter() for part in WORK}
        self.last_integers: dict | None = None

    def requantize(self) -> None:
        """Quantize the host's GASSOMs into the chip."""
        self.quantized_from = {s: g.state_dict() for s, g in self.gassoms.items()}
        self._quantize()

    def _quantize(self) -> None:
        from aec_events.gassom import Gassom
        self.quantized = {s: qgassom.quantize_gassom(Gassom.from_state_dict(g), self.params.stay_decay_us)
                          for s, g in self.quantized_from.items()}

    def score(self, fixation: FixationEvents, commands: list, t_us: int) -> list[Reward]:
        """The Rewards, stamped ``t_us``, of n commands from the fixation's events."""
        t0 = time.perf_counter()
        if self.quantized is None or self.state.fixations % self.requantize_every == 0:
            self.requantize()
        (pre_l, pre_r), (post_l, post_r) = command_torsions(commands)
        dropped = self.state.dropped
        streams = [valid_events(e, dropped) for e in
                   (fixation.pre_left, fixation.pre_right, fixation.post_left, fixation.post_right)]
        out = encode_fixation(self.tables, self.quantized, *streams,
                              (centre_q(fixation.target_left_px), centre_q(fixation.target_right_px)),
                              tuple(map(torsion_q, (pre_l, pre_r))), tuple(map(torsion_q, (post_l, post_r))),
                              self.ops)
        t1 = time.perf_counter()
        # the host learns from the chip's firings: their vectors and winners, in time order
        scale = (out["unit"] % BLOCKS) // PATCHES_PER_SCALE
        for i, name in enumerate(SCALES):
            mine = np.flatnonzero(scale == i)
            if len(mine):
                xs = torch.from_numpy(out["x"][mine].astype(np.float32) / (1 << F.X_FRAC_BITS))
                self._queue(name, xs, torch.from_numpy(out["winner"][mine]), out["tick"][mine], out["unit"][mine])
                self.state.firings[name] += len(mine)
        self.state.fixations += 1
        self.state.samples += len(commands)
        self.state.events += len(streams[2]) + len(streams[3])
        self.last_integers = {k: v for k, v in out.items() if k not in ("x", "post")}
        self.last_firings = FirmwareFirings(out["unit"], out["tick"], out["post"])
        self.last_winners = out["winner"]
        self.seconds["encode"] += t1 - t0            # the chip: blocks and its GASSOM
        self.seconds["gassom"] += time.perf_counter() - t1   # the host: learning
        unit = 1.0 / (1 << F.REWARD_FRAC_BITS)   # the chip's integers leave as floats
        return [Reward(t_us, c.iteration, float(r) * unit, tuple(float(e) * unit for e in es))
                for c, r, es in zip(commands, out["reward"], out["scale_error"])]

    def state_dict(self) -> dict:
        state = super().state_dict()
        state["firmware"] = {"requantize_every": self.requantize_every, "quantized_from": self.quantized_from}
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        firmware = state.get("firmware")
        if firmware:
            self.requantize_every = int(firmware["requantize_every"])
        if firmware and firmware["quantized_from"] is not None:
            self.quantized_from = firmware["quantized_from"]
            self._quantize()
        else:
            self.quantized, self.quantized_from = None, None

    def statistics(self) -> dict:
        stats = super().statistics()
        stats["saturated"] = sum(c["saturated"] for c in self.ops.values())
        stats["aged_out"] = sum(c["aged_out"] for c in self.ops.values())
        return stats


__all__ = ["FirmwareEncoder", "FirmwareError", "REQUANTIZE_EVERY", "sample_rewards_q"]
