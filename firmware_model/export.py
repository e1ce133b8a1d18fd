"""Export a policy for firmware: ``firmware.bin`` (the blob) and ``aec_firmware.h`` (its layout).

The policy's regions (``policy_regions``), by stable names, for net prefix ``cs``
(cycloversion) and ``cg`` (cyclovergence):

=============  =====  =======  ======================  =======================================
region         dtype  shape    fraction bits           what
=============  =====  =======  ======================  =======================================
``<p>_w1``     int16  (10, 3)  w1_frac (per net)       layer 1 weights per degree of state
``<p>_b1``     int32  (10,)    8 + w1_frac             layer 1 biases (normalization folded in)
``<p>_w2``     int16  (10,)    w2_frac (per net)       layer 2 weights
``<p>_b2``     int32  (1,)     15 + w2_frac            layer 2 bias
``<p>_anchor`` int32  (1,)     0                       1: output raw(P,T,V) - raw(0,0,V)
tanh_table     int16  (513,)   15                      tanh(-8 + k/32), k = 0..512
=============  =====  =======  ======================  =======================================

Other regions (the encoder's) come in through ``extra_regions``; their formats are theirs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aec_events.metrics import PAN_RANGE, TILT_RANGE, VERGENCE_RANGE
from aec_events.policy import HIDDEN
from aec_events.policy_file import load_policy

from . import formats
from .blob import HEADER_FIELDS, Region, c_header, read_blob, write_blob
from .policy import (NAMES, STATE_MAX_Q, QuantizedTorsionNet, quantize_policy, state_to_q,
                     tanh_table, torsion)

PREFIXES = {"cycloversion": "cs", "cyclovergence": "cg"}
BLOB_FILE = "firmware.bin"
HEADER_FILE = "aec_firmware.h"


def net_regions(prefix: str, qnet: QuantizedTorsionNet) -> list[Region]:
    """The regions of one quantized net."""
    s, t = formats.POLICY_STATE_FRAC_BITS, formats.TANH_FRAC_BITS
    return [Region(f"{prefix}_w1", qnet.w1, qnet.w1_frac, "layer 1 weights (hidden, 3) per deg of (P, T, V)"),
            Region(f"{prefix}_b1", qnet.b1, s + qnet.w1_frac, "layer 1 biases, the accumulator's format"),
            Region(f"{prefix}_w2", qnet.w2, qnet.w2_frac, "layer 2 weights"),
            Region(f"{prefix}_b2", np.array([qnet.b2], np.int32), t + qnet.w2_frac,
                   "layer 2 bias, the accumulator's format"),
            Region(f"{prefix}_anchor", np.array([qnet.anchor_primary], np.int32), 0,
                   "1: output raw(P, T, V) - raw(0, 0, V)")]


def table_region() -> Region:
    return Region("tanh_table", np.array(tanh_table()), formats.TANH_FRAC_BITS,
                  f"tanh(-{formats.TANH_RANGE} + k / {1 << formats.TANH_STEP_BITS}), Q15, "
                  f"linear interpolation")


def policy_regions(policy) -> list[Region]:
    """The regions of a Policy: both nets (``cs_*``, ``cg_*``) and the tanh table."""
    qnets = quantize_policy(policy)
    return [r for name in NAMES for r in net_regions(PREFIXES[name], qnets[name])] + [table_region()]


def policy_from_regions(regions: dict) -> dict[str, QuantizedTorsionNet]:
    """The quantized nets back from regions by name (e.g. ``read_blob``'s): the inverse of
    ``policy_regions`` for the nets."""
    def net(p):
        w1, w2 = regions[f"{p}_w1"], regions[f"{p}_w2"]
        return QuantizedTorsionNet(w1.array.astype(np.int16), regions[f"{p}_b1"].array.astype(np.int32),
                                   w2.array.astype(np.int16), int(regions[f"{p}_b2"].array[0]),
                                   int(w1.frac_bits), int(w2.frac_bits),
                                   int(regions[f"{p}_anchor"].array[0]))
    return {name: net(PREFIXES[name]) for name in NAMES}


def policy_constants() -> dict[str, int]:
    """The formats firmware needs that are no region's (become ``AEC_<NAME>`` defines; the
    table's length is ``AEC_TANH_TABLE_LEN``, the region's)."""
    f = formats
    return {"policy_hidden": HIDDEN, "policy_state_frac_bits": f.POLICY_STATE_FRAC_BITS,
            "policy_state_max_q": STATE_MAX_Q, "policy_torsion_frac_bits": f.POLICY_TORSION_FRAC_BITS,
            "tanh_range": f.TANH_RANGE, "tanh_step_bits": f.TANH_STEP_BITS,
            "tanh_interp_bits": f.TANH_INTERP_BITS, "tanh_frac_bits": f.TANH_FRAC_BITS}


def golden_states(n_random: int = 32, seed: int = 0) -> np.ndarray:
    """States (int32 Q8 deg) for a self-test: the corners, edge centres and centre of the
    evaluation range, random states in it, and the extremes of the accepted range (which drive
    tanh into its saturation)."""
    axes = [np.linspace(*r, 3) for r in (PAN_RANGE, TILT_RANGE, VERGENCE_RANGE)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    lo, hi = np.array([PAN_RANGE[0], TILT_RANGE[0], VERGENCE_RANGE[0]]), \
        np.array([PAN_RANGE[1], TILT_RANGE[1], VERGENCE_RANGE[1]])
    random = lo + (hi - lo) * rng.random((n_random, 3))
    m = formats.POLICY_STATE_MAX_DEG
    extremes = np.array([[m, m, m], [-m, -m, -m], [m, -m, 0], [-m, m, m], [0, 0, 0]], float)
    return state_to_q(np.concatenate([lattice, random, extremes]))


def policy_golden(qnets: dict[str, QuantizedTorsionNet], states_q: np.ndarray | None = None) -> dict:
    """Golden vectors: ``states`` (N, 3) int32 Q8 deg and the fixed-point model's outputs
    ``cs`` and ``cg`` (N,) int32 Q12 deg."""
    states_q = golden_states() if states_q is None else states_q
    return {"states": states_q, **{PREFIXES[n]: torsion(qnets[n], states_q) for n in NAMES}}


def export(policy_path_or_name, out_dir, extra_regions=(), golden: dict | None = None,
           constants: dict | None = None) -> dict:
    """Write ``firmware.bin`` and ``aec_firmware.h`` for a policy (a path or a shipped name) into
    ``out_dir``: its regions, then ``extra_regions``. ``golden`` None writes the policy's default
    golden vectors (``policy_golden``), ``{}`` none. Returns a summary: the paths, the blob's
    size and CRC32, and the bytes of each region."""
    policy = load_policy(policy_path_or_name)
    regions = policy_regions(policy) + list(extra_regions)
    if golden is None:
        golden = policy_golden(policy_from_regions({r.name: r for r in regions}))
    blob = write_blob(regions)
    read_blob(blob)                        # what we ship, we can read back
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / BLOB_FILE).write_bytes(blob)
    header = c_header(regions, golden, constants={**policy_constants(), **(constants or {})})
    (out / HEADER_FILE).write_text(header)
    return {"policy": str(policy_path_or_name), "blob": str(out / BLOB_FILE),
            "header": str(out / HEADER_FILE), "total_bytes": len(blob),
            "crc32": int.from_bytes(blob[HEADER_FIELDS["CRC32"]:HEADER_FIELDS["CRC32"] + 4], "little"),
            "regions": {r.name: int(r.array.nbytes) for r in regions}}


# --- the encoder's regions -------------------------------------------------------------------
def encoder_regions(quantized: dict, tables) -> list[Region]:
    """The encoder's regions: per scale (``c`` coarse, ``f`` fine) the GASSOM's bases,
    transition kernel, emission and stay tables; the blocks' decay tables and deposit."""
    from .gassom import QuantizedGassom
    regions = []
    for scale, prefix in (("coarse", "c"), ("fine", "f")):
        q: QuantizedGassom = quantized[scale]
        regions += [
            Region(f"{prefix}_bases", np.ascontiguousarray(q.bases), q.basis_shift,
                   f"{scale} GASSOM: (400, 2, N) basis vectors"),
            Region(f"{prefix}_kernel", np.ascontiguousarray(q.kernel), formats.KERNEL_FRAC_BITS,
                   f"{scale} GASSOM: 1-D transition kernel, 1/rowsum folded in"),
            Region(f"{prefix}_em_high", np.ascontiguousarray(q.emission_high), formats.EMISSION_FRAC_BITS,
                   f"{scale} GASSOM: emission, high part of the index"),
            Region(f"{prefix}_em_low", np.ascontiguousarray(q.emission_low), formats.EMISSION_FRAC_BITS,
                   f"{scale} GASSOM: emission, low part of the index"),
            Region(f"{prefix}_stay", np.ascontiguousarray(q.stay_table), formats.STAY_FRAC_BITS,
                   f"{scale} GASSOM: stay weight by (dt ticks >> STAY_TICK_SHIFT)"),
        ]
    regions += [
        Region("growth", tables.growth, formats.DECAY_FRAC_BITS, "exp(k tick / decay) within an epoch"),
        Region("age_high", tables.age_high, formats.DECAY_FRAC_BITS, "exp(-(k << AGE_LOW_BITS) tick / decay)"),
        Region("age_low", tables.age_low, formats.DECAY_FRAC_BITS, "exp(-k tick / decay)"),
        Region("deposit_c", tables.deposit[0], formats.DEPOSIT_FRAC_BITS, "coarse deposit, one axis"),
        Region("deposit_f", tables.deposit[1], formats.DEPOSIT_FRAC_BITS, "fine deposit, one axis"),
    ]
    return regions


def encoder_constants(quantized: dict, tables) -> dict[str, int]:
    """The encoder's formats and scalars that are no region's (``AEC_<NAME>`` defines)."""
    f = formats
    out = {"tick_shift": f.TICK_SHIFT, "epoch_ticks": f.EPOCH_TICKS, "age_low_bits": f.AGE_LOW_BITS,
           "epoch_decay_q16": tables.epoch_decay, "threshold": tables.threshold,
           "min_firings": tables.min_firings,
           "event_weight_coarse": f.EVENT_WEIGHT[0], "event_weight_fine": f.EVENT_WEIGHT[1],
           "address_frac_bits": f.ADDRESS_FRAC_BITS, "angle_frac_bits": f.ANGLE_FRAC_BITS,
           "trig_frac_bits": f.TRIG_FRAC_BITS, "bin_shift": f.BIN_SHIFT, "x_frac_bits": f.X_FRAC_BITS,
           "energy_frac_bits": f.ENERGY_FRAC_BITS, "projection_frac_bits": f.PROJECTION_FRAC_BITS,
           "stay_tick_shift": f.STAY_TICK_SHIFT, "subspaces": quantized["fine"].n_subspaces}
    for scale, prefix in (("coarse", "c"), ("fine", "f")):
        out[f"{prefix}_emission_shift"] = quantized[scale].emission_shift
    return out


def export_checkpoint_or_policy(path_or_name, out_dir) -> dict:
    """``export`` of a policy, with the encoder's regions when ``path_or_name`` is a training
    checkpoint (it holds the GASSOMs) and the encoder's golden vectors
    (tests/data/firmware_golden.npz) as a second blob, ``golden.bin``, with ``aec_golden.h``."""
    from aec_events.checkpoint import read_checkpoint
    from aec_events.event_encoder import EventEncoderParams
    from aec_events.gassom import Gassom
    from aec_events.policy_file import policy_path
    from .blocks import BlockTables
    from .gassom import quantize_gassom
    state = read_checkpoint(policy_path(path_or_name))
    extra, constants = [], {}
    if "gassoms" in state:
        params = EventEncoderParams(**state["config"].get("event_encoder", {}))
        tables = BlockTables.of(params)
        quantized = {s: quantize_gassom(Gassom.from_state_dict(g), params.stay_decay_us)
                     for s, g in state["gassoms"].items()}
        extra, constants = encoder_regions(quantized, tables), encoder_constants(quantized, tables)
    summary = export(path_or_name, out_dir, extra_regions=extra, constants=constants)
    summary["encoder"] = bool(extra)
    summary.update(export_golden(out_dir))
    return summary


GOLDEN_NPZ = Path(__file__).resolve().parents[1] / "tests" / "data" / "firmware_golden.npz"
GOLDEN_BLOB, GOLDEN_HEADER = "golden.bin", "aec_golden.h"


def export_golden(out_dir, golden_npz: Path = GOLDEN_NPZ) -> dict:
    """The encoder's golden vectors (inputs: a recorded fixation's events, torsions, GASSOMs
    and tables; outputs: firings, winners, errors, rewards) as ``golden.bin`` and
    ``aec_golden.h``; nothing when the file is not there (an installed package)."""
    if not golden_npz.exists():
        return {}
    data = np.load(golden_npz)
    regions = []
    for name in data.files:
        array = np.asarray(data[name])
        short = name.replace("post_", "po_").replace("pre_", "pr_").replace("right", "r").replace("left", "l") \
            .replace("emission_", "em_").replace("coarse_", "c_").replace("fine_", "f_").replace("table_", "t_")
        regions.append(Region(short[:16], np.ascontiguousarray(array.reshape(-1) if array.ndim == 0 else array)
                              .astype(np.int64 if array.dtype.kind == "i" and np.abs(array).max(initial=0) >= 2 ** 31
                                      else np.int32), 0, name))
    blob = write_blob(regions)
    read_blob(blob)
    out = Path(out_dir)
    (out / GOLDEN_BLOB).write_bytes(blob)
    (out / GOLDEN_HEADER).write_text(c_header(regions, guard="AEC_GOLDEN_H"))
    return {"golden_blob": str(out / GOLDEN_BLOB), "golden_header": str(out / GOLDEN_HEADER)}
