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
