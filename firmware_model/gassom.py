"""The GASSOM of the event encoder in fixed point (formats in ``firmware_model/formats.py``).

The same computation as ``aec_events.event_encoder`` does with a float ``Gassom`` for each
block firing, in integers only, as a chip without a float unit would run it:

- ``energies``: P_k = ||B_k^T x||^2 for input vectors x (int16, Q14: formats.X_FRAC_BITS): int8 (or int16) bases
  with one power-of-two scale, int32 accumulators, projections shifted to Q14 before squaring,
  energies Q24 int32;
- ``reconstruction_errors``: ||x||^2 - max_k P_k, Q24 int32;
- ``forward_filter``: each block's time-aware forward filter over its firings (ordered by
  block, then time): emission by table, transition by the separable map kernel (1/rowsum
  folded in) and a stay weight by table of the time since the block's last firing, posterior
  Q15 scaled to its maximum with one integer reciprocal per firing; the winners.

``quantize_gassom`` makes the integer tables once on the host from a float ``Gassom``;
``quantize_vectors`` quantizes float input vectors (host side, for tests and replay).

Every function takes an optional ``counts`` (a ``collections.Counter``) and adds the arithmetic
it did, counted from the arrays it processed: ``mac``, ``add``, ``mul``, ``compare``,
``table_read``, ``divide``, ``shift``. The model's own overflow guards (clamps that the formats
prove unnecessary for valid inputs) are not counted as work; a clamp that changed a value is,
as ``saturated``. Nothing here wraps silently: numpy computes in int64 where an int32 bound is
not proven, and the result is clamped to int32.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import formats as F

INT32_MAX = np.iinfo(np.int32).max
INT32_MIN = np.iinfo(np.int32).min
INT16_MAX = np.iinfo(np.int16).max
INT16_MIN = np.iinfo(np.int16).min


@dataclass(frozen=True)
class QuantizedGassom:
    """One scale's GASSOM as integer tables (read-only arrays, no floats).

    bases: (dim, 2, N) int8 or int16, the basis vectors times 2^basis_shift.
    kernel: (side, side) int32 Q15, the map's 1-D Gaussian kernel with the 1/rowsum of the
        transition folded in: kernel[a, r] = G[a, r] / rowsum[r] (the rowsum of the 2-D kernel
        is the product of the 1-D ones, so the transition is kernel P kernel^T).
    emission_high, emission_low: int32 Q15, the emission exp(-gain d) of d = E_max - E (Q24)
        as a product of two tables: with i = d >> emission_shift (rounded) = h S + l, S =
        EMISSION_TABLE_SIZE, exp(-gain d) = high[h] low[l], high[h] = exp(-gain h S u), low[l]
        = exp(-gain l u), u = 2^(emission_shift - 24); high has a last entry 0 (d beyond).
    stay_table: (L + 1,) int32 Q15, (1 - a) exp(-dt / stay_decay_us) at dt = i << STAY_TICK_SHIFT ticks, L the
        first dt where it rounds to 0; the last entry 0 (dt beyond: a uniform transition).
    """
    n_subspaces: int
    side: int
    dim: int
    bits: int
    basis_shift: int
    bases: np.ndarray
    kernel: np.ndarray
    emission_shift: int
    emission_high: np.ndarray
    emission_low: np.ndarray
    stay_table: np.ndarray

    def __post_init__(self):
        for name in ("n_subspaces", "side", "dim", "bits", "basis_shift", "emission_shift"):
            if not isinstance(getattr(self, name), int):
                raise TypeError(f"{name} must be an int, got {type(getattr(self, name)).__name__}")
        for name in ("bases", "kernel", "emission_high", "emission_low", "stay_table"):
            a = getattr(self, name)
            if not (isinstance(a, np.ndarray) and a.dtype.kind == "i"):
                raise TypeError(f"{name} must be a numpy integer array")
            a.setflags(write=False)
        if self.side * self.side != self.n_subspaces:
            raise ValueError(f"side {self.side} does not make {self.n_subspaces} subspaces")
        if self.bases.shape != (self.dim, 2, self.n_subspaces):
            raise ValueError(f"bases must be ({self.dim}, 2, {self.n_subspaces}), got {self.bases.shape}")
        if self.bases.dtype.itemsize * 8 != self.bits:
            raise ValueError(f"bases of {self.bits} bits must be int{self.bits}, got {self.bases.dtype}")


# --- host side: tables and inputs ---------------------------------------------------------------
def quantize_gassom(gassom, stay_decay_us: float, bits: int = F.BASIS_BITS) -> QuantizedGassom:
    """The integer tables of a float ``aec_events.gassom.Gassom`` for a block forward filter whose
    stay weight decays with ``stay_decay_us``; bases in ``bits`` (8 or 16) bits."""
    if bits not in F.BASIS_BITS_CHOICES:
        raise ValueError(f"bits must be one of {F.BASIS_BITS_CHOICES}, got {bits}")
    if not (math.isfinite(stay_decay_us) and stay_decay_us > 0):
        raise ValueError(f"stay_decay_us must be > 0, got {stay_decay_us}")
    p = gassom.params
    bases = gassom.bases.detach().double().numpy()
    if not np.all(np.isfinite(bases)):
        raise ValueError("the GASSOM's bases are not finite")
    limit = (1 << (bits - 1)) - 1
    largest = float(np.abs(bases).max())
    if largest == 0:
        raise ValueError("the GASSOM's bases are all zero")
    shift = math.floor(math.log2(limit / largest))   # largest * 2^shift <= limit
    q_bases = np.round(bases * 2.0 ** shift).astype(np.int8 if bits == 8 else np.int16)

    kernel_1d = gassom._kernel_1d.double().numpy()
    folded = kernel_1d / kernel_1d.sum(1)[None, :]   # G[a, r] / rowsum[r] (G is symmetric)
    kernel = np.round(folded * 2.0 ** F.KERNEL_FRAC_BITS).astype(np.int32)
    if kernel.sum(1).max() >= 1.41 * 2 ** F.KERNEL_FRAC_BITS:   # the transition's int32 bound
        raise ValueError("the transition kernel's rows sum to sqrt(2) or more: its products overflow int32")

    gain = 1 / (2 * p.sigma_n ** 2) - 1 / (2 * p.sigma_w ** 2)
    if not gain > 0:
        raise ValueError(f"the emission gain must be > 0 (sigma_n < sigma_w), got {gain}")
    size = F.EMISSION_TABLE_SIZE
    # the tables span [0, D): D the smallest power of two beyond which exp(-gain d) < 2^-16,
    # in EMISSION_TABLE_SIZE^2 steps
    reach = math.ceil(math.log2((F.EMISSION_FRAC_BITS + 1) * math.log(2) / gain))
    emission_shift = F.ENERGY_FRAC_BITS + reach - 2 * int(math.log2(size))
    step = 2.0 ** (emission_shift - F.ENERGY_FRAC_BITS)
    one = 2.0 ** F.EMISSION_FRAC_BITS
    high = np.round(np.exp(-gain * np.arange(size) * size * step) * one).astype(np.int32)
    low = np.round(np.exp(-gain * np.arange(size) * step) * one).astype(np.int32)

    stay_full = (1 - p.transition_a) * 2.0 ** F.STAY_FRAC_BITS
    # the first dt (ticks) where the stay weight rounds to 0
    step_us = F.TICK_US << F.STAY_TICK_SHIFT
    length = max(0, math.ceil(stay_decay_us / step_us * math.log(2 * stay_full))) if stay_full >= 0.5 else 0
    stay = np.round(stay_full * np.exp(-np.arange(length) * step_us / stay_decay_us)).astype(np.int32)

    return QuantizedGassom(
        n_subspaces=int(p.n_subspaces), side=int(gassom.side), dim=int(p.dim), bits=int(bits),
        basis_shift=int(shift), bases=q_bases, kernel=kernel, emission_shift=int(emission_shift),
        emission_high=np.append(high, 0).astype(np.int32), emission_low=low,
        stay_table=np.append(stay, 0).astype(np.int32))


def quantize_vectors(x, counts=None) -> np.ndarray:
    """Float input vectors (F, dim) -> int16 Q``X_FRAC_BITS``, rounded; values beyond int16 are
    clipped (counted: ``clipped``)."""
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        raise ValueError("input vectors must be finite")
    q = np.round(x * 2.0 ** F.X_FRAC_BITS)
    clipped = (q > INT16_MAX) | (q < INT16_MIN)
    _add(counts, clipped=int(clipped.sum()))
    return np.clip(q, INT16_MIN, INT16_MAX).astype(np.int16)


# --- the chip side: integers only -------------------------------------------------------------
def energies(qg: QuantizedGassom, x_q: np.ndarray, counts=None) -> np.ndarray:
    """P_k = ||B_k^T x||^2 of input vectors x_q (F, dim) int16 Q14: (F, N) int32 Q24."""
    x = check_vectors(x_q, qg.dim)
    n, frames = qg.n_subspaces, len(x)
    b = qg.bases.reshape(qg.dim, 2 * n)
    c = _projections(x, b, counts)                              # Q(X_FRAC_BITS + basis_shift)
    # Q14: |c| <= ||x|| ||b_k|| ~ 2^14 for a unit x and unit basis vectors, so the clamp at
    # 2^15 - 1 acts only on inputs of norm > 2; then c0^2 + c1^2 <= 2 (2^15 - 1)^2 < 2^31.
    c = round_shift(c, F.X_FRAC_BITS + qg.basis_shift - F.PROJECTION_FRAC_BITS)
    c = clamp(c, -INT16_MAX, INT16_MAX, counts).astype(np.int32).reshape(frames, 2, n)
    square = c * c
    energy = round_shift(square[:, 0] + square[:, 1], 2 * F.PROJECTION_FRAC_BITS - F.ENERGY_FRAC_BITS)
    _add(counts, mac=frames * qg.dim * 2 * n, shift=frames * 3 * n, add=frames * 4 * n,
         mul=frames * 2 * n)
    return _int32(energy)


def reconstruction_errors(x_q: np.ndarray, energies_q: np.ndarray, counts=None) -> np.ndarray:
    """||x||^2 - max_k P_k of input vectors x_q (F, dim) int16 Q14 and their energies (F, N)
    int32 Q24: (F,) int32 Q24."""
    x = check_vectors(x_q)
    e = check_energies(energies_q, frames=len(x))
    x64 = x.astype(np.int64)
    # ||x||^2 <= 2^24 (1 + rounding) for a unit x; an input of norm >= 8 saturates
    norm2 = round_shift(np.einsum("fi,fi->f", x64, x64), 2 * F.X_FRAC_BITS - F.ENERGY_FRAC_BITS)
    norm2 = _int32(clamp(norm2, 0, INT32_MAX, counts))
    best = e.max(1) if e.shape[1] else np.zeros(len(e), np.int32)
    _add(counts, mac=x.size, compare=len(e) * max(e.shape[1] - 1, 0), add=len(e))
    return _int32(norm2.astype(np.int64) - best)    # both in [0, 2^31): the difference fits


def emissions(qg: QuantizedGassom, energies_q: np.ndarray, counts=None) -> np.ndarray:
    """exp(gain (P_k - max P)) of energies (F, N) int32 Q24, by table: (F, N) int32 Q15."""
    e = check_energies(energies_q, qg.n_subspaces)
    d = e.max(1, keepdims=True).astype(np.int64) - e          # >= 0
    index = round_shift(d, qg.emission_shift)
    size = len(qg.emission_low)                                 # a power of two
    high = np.minimum(index >> (size.bit_length() - 1), len(qg.emission_high) - 1)
    product = qg.emission_high[high].astype(np.int64) * qg.emission_low[index & (size - 1)]  # <= 2^30
    rows, n = e.shape
    _add(counts, compare=rows * (n - 1) + rows * n, add=3 * rows * n, shift=3 * rows * n, mul=rows * n,
         table_read=2 * rows * n)
    return _int32(round_shift(product, F.EMISSION_FRAC_BITS))


def stay_weights(qg: QuantizedGassom, dt_ticks: np.ndarray, counts=None) -> np.ndarray:
    """The stay weight (1 - a) exp(-dt / stay_decay_us) of times since a block's last firing
    (B,) in ticks, by table: (B,) int32 Q15; dt beyond the table weighs 0."""
    dt = np.asarray(dt_ticks)
    _assert_integer(dt)
    index = np.minimum(dt.astype(np.int64) >> F.STAY_TICK_SHIFT, len(qg.stay_table) - 1)
    _add(counts, compare=dt.size, table_read=dt.size, shift=dt.size)
    return qg.stay_table[index]


def transition(qg: QuantizedGassom, posterior_q: np.ndarray, stay_q: np.ndarray, counts=None) -> np.ndarray:
    """The time-aware transition of posteriors (B, N) int32 Q15 (each up to a factor of its
    own): (1 - stay) mean(P) + stay kernel P kernel^T, stay (B,) Q15; (B, N) int32 Q15, the
    same factor."""
    rows, side, n = len(posterior_q), qg.side, qg.n_subspaces
    p = posterior_q.reshape(rows, side, side).astype(np.int64)
    k = qg.kernel.astype(np.int64)
    # each product sums to at most max(P) x (a kernel row's sum) <= 2^15 x 1.12 x 2^15 < 2^31, and
    # the second to 2^15 1.12^2 2^15; quantize_gassom checks the row sums (< sqrt 2)
    # (float64 products of these integers are exact: each sum < side 2^30 < 2^53)
    kf = k.astype(np.float64)
    y = round_shift(clamp(np.matmul(kf, p.astype(np.float64)).astype(np.int64), INT32_MIN, INT32_MAX, counts),
                     F.KERNEL_FRAC_BITS)
    q = round_shift(clamp(np.matmul(y.astype(np.float64), kf.T).astype(np.int64), INT32_MIN, INT32_MAX, counts),
                     F.KERNEL_FRAC_BITS)
    stay = stay_q.astype(np.int64)[:, None]
    one = 1 << F.STAY_FRAC_BITS
    mean = p.reshape(rows, n).sum(1, keepdims=True) // n       # sum(P) <= N 2^15 < 2^31; mean <= 2^15
    prior = round_shift(stay * q.reshape(rows, n) + (one - stay) * mean, F.STAY_FRAC_BITS)  # Q30 sum <= 2^31
    # adds: the mean's sum (n - 1), 1 - stay, three roundings and the two terms' sum (4 n)
    _add(counts, mac=2 * rows * side ** 3, add=rows * 5 * n, shift=rows * 3 * n, mul=rows * (n + 1),
         divide=rows)
    return _int32(clamp(prior, 0, INT32_MAX, counts))


def normalize(v: np.ndarray, counts=None) -> np.ndarray:
    """Non-negative rows (B, N) (any Q, int32 range, each with a positive entry) scaled so that
    their largest entry is 1: (B, N) int32 Q15. A posterior is kept up to a factor per firing
    (the argmax and the next step do not depend on it): scaled to its maximum, a flat posterior
    over 900 subspaces keeps 15 bits per entry, where scaled to its sum it would keep 5. One
    reciprocal per row: the row is first shifted so that its maximum has NORM_BITS bits, then
    value x (2^RECIPROCAL_BITS // maximum) <= 2^RECIPROCAL_BITS."""
    v = np.asarray(v)
    _assert_integer(v)
    v = v.astype(np.int64)
    top = v.max(1)
    if np.any(top <= 0) or np.any(top > INT32_MAX) or np.any(v < 0):
        raise ValueError("normalize takes non-negative int32 rows with a positive entry")
    shift = np.zeros(len(v), np.int64)     # bit_length(top) - NORM_BITS, at least 0 (a clz)
    for bit in range(31 - F.NORM_BITS + 1):
        shift += (top >> (F.NORM_BITS + bit)) > 0
    reciprocal = (np.int64(1) << F.RECIPROCAL_BITS) // (top >> shift)
    scaled = (v >> shift[:, None]) * reciprocal[:, None]      # <= 2^RECIPROCAL_BITS
    rows, n = v.shape
    _add(counts, compare=rows * (n - 1), add=rows * n, shift=rows * (2 * n + 2), divide=rows, mul=rows * n)
    return _int32(round_shift(scaled, F.RECIPROCAL_BITS - F.POSTERIOR_FRAC_BITS))


def forward_filter(qg: QuantizedGassom, energies_q: np.ndarray, unit: np.ndarray, t_ticks: np.ndarray,
                   counts=None) -> np.ndarray:
    """Winners (F,) int64 of firings ordered by unit (block), then time, under each block's own
    forward filter: at a block's first firing its emission alone; at the next ones the
    transition with the stay weight of the ticks since its previous firing, times the emission.
    The winner is the argmax of the unnormalized posterior (its Q30 products: finer than the
    Q15 posterior, the same order)."""
    e = check_energies(energies_q, qg.n_subspaces)
    unit, t = check_firings(unit, t_ticks, len(e))
    emission = emissions(qg, e, counts)
    rank = _rank(unit)
    winners = np.empty(len(e), np.int64)
    posterior = np.empty(e.shape, np.int32)
    first = np.flatnonzero(rank == 0)
    # the argmax comes with the maximum that emissions() (energies) and normalize() (v) take
    winners[first] = e[first].argmax(1)     # the emission's argmax, from the exact energies
    posterior[first] = normalize(emission[first], counts)
    for k in range(1, int(rank.max()) + 1 if len(rank) else 0):
        i = np.flatnonzero(rank == k)
        stay = stay_weights(qg, t[i] - t[i - 1], counts)
        prior = transition(qg, posterior[i - 1], stay, counts)
        # prior <= 1.12^2 2^15 (the kernel's row sums), emission <= 2^15: the products fit int32
        v = clamp(prior.astype(np.int64) * emission[i], 0, INT32_MAX, counts)
        empty = v.max(1) == 0                  # only with transition_a = 0: restart from the emission
        v[empty] = emission[i[empty]]
        winners[i] = v.argmax(1)
        posterior[i] = normalize(v, counts)
        _add(counts, add=len(i), mul=v.size)
    return winners


# --- checks and helpers -------------------------------------------------------------------------
def check_vectors(x_q, dim: int | None = None) -> np.ndarray:
    """Input vectors (F, dim) of an integer dtype with values in int16: as int16."""
    if not isinstance(x_q, np.ndarray):
        raise ValueError(f"input vectors must be a numpy array, got {type(x_q).__name__}")
    if x_q.dtype.kind not in "iu":
        raise ValueError(f"input vectors must be int16 (Q{F.X_FRAC_BITS}), got dtype {x_q.dtype}")
    if x_q.ndim != 2 or (dim is not None and x_q.shape[1] != dim):
        raise ValueError(f"input vectors must be (F, {dim or 'dim'}), got shape {x_q.shape}")
    if x_q.size and (x_q.min() < INT16_MIN or x_q.max() > INT16_MAX):
        raise ValueError(f"input vectors must lie in int16, got values in [{x_q.min()}, {x_q.max()}]")
    return x_q.astype(np.int16, copy=False)


def check_energies(energies_q, n: int | None = None, frames: int | None = None) -> np.ndarray:
    """Energies (F, N) int32 Q24."""
    if not isinstance(energies_q, np.ndarray) or energies_q.dtype != np.int32:
        raise ValueError(f"energies must be an int32 array (Q{F.ENERGY_FRAC_BITS}), "
                         f"got {getattr(energies_q, 'dtype', type(energies_q).__name__)}")
    if energies_q.ndim != 2 or (n is not None and energies_q.shape[1] != n) \
            or (frames is not None and len(energies_q) != frames):
        raise ValueError(f"energies must be ({frames or 'F'}, {n or 'N'}), got shape {energies_q.shape}")
    return energies_q


def check_firings(unit, t_ticks, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Units and times (ticks) of F firings, integers, ordered by unit then time."""
    unit, t = np.asarray(unit), np.asarray(t_ticks)
    for name, a in (("unit", unit), ("t_ticks", t)):
        if a.dtype.kind not in "iu" or a.shape != (frames,):
            raise ValueError(f"{name} must be integers of shape ({frames},), got {a.dtype} {a.shape}")
    unit, t = unit.astype(np.int64), t.astype(np.int64)
    step = np.diff(unit)
    if np.any(step < 0):
        raise ValueError("firings must be ordered by unit")
    if np.any(np.diff(t)[step == 0] < 0):
        raise ValueError("each unit's firings must be in time order")
    return unit, t


def _projections(x: np.ndarray, b: np.ndarray, counts) -> np.ndarray:
    """x b (F, 2N) as int64 values of int32 accumulators. By Cauchy-Schwarz every partial sum
    is at most ||x|| max_k ||b_k||: below 2^31 for a unit x (Q14) and unit basis vectors, so an
    int32 accumulator never overflows; a sum past int32 (an input of larger norm) is clamped
    (counted). numpy forms the sums as float64 products of integers: each partial sum is below
    dim x 2^15 x 2^15 < 2^53, where float64 is exact, so they are the integer sums (and BLAS
    makes them ~20x faster than an integer einsum)."""
    if b.shape[0] * (INT16_MAX + 1) ** 2 >= 2 ** 53:
        raise ValueError(f"dim {b.shape[0]} is too large for exact products")
    c = np.matmul(x.astype(np.float64), b.astype(np.float64)).astype(np.int64)
    return clamp(c, INT32_MIN, INT32_MAX, counts)


def round_shift(a: np.ndarray, k: int) -> np.ndarray:
    """a 2^-k rounded half up (k > 0), or a 2^-k exactly (k <= 0); in int64."""
    a = np.asarray(a)
    _assert_integer(a)
    a = a.astype(np.int64, copy=False)
    if k > 0:
        return (a + (np.int64(1) << (k - 1))) >> k
    return a << -k


def clamp(a: np.ndarray, low: int, high: int, counts) -> np.ndarray:
    """a clamped to [low, high]; the values it changed are counted as ``saturated``."""
    _assert_integer(a)
    outside = (a < low) | (a > high)
    if outside.any():
        _add(counts, saturated=int(outside.sum()))
        return np.clip(a, low, high)
    return a


def _int32(a: np.ndarray) -> np.ndarray:
    _assert_integer(a)
    if a.size and (a.min() < INT32_MIN or a.max() > INT32_MAX):
        raise AssertionError("an int32 result out of range (a bound above is wrong)")
    return a.astype(np.int32)


def _assert_integer(*arrays) -> None:
    for a in arrays:
        if np.asarray(a).dtype.kind not in "iu":
            raise AssertionError(f"a float ({np.asarray(a).dtype}) on the integer path")


def _rank(unit: np.ndarray) -> np.ndarray:
    """Position of each entry within its run of equal ``unit`` values (sorted by unit)."""
    start = np.r_[True, unit[1:] != unit[:-1]]
    first = np.maximum.accumulate(np.where(start, np.arange(len(unit)), 0))
    return np.arange(len(unit)) - first


def _add(counts, **ops) -> None:
    if counts is not None:
        for name, value in ops.items():
            counts[name] = counts.get(name, 0) + int(value)
