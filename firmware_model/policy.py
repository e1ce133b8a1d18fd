"""The torsion policy nets (``aec_events.policy.TorsionNet``) in fixed point.

A net is 3 -> 10 tanh -> 1. On the chip it is integers only (formats: the "policy nets"
section of ``firmware_model/formats.py``):

* the state s = (P, T, V) arrives as int32 Q8 degrees (``POLICY_STATE_FRAC_BITS``), each
  |angle| <= ``POLICY_STATE_MAX_DEG``;
* layer 1: ``acc1 = b1 + W1 s`` with W1 int16 Q(w1_frac) per degree, the input normalization
  z = (s - centre) / scale folded into W1 and b1 on the host; acc1 int32 Q(8 + w1_frac);
* tanh by a table (int16 Q15, x in [-8, 8] step 1/32, linear interpolation, saturating to the
  end entries outside);
* layer 2: ``acc2 = b2 + W2 t`` with W2 int16 Q(w2_frac), t Q15; acc2 int32 Q(15 + w2_frac),
  rounded to the output, int32 Q12 degrees (``POLICY_TORSION_FRAC_BITS``);
* ``anchor_primary``: the output is raw(P, T, V) - raw(0, 0, V), as the float net.

``quantize_net`` runs once on the host (floats allowed there); ``torsion`` is the chip's
computation, integer numpy only, vectorized over any number of states. Its int32 accumulators
cannot overflow for an accepted state: the fraction bits are chosen at quantization so that the
worst case fits (``QuantizedTorsionNet`` checks it); a clamp is still applied and counted
(``saturated``), never a silent wrap. The C rendering of the same arithmetic lives in
tests/test_firmware_blob.py and agrees bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from aec_events.policy import TorsionNet

from .formats import (POLICY_MAX_WEIGHT_FRAC_BITS, POLICY_STATE_FRAC_BITS, POLICY_STATE_MAX_DEG,
                      POLICY_TORSION_FRAC_BITS, TANH_FRAC_BITS, TANH_INTERP_BITS, TANH_RANGE,
                      TANH_STEP_BITS, TANH_TABLE_SIZE)

INT16_MAX = (1 << 15) - 1
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
STATE_MAX_Q = POLICY_STATE_MAX_DEG << POLICY_STATE_FRAC_BITS
# tanh's argument in the table's position units: 2^-(step + interp bits) = 2^-15 of x
POSITION_BITS = TANH_STEP_BITS + TANH_INTERP_BITS
POSITION_OFFSET = TANH_RANGE << POSITION_BITS          # x = -TANH_RANGE is position 0
POSITION_MAX = (TANH_TABLE_SIZE - 1) << TANH_INTERP_BITS
TANH_MAX_Q = INT16_MAX                                 # the table's largest entry, bounds t
NAMES = ("cycloversion", "cyclovergence")
COUNT_KEYS = ("mac", "add", "table_read", "shift", "compare", "saturated", "tanh_clamped")


@lru_cache(maxsize=1)
def tanh_table() -> np.ndarray:
    """The tanh table: int16 Q15, tanh(-8 + k / 32) for k = 0 .. 512 (host side, once)."""
    x = np.arange(TANH_TABLE_SIZE) / (1 << TANH_STEP_BITS) - TANH_RANGE
    table = np.clip(np.round(np.tanh(x) * (1 << TANH_FRAC_BITS)), -INT16_MAX, INT16_MAX)
    table = table.astype(np.int16)
    table.setflags(write=False)
    return table


@dataclass(frozen=True, eq=False)
class QuantizedTorsionNet:
    """One policy net in fixed point.

    w1 (10, 3) int16 Q(w1_frac) per degree of state (normalization folded in); b1 (10,) int32
    Q(8 + w1_frac); w2 (10,) int16 Q(w2_frac); b2 int32 Q(15 + w2_frac); anchor_primary 0 or 1.
    Construction checks the dtypes, shapes and that no int32 accumulator can overflow for a
    state within ``POLICY_STATE_MAX_DEG``.
    """
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: int
    w1_frac: int
    w2_frac: int
    anchor_primary: int = 0

    def __post_init__(self):
        hidden = len(self.b1)
        for name, array, dtype, shape in (("w1", self.w1, np.int16, (hidden, 3)),
                                          ("b1", self.b1, np.int32, (hidden,)),
                                          ("w2", self.w2, np.int16, (hidden,))):
            if not isinstance(array, np.ndarray) or array.dtype != dtype or array.shape != shape:
                raise ValueError(f"QuantizedTorsionNet.{name}: want {np.dtype(dtype).name} "
                                 f"{shape}, got {getattr(array, 'dtype', type(array).__name__)} "
                                 f"{getattr(array, 'shape', '')}")
        for name in ("b2", "w1_frac", "w2_frac", "anchor_primary"):
            if not isinstance(getattr(self, name), (int, np.integer)):
                raise ValueError(f"QuantizedTorsionNet.{name} must be an int")
        if not INT32_MIN <= int(self.b2) <= INT32_MAX:
            raise ValueError("QuantizedTorsionNet.b2 does not fit int32")
        if self.anchor_primary not in (0, 1):
            raise ValueError("QuantizedTorsionNet.anchor_primary must be 0 or 1")
        if self.acc1_shift < 0:
            raise ValueError(f"QuantizedTorsionNet.w1_frac {self.w1_frac} < "
                             f"{POSITION_BITS - POLICY_STATE_FRAC_BITS}: too coarse for the table")
        bound1, bound2 = accumulator_bounds(self.w1, self.b1, self.w2, self.b2,
                                            self.acc1_shift, self.out_shift)
        if bound1 > INT32_MAX or bound2 > INT32_MAX:
            raise ValueError(f"QuantizedTorsionNet: worst-case accumulators {bound1}, {bound2} "
                             f"overflow int32")
        for name in ("w1", "b1", "w2"):   # a private read-only copy: frozen means frozen
            array = getattr(self, name).copy()
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def hidden(self) -> int:
        return len(self.b1)

    @property
    def acc1_shift(self) -> int:
        """Right shift from layer 1's accumulator to a table position (2^-15 of x)."""
        return POLICY_STATE_FRAC_BITS + self.w1_frac - POSITION_BITS

    @property
    def out_shift(self) -> int:
        """Right shift from layer 2's accumulator to the output (Q12 deg)."""
        return TANH_FRAC_BITS + self.w2_frac - POLICY_TORSION_FRAC_BITS


def accumulator_bounds(w1, b1, w2, b2, acc1_shift: int, out_shift: int) -> tuple[int, int]:
    """Worst-case |accumulator| of each layer (with the rounding half added before a shift),
    over every state within ``POLICY_STATE_MAX_DEG`` and every table output."""
    half1 = (1 << acc1_shift) >> 1
    half2 = (1 << out_shift) >> 1
    bound1 = int((np.abs(w1.astype(np.int64)).sum(1) * STATE_MAX_Q
                  + np.abs(b1.astype(np.int64))).max()) + half1
    bound2 = int(np.abs(w2.astype(np.int64)).sum() * TANH_MAX_Q + abs(int(b2))) + half2
    return bound1, bound2


def _folded(net: TorsionNet) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The float net with the normalization folded into layer 1: W1' per degree, b1', W2, b2."""
    w1 = net.hidden.weight.detach().double().numpy()
    b1 = net.hidden.bias.detach().double().numpy()
    centre = net.centre.double().numpy()
    scale = net.scale.double().numpy()
    w1f = w1 / scale
    return w1f, b1 - w1f @ centre, net.out.weight.detach().double().numpy()[0], \
        float(net.out.bias.detach().double().numpy()[0])


def quantize_net(net: TorsionNet) -> QuantizedTorsionNet:
    """Quantize a float net (host side, once): per layer the most fraction bits that fit int16
    weights and keep the worst-case int32 accumulator in range."""
    w1f, b1f, w2f, b2f = _folded(net)
    w1q = b1q = w1_frac = None
    for frac in range(POLICY_MAX_WEIGHT_FRAC_BITS, POSITION_BITS - POLICY_STATE_FRAC_BITS - 1, -1):
        w, b = np.round(w1f * 2.0 ** frac), np.round(b1f * 2.0 ** (POLICY_STATE_FRAC_BITS + frac))
        if np.abs(w).max() > INT16_MAX or np.abs(b).max() > INT32_MAX:
            continue
        w, b = w.astype(np.int16), b.astype(np.int32)
        if accumulator_bounds(w, b, np.zeros(1, np.int16), 0,
                              POLICY_STATE_FRAC_BITS + frac - POSITION_BITS, 0)[0] <= INT32_MAX:
            w1q, b1q, w1_frac = w, b, frac
            break
    if w1q is None:
        raise ValueError("quantize_net: layer 1 too large for int16 weights / int32 accumulator")
    w2q = b2q = w2_frac = None
    for frac in range(POLICY_MAX_WEIGHT_FRAC_BITS, POLICY_TORSION_FRAC_BITS - TANH_FRAC_BITS - 1, -1):
        w, b = np.round(w2f * 2.0 ** frac), round(b2f * 2.0 ** (TANH_FRAC_BITS + frac))
        if np.abs(w).max() > INT16_MAX or abs(b) > INT32_MAX:
            continue
        w = w.astype(np.int16)
        out_shift = TANH_FRAC_BITS + frac - POLICY_TORSION_FRAC_BITS
        if accumulator_bounds(w1q, b1q, w, b, 0, out_shift)[1] <= INT32_MAX:
            w2q, b2q, w2_frac = w, int(b), frac
            break
    if w2q is None:
        raise ValueError("quantize_net: layer 2 too large for int16 weights / int32 accumulator")
    return QuantizedTorsionNet(w1q, b1q, w2q, b2q, w1_frac, w2_frac, int(bool(net.anchor_primary)))


def zero_net(hidden: int = 10) -> QuantizedTorsionNet:
    """A net whose output is 0 everywhere: a policy held at zero torsion (``Policy.learned``)."""
    return QuantizedTorsionNet(np.zeros((hidden, 3), np.int16), np.zeros(hidden, np.int32),
                               np.zeros(hidden, np.int16), 0, POSITION_BITS, 0, 0)


def quantize_policy(policy) -> dict[str, QuantizedTorsionNet]:
    """Both nets of an ``aec_events`` Policy, by name; a net the run did not learn is held at
    zero as ``Policy`` holds it (``zero_net``)."""
    nets = {"cycloversion": policy.cycloversion_net, "cyclovergence": policy.cyclovergence_net}
    return {name: quantize_net(net) if policy.learned(name) else zero_net(net.hidden.out_features)
            for name, net in nets.items()}


# --- conversions at the chip's boundary (host side) -------------------------------------------

def state_to_q(states_deg) -> np.ndarray:
    """States in degrees -> int32 Q8 (round to nearest); ValueError outside the accepted range."""
    states = np.asarray(states_deg, dtype=float)
    if not np.all(np.isfinite(states)):
        raise ValueError("state_to_q: states must be finite")
    q = np.round(states * (1 << POLICY_STATE_FRAC_BITS))
    if np.abs(q).max(initial=0) > STATE_MAX_Q:
        raise ValueError(f"state_to_q: |angle| > {POLICY_STATE_MAX_DEG} deg")
    return q.astype(np.int32)


def torsion_to_deg(torsion_q) -> np.ndarray:
    """Output int32 Q12 -> degrees."""
    return np.asarray(torsion_q, dtype=float) / (1 << POLICY_TORSION_FRAC_BITS)


# --- the chip's computation (integers only) ----------------------------------------------------

def _count(counts: dict | None, key: str, n) -> None:
    if counts is not None:
        counts[key] = counts.get(key, 0) + int(n)


def _rshift_round(x: np.ndarray, shift: int, counts) -> np.ndarray:
    """Round-half-up arithmetic right shift (floor of (x + 2^(shift-1)) / 2^shift)."""
    if shift == 0:
        return x
    _count(counts, "add", x.size)
    _count(counts, "shift", x.size)
    return (x + (1 << (shift - 1))) >> shift


def _saturate32(x: np.ndarray, counts) -> np.ndarray:
    """Clamp an accumulator to int32, counting clamps (none can happen for a valid net and
    state: the bounds are checked at construction; this is the guard against a silent wrap)."""
    _count(counts, "compare", 2 * x.size)
    over = (x > INT32_MAX) | (x < INT32_MIN)
    _count(counts, "saturated", np.count_nonzero(over))
    return np.clip(x, INT32_MIN, INT32_MAX)


def _tanh_q15(acc1: np.ndarray, shift: int, counts) -> np.ndarray:
    """tanh of layer 1's accumulators by the table, Q15 (int64 holding int32 values)."""
    table = tanh_table().astype(np.int64)
    u = _rshift_round(acc1, shift, counts) + POSITION_OFFSET
    _count(counts, "add", u.size)
    clamped = (u < 0) | (u > POSITION_MAX)
    _count(counts, "tanh_clamped", np.count_nonzero(clamped))
    u = np.clip(u, 0, POSITION_MAX)
    k = np.minimum(u >> TANH_INTERP_BITS, TANH_TABLE_SIZE - 2)   # the top entry interpolates with f = 2^10
    f = u - (k << TANH_INTERP_BITS)
    lo, hi = table[k], table[k + 1]
    _count(counts, "compare", 3 * u.size)
    _count(counts, "shift", 2 * u.size)
    _count(counts, "add", 2 * u.size)
    _count(counts, "table_read", 2 * u.size)
    # hi - lo >= 0 (tanh rises), so the product and its rounding shift stay non-negative
    interp = _rshift_round((hi - lo) * f, TANH_INTERP_BITS, counts)
    _count(counts, "mac", u.size)
    return lo + interp


def _raw(qnet: QuantizedTorsionNet, state: np.ndarray, counts) -> np.ndarray:
    """The net without anchoring: (N, 3) int64 states -> (N,) int64 outputs, Q12 deg."""
    acc1 = _saturate32(state @ qnet.w1.astype(np.int64).T + qnet.b1.astype(np.int64), counts)
    _count(counts, "mac", acc1.size * 3)
    _count(counts, "add", acc1.size)
    t = _tanh_q15(acc1, qnet.acc1_shift, counts)
    acc2 = _saturate32(t @ qnet.w2.astype(np.int64) + np.int64(qnet.b2), counts)
    _count(counts, "mac", t.size)
    _count(counts, "add", len(acc2))
    return _rshift_round(acc2, qnet.out_shift, counts)


def validate_state(state_q) -> np.ndarray:
    """The checks on the chip's input: an int32 array (..., 3) within the accepted range."""
    if not isinstance(state_q, np.ndarray):
        raise ValueError(f"torsion: state must be a numpy int32 array, got {type(state_q).__name__}")
    if state_q.dtype != np.int32:
        raise ValueError(f"torsion: state dtype must be int32 (Q{POLICY_STATE_FRAC_BITS} deg), "
                         f"got {state_q.dtype}")
    if state_q.ndim == 0 or state_q.shape[-1] != 3:
        raise ValueError(f"torsion: state shape must be (..., 3) = (P, T, V), got {state_q.shape}")
    if state_q.size and np.abs(state_q.astype(np.int64)).max() > STATE_MAX_Q:
        raise ValueError(f"torsion: state out of range: |angle| > {POLICY_STATE_MAX_DEG} deg "
                         f"({STATE_MAX_Q} in Q{POLICY_STATE_FRAC_BITS})")
    return state_q


def torsion(qnet: QuantizedTorsionNet, state_q: np.ndarray, counts: dict | None = None) -> np.ndarray:
    """Mean torsion, int32 Q12 deg, for states int32 Q8 deg of shape (..., 3) = (P, T, V).

    Integer arithmetic only (int64 numpy holds the int32 accumulators so that a clamp can be
    seen and counted). ``counts`` (optional) gains the operations done: ``mac``, ``add``,
    ``table_read``, ``shift``, ``compare``, plus ``saturated`` (accumulator clamps, 0 for a valid
    net) and ``tanh_clamped`` (arguments beyond the table's range)."""
    validate_state(state_q)
    state = state_q.reshape(-1, 3).astype(np.int64)
    _count(counts, "compare", 2 * state.size)          # the range check
    out = _raw(qnet, state, counts)
    if qnet.anchor_primary:
        primary = np.zeros_like(state)
        primary[:, 2] = state[:, 2]
        out = out - _raw(qnet, primary, counts)
        _count(counts, "add", len(out))
    return _saturate32(out, counts).astype(np.int32).reshape(state_q.shape[:-1])


# --- agreement with the float policy (host side) -----------------------------------------------

def agreement(policy, states_deg: np.ndarray) -> dict[str, dict[str, float]]:
    """|fixed point - float| (deg) per net over states (N, 3) in degrees: ``max`` and ``p99.9``
    against the float net itself (``net``) and against the Policy's output (``policy``; a net
    the run did not learn is zero in both)."""
    from aec_events.policy_file import net_means
    states_deg = np.asarray(states_deg, dtype=float)
    states_q = state_to_q(states_deg)
    qpolicy = quantize_policy(policy)
    out = {}
    for name, net in (("cycloversion", policy.cycloversion_net),
                      ("cyclovergence", policy.cyclovergence_net)):
        d_net = np.abs(torsion_to_deg(torsion(quantize_net(net), states_q)) - net_means(net, states_deg))
        d_pol = np.abs(torsion_to_deg(torsion(qpolicy[name], states_q))
                       - getattr(policy, name)(*states_deg.T))
        out[name] = {"net_max": float(d_net.max()), "net_p99.9": float(np.percentile(d_net, 99.9)),
                     "policy_max": float(d_pol.max()), "policy_p99.9": float(np.percentile(d_pol, 99.9))}
    return out


if __name__ == "__main__":  # the agreement of every shipped policy over the paper's 10^6 grid
    import torch

    from aec_events.metrics import evaluation_grid
    from aec_events.policy_file import load_policy
    from aec_events.pretrained import shipped_names
    torch.set_num_threads(1)
    grid = evaluation_grid()
    print(f"{'policy':22s} {'net':14s} {'max':>8s} {'p99.9':>8s}  (deg, fixed point vs float net)")
    for shipped in shipped_names():
        for net_name, a in agreement(load_policy(shipped), grid).items():
            print(f"{shipped:22s} {net_name:14s} {a['net_max']:8.5f} {a['net_p99.9']:8.5f}", flush=True)
