"""Golden vectors (docs/firmware.md): a recorded fixation's events in, the firmware's integer
outputs out, every input an integer (the GASSOMs and tables as the chip holds them), so that a
model or a chip reproduces them bit for bit.

    python -m firmware_model.golden recordings/emulator_o10.mcap tests/data/firmware_golden.npz

The fixation is the recording's first with events before and after its saccade, each buffer cut
to its first ``GOLDEN_EVENTS`` events (small enough for a C header), scored for ``SAMPLES``
torsion samples under a GASSOM pair of ``SUBSPACES`` subspaces drawn from ``SEED``, with the
blocks' threshold lowered to ``THRESHOLD`` so that this short stream fires.
"""

from __future__ import annotations

import dataclasses
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from aec_events.event_encoder import EventEncoderParams
from aec_events.gassom import Gassom, GassomParams
from aec_events.input_vectors import INPUT_DIM, SCALES

from .blocks import BlockTables, centre_q, torsion_q
from .encoder import WORK, encode_fixation
from .gassom import QuantizedGassom, quantize_gassom

GOLDEN_EVENTS = 4096
THRESHOLD = 10.0
SUBSPACES = 16
SEED = 0
# (cycloversion, cyclovergence) of each sample, the same before and after the saccade (deg)
TORSIONS_DEG = ((0.0, 0.0), (2.0, -1.5), (-3.0, 4.0), (1.0, 8.0))
BUFFERS = ("pre_left", "pre_right", "post_left", "post_right")
OUTPUTS = ("unit", "tick", "winner", "error", "reward", "scale_error")
QUANTIZED_ARRAYS = ("bases", "kernel", "emission_high", "emission_low", "stay_table")
QUANTIZED_INTS = ("n_subspaces", "side", "dim", "bits", "basis_shift", "emission_shift")


def golden_inputs(fixation) -> dict:
    """The integer inputs of a recorded fixation (FixationEvents) cut to GOLDEN_EVENTS per
    buffer, with the samples' torsions (Q24 rad per eye) and the chip's GASSOMs and tables."""
    from aec_events.geometry import eye_torsions
    out = {}
    for name in BUFFERS:
        events = getattr(fixation, name)[:GOLDEN_EVENTS]
        for field in ("t", "x", "y"):
            out[f"{name}_{field}"] = events[field].astype(np.int64)
        out[f"{name}_p"] = events["p"].astype(np.int64)
    out["targets_q"] = np.array([centre_q(fixation.target_left_px), centre_q(fixation.target_right_px)], np.int64)
    cs, cg = np.array(TORSIONS_DEG).T
    left, right = eye_torsions(cs, cg)
    out["angles_q"] = np.stack([torsion_q(left), torsion_q(right)])     # (eye, sample)
    params = EventEncoderParams(threshold=THRESHOLD)
    tables = BlockTables.of(params)
    for f in dataclasses.fields(tables):
        value = getattr(tables, f.name)
        if f.name == "deposit":
            out["deposit_coarse"], out["deposit_fine"] = (np.asarray(d, np.int64) for d in value)
        else:
            out[f"table_{f.name}"] = np.asarray(value, np.int64)
    for i, scale in enumerate(SCALES):
        g = Gassom(GassomParams(n_subspaces=SUBSPACES, dim=INPUT_DIM), seed=SEED + i)
        q = quantize_gassom(g, params.stay_decay_us)
        for name in QUANTIZED_ARRAYS:
            out[f"{scale}_{name}"] = np.asarray(getattr(q, name), np.int64)
        for name in QUANTIZED_INTS:
            out[f"{scale}_{name}"] = np.int64(getattr(q, name))
    return out


def _events(inputs: dict, name: str) -> np.ndarray:
    from aec_events.events import make_events
    return make_events(inputs[f"{name}_t"], inputs[f"{name}_x"], inputs[f"{name}_y"], inputs[f"{name}_p"].astype(bool))


def run_golden(inputs: dict) -> dict:
    """The firmware's integer outputs of golden inputs (``OUTPUTS``), from the integers alone."""
    tables = BlockTables(growth=inputs["table_growth"].astype(np.int32), epoch_decay=int(inputs["table_epoch_decay"]),
                         age_high=inputs["table_age_high"].astype(np.int32),
                         age_low=inputs["table_age_low"].astype(np.int32),
                         deposit=(inputs["deposit_coarse"].astype(np.int16), inputs["deposit_fine"].astype(np.int16)),
                         threshold=int(inputs["table_threshold"]), min_firings=int(inputs["table_min_firings"]))
    quantized = {}
    for scale in SCALES:
        bits = int(inputs[f"{scale}_bits"])
        arrays = {name: inputs[f"{scale}_{name}"].astype(np.int32) for name in QUANTIZED_ARRAYS}
        arrays["bases"] = inputs[f"{scale}_bases"].astype(np.int16 if bits == 16 else np.int8)
        quantized[scale] = QuantizedGassom(**{n: int(inputs[f"{scale}_{n}"]) for n in QUANTIZED_INTS}, **arrays)
    angles = inputs["angles_q"]
    ops = {part: Counter() for part in WORK}
    out = encode_fixation(tables, quantized, *(_events(inputs, b) for b in BUFFERS),
                          tuple(map(tuple, inputs["targets_q"])), (angles[0], angles[1]), (angles[0], angles[1]), ops)
    return {name: np.asarray(out[name], np.int64) for name in OUTPUTS}


def recorded_fixation(recording: Path):
    """The first fixation of a recording with events in its pre and post buffers."""
    from aec_events.build import build_address_filter, build_eyes, build_source
    from aec_events.config import TrainConfig
    config = TrainConfig(recording=str(recording), encoder="firmware", prefetch_fixations=0, threads=1)
    _, eyes = build_eyes(config)
    source = build_source(config, eyes, build_address_filter(config), worker="thread")
    for _ in range(20):
        fixation = source.next().events
        if len(fixation.post_left) + len(fixation.post_right) and len(fixation.pre_left) + len(fixation.pre_right):
            return fixation
    raise ValueError(f"{recording}: no fixation with events before and after its saccade in its first 20")


def write_golden(recording: Path, out: Path) -> dict:
    """Golden inputs and outputs of the recording's first fixation, as one .npz."""
    inputs = golden_inputs(recorded_fixation(recording))
    outputs = run_golden(inputs)
    np.savez_compressed(out, **inputs, **{f"out_{k}": v for k, v in outputs.items()})
    return {"firings": len(outputs["unit"]), "rewards": outputs["reward"].tolist()}


if __name__ == "__main__":
    print(write_golden(Path(sys.argv[1]), Path(sys.argv[2])))
