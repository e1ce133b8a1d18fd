"""The blocks of the event-driven encoder in integers: torsion remap, leaky integrators, firing,
the firing's input vector (docs/firmware.md).

The same model as ``aec_events.event_encoder`` (the float reference), with every quantity in a
format of ``formats``:

- **Remap.** A sample's torsion arrives as an angle in Q24 rad; cos and sin are polynomials in
  Q20 (once per sample); addresses are rotated in Q12 px and give a window pixel and its
  sub-position (a third of a pixel) by shifts (``window_codes``, shared with the float model).
- **Firing sum.** Time runs in ticks of ``TICK_US``. Within an epoch of ``EPOCH_TICKS`` ticks a
  block's sum is kept undecayed: an event at in-epoch tick k adds ``w GROWTH[k]`` (GROWTH =
  exp(k TICK_US / decay_us), Q15), and the block fires when the sum reaches ``threshold w_fine
  GROWTH[k]``, which is the decayed sum reaching the threshold. At each epoch's end every
  block's sum is decayed once by ``EPOCH_DECAY`` (Q16) into the next epoch's units. Per event
  and block: a table read, a multiply, an add and a compare; per block and epoch: a multiply.
- **Firing vector.** A block keeps the events since its last firing (on a chip: indices into
  the post buffer). At a firing each adds ``w AGE_DECAY[age]`` (Q15, its age in ticks) to its
  sub-position bin; bins are shifted by ``BIN_SHIFT`` and deposited to pixels by the Q8
  deposit matrices (the float model's smooth Gaussian); the pre halves are the same with each
  event's age at the saccade's onset.
- **Input vector.** Each part [L_pre; L_post; R_pre; R_post] made zero mean (as 100 v - sum v,
  no division), divided by the integer square root of its squared norm times the number of
  parts that are not flat (one reciprocal per part), Q14: unit norm, as the float model's.

The full reset (``reset_factor = 0``) is what the model implements.

numpy computes some integer sums and products (``bincount``, ``exact_matmul``) in float64
arithmetic on integers; every partial sum stays below 2^53, where float64 is exact, so the
results are the integers a chip's adders and multipliers give (checked at every call).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from aec_events.event_encoder import (BINS, BLOCKS, CODE_SHIFT, EYE_OFFSET, PART, PATCHES_PER_SCALE,
                                      PHASES, SUB_POSITIONS, EventEncoderParams, deposit_matrix,
                                      block_entries, crossings, distinct_pixels, firing_segments,
                                      window_codes)
from aec_events.geometry import PRINCIPAL_POINT
from aec_events.input_vectors import INPUT_DIM, PATCH_PX, WINDOW_PX

from . import formats as F
from .gassom import clamp, round_shift

EXACT_LIMIT = 1 << 53       # below it float64 holds every integer
INT32_MAX = np.iinfo(np.int32).max
HALF_WINDOW_Q = (WINDOW_PX - 1) << (F.ADDRESS_FRAC_BITS - 1)   # (110 - 1) / 2 px
PRINCIPAL_POINT_Q = tuple(int(round(p * (1 << F.ADDRESS_FRAC_BITS))) for p in PRINCIPAL_POINT)
EPOCH_SHIFT = int(np.log2(F.EPOCH_TICKS))
POWERS_OF_TWO = 1 << np.arange(63, dtype=np.int64)
CENTRED_BITS = 24      # |100 (v - mean)| < 2^24: 4 x 100 squares of it stay below 2^62


class FirmwareError(ValueError):
    """A configuration or input the firmware model cannot run, named."""


@dataclass(frozen=True)
class BlockTables:
    """The integer tables of the blocks, made once on the host from the encoder's parameters."""
    growth: np.ndarray        # (EPOCH_TICKS,) int32 Q15: exp(k TICK_US / decay_us)
    epoch_decay: int          # Q16: exp(-EPOCH_TICKS TICK_US / decay_us)
    age_high: np.ndarray      # int32 Q15: exp(-(k << AGE_LOW_BITS) TICK_US / decay_us)
    age_low: np.ndarray       # (2^AGE_LOW_BITS,) int32 Q15: exp(-k TICK_US / decay_us)
    deposit: tuple            # per scale (10, 10 S) int16 Q8
    threshold: int            # the firing sum, in units of the event weight (EVENT_WEIGHT)
    min_firings: int = 0      # firings per sample under which a fixation is too quiet to score

    @classmethod
    def of(cls, params: EventEncoderParams) -> "BlockTables":
        if params.reset_factor != 0:
            raise FirmwareError(f"the firmware model implements the full reset (reset_factor 0), "
                                f"got reset_factor {params.reset_factor}")
        if params.firing != "own":
            raise FirmwareError(f"the firmware model implements each sample's own firings, got firing {params.firing!r}")
        if params.deposit != "smooth":
            raise FirmwareError(f"the firmware model implements the smooth deposit, got {params.deposit!r}")
        tau_ticks = params.decay_us / F.TICK_US
        if tau_ticks < 4:
            raise FirmwareError(f"decay_us {params.decay_us:g} is under 4 ticks of {F.TICK_US} us")
        one = 1 << F.DECAY_FRAC_BITS
        k = np.arange(F.EPOCH_TICKS)
        growth = np.rint(one * np.exp(k / tau_ticks)).astype(np.int64)
        ages = int(np.ceil(F.AGE_DECAYS * tau_ticks / (1 << F.AGE_LOW_BITS)))
        age_high = np.rint(one * np.exp(-(np.arange(ages) << F.AGE_LOW_BITS) / tau_ticks))
        age_low = np.rint(one * np.exp(-np.arange(1 << F.AGE_LOW_BITS) / tau_ticks))
        threshold = int(round(params.threshold * F.EVENT_WEIGHT[1]))
        # the firing sum's bound (formats: int32 on a chip)
        bound = (threshold + F.EVENT_WEIGHT[1]) * int(growth.max())
        if bound > INT32_MAX:
            raise FirmwareError(f"threshold {params.threshold:g} is too large for an int32 firing "
                                f"sum at decay_us {params.decay_us:g} (bound {bound} > 2^31)")
        deposit = tuple(np.rint(deposit_matrix(s, "smooth") * (1 << F.DEPOSIT_FRAC_BITS)).astype(np.int16)
                        for s in range(2))
        return cls(growth.astype(np.int32), int(round((1 << F.EPOCH_DECAY_FRAC_BITS)
                                                       * np.exp(-F.EPOCH_TICKS / tau_ticks))),
                   age_high.astype(np.int32), age_low.astype(np.int32), deposit, threshold,
                   params.min_firings)


# --- exact integer arithmetic ---------------------------------------------------------------
def exact_bincount(keys: np.ndarray, weights: np.ndarray, length: int) -> np.ndarray:
    """int64 sums of integer ``weights`` per key (np.bincount, exact: checked below 2^53)."""
    if len(weights) and int(np.abs(weights).max()) * len(weights) >= EXACT_LIMIT:
        raise FirmwareError("an integer sum could exceed 2^53")
    return np.bincount(keys, weights=weights, minlength=length).astype(np.int64)


def exact_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """int64 a @ b of integer arrays (float64 products, exact: checked below 2^53)."""
    bound = int(np.abs(a).max(initial=0)) * int(np.abs(b).max(initial=0)) * a.shape[-1]
    if bound >= EXACT_LIMIT:
        raise FirmwareError("an integer product could exceed 2^53")
    return np.matmul(a.astype(np.float64), b.astype(np.float64)).astype(np.int64)


def isqrt(n: np.ndarray) -> np.ndarray:
    """floor(sqrt(n)) of int64 n >= 0, bit by bit (a chip's integer square root)."""
    n = np.asarray(n, np.int64)
    if n.size and (n.min() < 0 or n.max() >= 1 << 62):
        raise FirmwareError("isqrt needs 0 <= n < 2^62")
    r = np.zeros_like(n)
    for bit in range(31, -1, -1):
        candidate = r | (1 << bit)
        r = np.where(candidate * candidate <= n, candidate, r)
    return r


# --- the torsion remap ----------------------------------------------------------------------
def torsion_q(torsion_deg) -> np.ndarray:
    """The interface's angle format: degrees (host, float) to int64 Q24 rad."""
    deg = np.asarray(torsion_deg, np.float64)
    if not np.all(np.isfinite(deg)):
        raise FirmwareError("a torsion angle is not finite")
    if np.any(np.abs(deg) > F.MAX_TORSION_DEG):
        raise FirmwareError(f"a torsion angle is beyond +-{F.MAX_TORSION_DEG:g} deg: {np.abs(deg).max():.3g}")
    return np.rint(np.radians(deg) * (1 << F.ANGLE_FRAC_BITS)).astype(np.int64)


def cos_sin_q(angle_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin in Q(TRIG_FRAC_BITS) of angles in Q24 rad (|angle| <= 45 deg), by their
    Taylor series to the 12th order in Q30 (truncation error < 2^-30)."""
    q = 30
    a = np.asarray(angle_q, np.int64) << (q - F.ANGLE_FRAC_BITS)    # Q30

    def mul(x, y):                       # Q30 x Q30 -> Q30: |x|, |y| < 2^30, the product < 2^60
        return (x * y) >> q
    a2 = mul(a, a)
    cos, sin, term_c, term_s = np.full_like(a, 1 << q), a.copy(), np.full_like(a, 1 << q), a.copy()
    for k in range(1, 7):  # term_c: a^2k / (2k)!, term_s: a^(2k+1) / (2k+1)!
        term_c = -mul(term_c, a2) // ((2 * k - 1) * (2 * k))
        term_s = -mul(term_s, a2) // ((2 * k) * (2 * k + 1))
        cos, sin = cos + term_c, sin + term_s
    return round_shift(cos, q - F.TRIG_FRAC_BITS), round_shift(sin, q - F.TRIG_FRAC_BITS)


def remap_q(x_q, y_q, cos_q, sin_q):
    """The torsion remap (``event_windows.remap_torsion``) in Q(ADDRESS_FRAC_BITS) px about the
    principal point, cos and sin in Q(TRIG_FRAC_BITS); broadcasts like it."""
    px, py = PRINCIPAL_POINT_Q
    u, v = np.asarray(x_q, np.int64) - px, np.asarray(y_q, np.int64) - py
    return (px + round_shift(cos_q * u + sin_q * v, F.TRIG_FRAC_BITS),
            py + round_shift(-sin_q * u + cos_q * v, F.TRIG_FRAC_BITS))


def block_codes_q(x, y, angle_q, centre_q, counts: Counter) -> np.ndarray:
    """(n, P, 8) codes (``event_encoder.block_codes``) of sensor pixels (P,) under n torsions
    (Q24 rad), for a window centred at ``centre_q`` (Q12 px) before torsion."""
    cos, sin = cos_sin_q(np.asarray(angle_q, np.int64).reshape(-1, 1))
    shift = F.ADDRESS_FRAC_BITS
    xr, yr = remap_q(np.asarray(x, np.int64) << shift, np.asarray(y, np.int64) << shift, cos, sin)
    cx, cy = remap_q(int(centre_q[0]), int(centre_q[1]), cos, sin)
    axes = []
    for address, centre in ((xr, cx), (yr, cy)):
        exact = address - (centre - HALF_WINDOW_Q)
        pixel = round_shift(exact, shift)
        phase = ((exact - (pixel << shift) + (1 << (shift - 1))) * PHASES) >> shift
        axes.append((pixel.astype(np.int32), phase.astype(np.int32)))
    counts["mul"] += 4 * xr.size
    counts["add"] += 6 * xr.size
    counts["shift"] += 6 * xr.size
    (col, col_phase), (row, row_phase) = axes
    return window_codes(col, col_phase, row, row_phase)


def centre_q(centre_px) -> tuple[int, int]:
    """The interface's window centre format: px (host) to Q(ADDRESS_FRAC_BITS)."""
    return tuple(int(round(c * (1 << F.ADDRESS_FRAC_BITS))) for c in centre_px)


# --- firing ---------------------------------------------------------------------------------
def fire(tables: BlockTables, unit: np.ndarray, tick: np.ndarray, weight: np.ndarray,
         counts: Counter) -> np.ndarray:
    """Positions (into entries sorted by unit, each unit's in time order) of every firing, in
    that order. ``tick``: each entry's absolute tick; ``weight``: its event weight in the block."""
    epoch = tick >> EPOCH_SHIFT
    in_epoch = tick & (F.EPOCH_TICKS - 1)
    # (epoch, unit) order: each epoch's entries in one slice, each unit's in time order
    order = np.lexsort((np.arange(len(unit)), unit, epoch))
    growth = tables.growth[in_epoch].astype(np.int64)
    omega = weight * growth                       # the undecayed contributions
    bar = tables.threshold * growth               # the threshold, undecayed
    carry = np.zeros(BLOCKS, np.int64)
    fired = []
    epochs = epoch[order]
    bounds = np.flatnonzero(np.r_[True, epochs[1:] != epochs[:-1], True])
    previous = None
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        e = int(epochs[lo])
        if previous is not None:                  # each epoch's end: every block decays once
            for _ in range(e - previous):
                carry = round_shift(carry * tables.epoch_decay, F.EPOCH_DECAY_FRAC_BITS)
            counts["mul"] += BLOCKS * (e - previous)
        previous = e
        idx = order[lo:hi]
        fired_here, carry = _fire_epoch(unit[idx], omega[idx], bar[idx], carry)
        fired.append(idx[fired_here])
    n = len(unit)
    counts["table_read"] += 2 * n                 # GROWTH and its threshold
    counts["mul"] += n
    counts["add"] += n
    counts["compare"] += n
    return np.sort(np.concatenate(fired)) if fired else np.zeros(0, np.int64)


def _fire_epoch(unit, omega, bar, carry):
    """One epoch's firings (positions in its entries, sorted by unit) and the sums it leaves."""
    total = np.cumsum(omega)
    start = np.flatnonzero(np.r_[True, unit[1:] != unit[:-1]])
    offset = np.zeros(BLOCKS, np.int64)           # per block: its sum is total - offset
    offset[unit[start]] = total[start] - omega[start] - carry[unit[start]]
    fired = crossings(unit, total, total - bar, offset)   # the full reset: the sum is 0 after a firing
    end = np.r_[start[1:], len(unit)] - 1
    carry = carry.copy()
    carry[unit[end]] = total[end] - offset[unit[end]]
    return (np.sort(np.concatenate(fired)) if fired else np.zeros(0, np.int64)), carry


# --- the firing's vector --------------------------------------------------------------------
def age_weights(tables: BlockTables, age_ticks: np.ndarray, counts: Counter) -> np.ndarray:
    """Q15 decay weights (int64) of ages in ticks, AGE_HIGH[k >> b] AGE_LOW[k & (2^b - 1)];
    ages past the table weigh 0 (counted: aged_out)."""
    if np.any(age_ticks < 0):
        raise FirmwareError("an event is younger than the firing it enters")
    high = age_ticks >> F.AGE_LOW_BITS
    old = high >= len(tables.age_high)
    counts["aged_out"] += int(old.sum())
    counts["table_read"] += 2 * len(age_ticks)
    counts["mul"] += len(age_ticks)
    counts["shift"] += 2 * len(age_ticks)
    weight = round_shift(tables.age_high[np.minimum(high, len(tables.age_high) - 1)].astype(np.int64)
                         * tables.age_low[age_ticks & ((1 << F.AGE_LOW_BITS) - 1)], F.DECAY_FRAC_BITS)
    return np.where(old, 0, weight)


def pixel_values(tables: BlockTables, bins: np.ndarray, scale: int, counts: Counter) -> np.ndarray:
    """(F, 200) int32 pixel values [left; right] of blocks' bins (F, BINS[scale]) int64: the
    bins shifted by BIN_SHIFT, then the Q8 deposit on each axis."""
    a = tables.deposit[scale].astype(np.int64)
    side = PATCH_PX * SUB_POSITIONS[scale]
    grid = clamp(round_shift(bins, F.BIN_SHIFT), -INT32_MAX, INT32_MAX, counts).reshape(-1, side, side)
    # each product accumulates in int32 (saturation counted)
    rows = round_shift(clamp(exact_matmul(a, grid), -INT32_MAX, INT32_MAX, counts), F.DEPOSIT_FRAC_BITS)  # (., 10, side)
    pixels = round_shift(clamp(exact_matmul(rows, a.T), -INT32_MAX, INT32_MAX, counts), F.DEPOSIT_FRAC_BITS)
    counts["mac"] += grid.shape[0] * (PATCH_PX * side * side + PATCH_PX * PATCH_PX * side)
    counts["shift"] += grid.size + grid.shape[0] * PATCH_PX * (side + PATCH_PX)
    return clamp(pixels, -INT32_MAX, INT32_MAX, counts).reshape(len(bins), 2 * PART).astype(np.int32)


def post_vectors(tables, unit, tick, inp, weight, fired, counts: Counter) -> np.ndarray:
    """(F, 200) post halves of the firings: each firing's events since its block's previous
    firing, decayed by their age at the firing."""
    seg, ok, scales = firing_segments(unit, fired)
    post = np.zeros((len(fired), 2 * PART), np.int32)
    for scale, entries, firings in scales:
        count = len(fired[firings])
        if not count:
            continue
        keep = ok[entries]
        local = seg[entries][keep] - firings.start
        age = tick[fired[firings]][local] - tick[entries][keep]
        value = weight[entries][keep] * age_weights(tables, age, counts)
        bins = exact_bincount(local * BINS[scale] + inp[entries][keep], value, count * BINS[scale])
        counts["mul"] += len(value)
        counts["add"] += len(value)
        post[firings] = pixel_values(tables, bins.reshape(count, BINS[scale]), scale, counts)
    return post


def input_vectors_q(pre: np.ndarray, post: np.ndarray, counts: Counter) -> np.ndarray:
    """(F, 400) int16 Q14 input vectors [L_pre; L_post; R_pre; R_post] of firings' pre and post
    halves (F, 200) int32: each part zero mean, the whole unit norm with each part that is not
    flat carrying an equal share (the float model's standardization)."""
    parts = np.stack([pre[:, :PART], post[:, :PART], pre[:, PART:], post[:, PART:]], 1).astype(np.int64)
    centred = PART * parts - parts.sum(-1, keepdims=True)          # 100 (v - mean), exact
    # a part's scale does not matter (it is normalized): shift each below 2^CENTRED_BITS so
    # that its squared norm stays in int64 (a chip's count-leading-zeros and a shift)
    bits = np.searchsorted(POWERS_OF_TWO, np.abs(centred).max(-1, keepdims=True), side="right")
    centred = centred >> np.maximum(bits - CENTRED_BITS, 0)
    norm2 = (centred * centred).sum(-1)                              # (F, 4)
    live = (norm2 > 0).sum(-1, keepdims=True)
    root = isqrt(norm2 * live)                                       # ||c|| sqrt(parts alive)
    reciprocal = np.where(root > 0, (1 << 40) // np.maximum(root, 1), 0)
    x = round_shift(centred * reciprocal[..., None], 40 - F.X_FRAC_BITS)
    n = len(parts)
    counts["mac"] += 2 * n * INPUT_DIM
    counts["add"] += n * INPUT_DIM
    counts["divide"] += 4 * n
    counts["compare"] += 4 * n * 32                                  # the square roots
    counts["shift"] += n * INPUT_DIM
    return np.clip(x, -(1 << F.X_FRAC_BITS), 1 << F.X_FRAC_BITS).reshape(n, INPUT_DIM).astype(np.int16)


# --- one fixation ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FirmwareFirings:
    """The firings of one fixation, ordered by unit (sample, scale, block) then time: ``unit``,
    ``tick`` (absolute ticks), ``post`` (F, 200) int32 pixel values [L_post; R_post]."""
    unit: np.ndarray
    tick: np.ndarray
    post: np.ndarray


def post_firings_q(tables: BlockTables, post_left, post_right, angles_q, counts: Counter,
                   firing_counts: Counter | None = None) -> FirmwareFirings:
    """Stream the post-saccadic events of both eyes, in time order, through every sample's
    blocks (``angles_q``: per eye the n samples' torsions, Q24 rad); the firings. The work
    of the stream is counted in ``counts``, that of the firings' vectors in ``firing_counts``
    (default: ``counts`` too)."""
    firing_counts = counts if firing_counts is None else firing_counts
    empty = FirmwareFirings(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2 * PART), np.int32))
    if not len(post_left) + len(post_right):
        return empty
    events, samples = block_entries(post_left, post_right, lambda e, x, y: block_codes_q(
        x, y, angles_q[e], PRINCIPAL_POINT_Q, counts))
    tick = events["t"].astype(np.int64) >> F.TICK_SHIFT
    out = []
    for s, (unit, inp, event_of) in enumerate(samples):
        inp = inp.astype(np.int64)
        weight = np.asarray(F.EVENT_WEIGHT, np.int64)[(unit >= PATCHES_PER_SCALE).astype(np.int64)]
        fired = fire(tables, unit, tick[event_of], weight, counts)
        if len(fired):
            post = post_vectors(tables, unit, tick[event_of], inp, weight, fired, firing_counts)
            out.append((s * BLOCKS + unit[fired], tick[event_of[fired]], post))
    if not out:
        return empty
    return FirmwareFirings(*(np.concatenate(a) for a in zip(*out)))


def pre_halves_q(tables: BlockTables, pre_left, pre_right, targets_q, angles_q, n: int,
                 counts: Counter) -> np.ndarray:
    """(n * 200, 200) int32 pre halves [L_pre; R_pre] of every sample's blocks, frozen at the
    end of the pre buffers (the saccade's onset): each event decayed by its age then."""
    ends = [int(e["t"].max()) for e in (pre_left, pre_right) if len(e)]
    end_tick = max(ends) >> F.TICK_SHIFT if ends else 0
    slots = []
    for eye, (events, target, angles) in enumerate(zip((pre_left, pre_right), targets_q, angles_q)):
        if len(events):
            x, y, index = distinct_pixels(events)
            age = end_tick - (events["t"].astype(np.int64) >> F.TICK_SHIFT)
            value = exact_bincount(index, age_weights(tables, age, counts), len(x))
            codes = block_codes_q(x, y, angles, target, counts)
            slots.append((np.where(codes >= 0, codes + eye * EYE_OFFSET, -1), value))
    out = np.zeros((n, BLOCKS, 2 * PART), np.int32)
    for s in range(n):
        for scale in range(2):
            mine = slice(4 * scale, 4 * scale + 4)
            bins = np.zeros(PATCHES_PER_SCALE * BINS[scale], np.int64)
            for codes, value in slots:
                c = codes[s][:, mine]
                ok = c >= 0
                block = (c[ok] >> CODE_SHIFT) - scale * PATCHES_PER_SCALE
                weight = np.broadcast_to(value[:, None], ok.shape)[ok] * F.EVENT_WEIGHT[scale]
                bins += exact_bincount(block * BINS[scale] + (c[ok] & 0xFFFF), weight, len(bins))
                counts["add"] += len(weight)
            out[s, scale * PATCHES_PER_SCALE:(scale + 1) * PATCHES_PER_SCALE] = pixel_values(
                tables, bins.reshape(PATCHES_PER_SCALE, BINS[scale]), scale, counts)
    return out.reshape(n * BLOCKS, 2 * PART)
