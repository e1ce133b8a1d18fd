"""The fixed-point GASSOM (firmware_model/gassom.py) against the float event encoder on real
emulator firings: winner agreement and reconstruction errors for int8 and int16 bases, at the
real size (900, random) and a small trained one; exactness of the filter, determinism, a golden
case in Python ints, operation counts, bad input, saturation."""

import collections
import dataclasses

import numpy as np
import pytest
import torch

from aec_events import event_encoder as ee
from aec_events.build import build_address_filter, build_eyes, build_source
from aec_events.config import TrainConfig
from aec_events.gassom import Gassom, GassomParams
from aec_events.messages import TorsionCommand
from firmware_model import formats as F
from firmware_model import gassom as fg

CONFIG = TrainConfig(iterations=100, n_subspaces=16, threads=1, seed=3, prefetch_fixations=0, encoder="event")
SAMPLES = [(0.0, 0.0), (2.0, -1.0), (-3.0, 2.0), (1.0, 1.0), (0.0, -2.0)]
PARAMS = ee.EventEncoderParams()
SCALES = ("coarse", "fine")


def commands():
    return [TorsionCommand(0, i, cs, cg, cs, cg, 0) for i, (cs, cg) in enumerate(SAMPLES)]


def fixation_firings(fixation, params=PARAMS):
    """(x (F, 400) float32, Firings) of a fixation's post-saccadic firings under SAMPLES, as
    EventEncoder.score computes them."""
    cmds = commands()
    (pre_l, pre_r), post = ee.command_torsions(cmds)
    dropped = {"outside_sensor": 0, "time_backwards": 0}
    streams = [ee.valid_events(e, dropped) for e in
               (fixation.pre_left, fixation.pre_right, fixation.post_left, fixation.post_right)]
    firings = ee.post_firings(params, streams[2], streams[3], post)
    pre = ee.pre_integrators(params, streams[0], streams[1],
                             (fixation.target_left_px, fixation.target_right_px), (pre_l, pre_r), len(cmds))
    return ee.firing_vectors(pre, firings), firings


@pytest.fixture(scope="module")
def fixations():
    _, eyes = build_eyes(CONFIG)
    source = build_source(CONFIG, eyes, build_address_filter(CONFIG), worker="thread")
    return [source.next().events for _ in range(3)]


@pytest.fixture(scope="module")
def real(fixations):
    return [fixation_firings(f) for f in fixations]


@pytest.fixture(scope="module")
def gassoms(fixations):
    """The GASSOMs of both scales: 900 random (the real size), and 100 trained on two
    fixations' firings by the event encoder (a few hundred firings per update's batch)."""
    trained = ee.EventEncoder(100, {"tau": 20.0}, 0, dataclasses.replace(PARAMS, batch_firings=100))
    for f in fixations[:2]:
        trained.score(f, commands(), 0)
    assert trained.state.updates >= 20
    return {"N900 random": {s: Gassom(GassomParams(n_subspaces=900), seed=i) for i, s in enumerate(SCALES)},
            "N100 trained": trained.gassoms}


def compare(gassoms, real, bits, counts=None):
    """Float (the event encoder's computation) and fixed point on the same firings, both
    scales: dict of winner agreement, Pearson r and max |difference| of the reconstruction
    errors, Pearson r of the samples' rewards, firings."""
    agree, firings, ef, eq, rf, rq = 0, 0, [], [], [], []
    for x, fired in real:
        scale = (fired.unit % ee.BLOCKS) // ee.PATCHES_PER_SCALE
        err_f, err_q = np.zeros(len(x)), np.zeros(len(x))
        for i, name in enumerate(SCALES):
            mine = np.flatnonzero(scale == i)
            g, xs = gassoms[name], torch.from_numpy(x[mine])
            energies = g.energies(xs)
            err_f[mine] = ((xs * xs).sum(-1) - energies.max(-1).values).double().numpy()
            winners = ee.forward_filter(g, PARAMS, energies, fired.unit[mine], fired.t_us[mine]).numpy()
            qg = fg.quantize_gassom(g, PARAMS.stay_decay_us, bits)
            x_q = fg.quantize_vectors(x[mine], counts)
            e_q = fg.energies(qg, x_q, counts)
            err_q[mine] = fg.reconstruction_errors(x_q, e_q, counts) / 2.0 ** F.ENERGY_FRAC_BITS
            w_q = fg.forward_filter(qg, e_q, fired.unit[mine], fired.t_us[mine] >> F.TICK_SHIFT, counts)
            agree += int((w_q == winners).sum())
            firings += len(mine)
        ef.append(err_f)
        eq.append(err_q)
        sample = fired.unit // ee.BLOCKS
        rf.append(ee.sample_rewards(err_f, sample, scale, len(SAMPLES))[0])
        rq.append(ee.sample_rewards(err_q, sample, scale, len(SAMPLES))[0])
    ef, eq, rf, rq = map(np.concatenate, (ef, eq, rf, rq))
    return {"agreement": agree / firings, "error_r": np.corrcoef(ef, eq)[0, 1],
            "error_max_diff": float(np.abs(ef - eq).max()), "reward_r": np.corrcoef(rf, rq)[0, 1],
            "firings": firings}


# Measured on these 3 fixations x 5 samples (7568 firings; 6 x 3 other ones gave the same to
# +-0.3%): winner agreement, Pearson r and max |difference| of the reconstruction errors,
# Pearson r of the 15 samples' rewards
#   N900 random  int8   0.9726   0.99908    1.07e-3   0.99707
#                int16  0.9975   0.99970    6.5e-4    0.99915
#   N100 trained int8   0.9882   0.999986   2.04e-3   0.999994
#                int16  0.9988   0.9999986  5.8e-4    0.999998
# the bounds: about half the way to the next lower level, differences x 1.5.
EXPECTED = {("N900 random", 8): (0.965, 0.998, 1.6e-3, 0.99), ("N900 random", 16): (0.99, 0.9995, 1e-3, 0.998),
            ("N100 trained", 8): (0.98, 0.99995, 3e-3, 0.9999), ("N100 trained", 16): (0.995, 0.99999, 1e-3, 0.9999)}


@pytest.mark.parametrize("case, bits", list(EXPECTED))
def test_agreement_with_the_float_encoder_on_real_firings(gassoms, real, case, bits):
    counts = collections.Counter()
    m = compare(gassoms[case], real, bits, counts)
    agreement, error_r, max_diff, reward_r = EXPECTED[case, bits]
    print(case, bits, m)
    assert m["firings"] >= 2000
    assert m["agreement"] >= agreement
    assert m["error_r"] >= error_r and m["error_max_diff"] <= max_diff
    assert m["reward_r"] >= reward_r
    assert counts["saturated"] == 0 and counts["clipped"] == 0    # real inputs never saturate


def test_the_default_format_reaches_the_target_and_int8_does_not_at_900(gassoms, real):
    """The default (int16) meets 98% winner agreement and 0.99 reward correlation on both
    GASSOMs; int8 misses 98% on the real size (basis rounding against near-ties)."""
    assert F.BASIS_BITS == 16
    for case in gassoms:
        m = compare(gassoms[case], real, F.BASIS_BITS)
        assert m["agreement"] >= 0.98 and m["reward_r"] >= 0.99, (case, m)
    assert compare(gassoms["N900 random"], real, 8)["agreement"] < 0.98


def test_the_filter_alone_is_near_exact_and_int8_loses_on_near_ties(gassoms, real):
    """Given the float energies (rounded to Q24), the fixed-point filter picks the float
    winner on >= 99.7% of firings (measured 99.9%): what int8 loses is in the energies, where
    its rounding error (~1e-4) exceeds the gap between the two best subspaces."""
    g = gassoms["N900 random"]
    agree = firings = 0
    gaps, flipped = [], []
    for x, fired in real:
        scale = (fired.unit % ee.BLOCKS) // ee.PATCHES_PER_SCALE
        for i, name in enumerate(SCALES):
            mine = np.flatnonzero(scale == i)
            energies = g[name].energies(torch.from_numpy(x[mine]))
            winners = ee.forward_filter(g[name], PARAMS, energies, fired.unit[mine], fired.t_us[mine]).numpy()
            qg = fg.quantize_gassom(g[name], PARAMS.stay_decay_us)
            e_q = np.round(energies.double().numpy() * 2.0 ** F.ENERGY_FRAC_BITS).astype(np.int32)
            agree += int((fg.forward_filter(qg, e_q, fired.unit[mine], fired.t_us[mine] >> F.TICK_SHIFT)
                          == winners).sum())
            firings += len(mine)
            top = np.sort(energies.double().numpy(), 1)[:, -2:]
            gaps.append(top[:, 1] - top[:, 0])
            e8 = fg.energies(fg.quantize_gassom(g[name], PARAMS.stay_decay_us, 8), fg.quantize_vectors(x[mine]))
            flipped.append(e8.argmax(1) != energies.numpy().argmax(1))
    assert agree / firings >= 0.997
    gaps, flipped = np.concatenate(gaps), np.concatenate(flipped)
    assert 0.01 < flipped.mean() < 0.05                     # measured 0.026
    assert np.median(gaps[flipped]) < 0.1 * np.median(gaps)  # the flips are near-ties


def test_same_inputs_same_integers(gassoms, real):
    g = gassoms["N100 trained"]["fine"]
    x, fired = real[0]
    mine = np.flatnonzero((fired.unit % ee.BLOCKS) >= ee.PATCHES_PER_SCALE)

    def run():
        counts = collections.Counter()
        qg = fg.quantize_gassom(g, PARAMS.stay_decay_us)
        x_q = fg.quantize_vectors(x[mine], counts)
        e_q = fg.energies(qg, x_q, counts)
        return (x_q, e_q, fg.reconstruction_errors(x_q, e_q, counts),
                fg.forward_filter(qg, e_q, fired.unit[mine], fired.t_us[mine] >> F.TICK_SHIFT, counts), counts)
    first, second = run(), run()
    for a, b in zip(first[:-1], second[:-1]):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert first[-1] == second[-1]
    assert first[1].dtype == np.int32 and first[2].dtype == np.int32 and first[3].dtype == np.int64


def test_the_tables_hold_integers_only_and_reach_zero(gassoms):
    g = gassoms["N900 random"]["coarse"]
    for bits, dtype in ((8, np.int8), (16, np.int16)):
        qg = fg.quantize_gassom(g, PARAMS.stay_decay_us, bits)
        for field in dataclasses.fields(qg):
            value = getattr(qg, field.name)
            assert isinstance(value, int) or (isinstance(value, np.ndarray) and value.dtype.kind == "i"), field.name
        assert qg.bases.dtype == dtype
        largest = np.abs(g.bases.double().numpy()).max()
        limit = 2 ** (bits - 1) - 1
        assert largest * 2 ** qg.basis_shift <= limit < largest * 2 ** (qg.basis_shift + 1)
        with pytest.raises(ValueError):
            qg.bases[0, 0, 0] = 1                            # read-only
    one = 1 << 15
    assert qg.emission_high[0] == qg.emission_low[0] == one and qg.emission_high[-1] == 0
    assert qg.emission_high[-2] <= 1                        # the table reaches ~0 before its end
    assert qg.stay_table[0] == round(0.6 * one) and qg.stay_table[-1] == 0 and qg.stay_table[-2] > 0
    # the stay weight falls to half in stay_decay_us ln 2
    step_us = F.TICK_US << F.STAY_TICK_SHIFT
    half = int(round(PARAMS.stay_decay_us * np.log(2) / step_us))
    assert qg.stay_table[half] == round(0.6 * one * np.exp(-half * step_us / PARAMS.stay_decay_us))
    assert abs(qg.stay_table[half] - 0.3 * one) < 0.3 * one * step_us / PARAMS.stay_decay_us
    assert np.array_equal(fg.stay_weights(qg, np.array([0, len(qg.stay_table) << F.STAY_TICK_SHIFT])), [qg.stay_table[0], 0])
    # the kernel's columns sum to 1 (the 1/rowsum folded in)
    assert np.all(np.abs(qg.kernel.sum(0) - one) <= qg.side)


def test_operation_counts_follow_the_arrays(gassoms, real):
    g = gassoms["N900 random"]["fine"]
    qg = fg.quantize_gassom(g, PARAMS.stay_decay_us)
    x, fired = real[0]
    mine = np.flatnonzero((fired.unit % ee.BLOCKS) >= ee.PATCHES_PER_SCALE)
    unit, t = fired.unit[mine], fired.t_us[mine] >> F.TICK_SHIFT
    x_q = fg.quantize_vectors(x[mine])
    counts = collections.Counter()
    e_q = fg.energies(qg, x_q, counts)
    n, frames = qg.n_subspaces, len(mine)
    assert counts["mac"] == frames * 400 * 2 * n and counts["mul"] == frames * 2 * n
    fg.reconstruction_errors(x_q, e_q, counts)
    assert counts["mac"] == frames * 400 * 2 * n + frames * 400
    later = int(np.sum(np.r_[False, unit[1:] == unit[:-1]]))
    assert later > 0
    counts = collections.Counter()
    fg.forward_filter(qg, e_q, unit, t, counts)
    assert counts["mac"] == later * 2 * qg.side ** 3
    assert counts["divide"] == frames + later               # a reciprocal per firing, a mean per transition
    assert counts["table_read"] == frames * 2 * n + later   # two emission tables, the stay weight
    assert {"add", "shift", "compare", "mul"} <= set(counts)


# --- a golden case in Python ints --------------------------------------------------------------
def _rs(a: int, k: int) -> int:
    return (a + (1 << (k - 1))) >> k if k > 0 else a << -k


def py_energies(qg, x):
    b = qg.bases.tolist()
    out = []
    for row in x:
        es = []
        for k in range(qg.n_subspaces):
            c = [_rs(sum(int(row[i]) * b[i][j][k] for i in range(qg.dim)), F.X_FRAC_BITS + qg.basis_shift - F.PROJECTION_FRAC_BITS)
                 for j in (0, 1)]
            c = [max(-32767, min(32767, v)) for v in c]
            es.append(_rs(c[0] * c[0] + c[1] * c[1], 2 * F.PROJECTION_FRAC_BITS - F.ENERGY_FRAC_BITS))
        out.append(es)
    return out


def py_emission(qg, es):
    size = len(qg.emission_low)
    out = []
    for e in es:
        index = _rs(max(es) - e, qg.emission_shift)
        high = min(index // size, len(qg.emission_high) - 1)
        out.append(_rs(int(qg.emission_high[high]) * int(qg.emission_low[index % size]), 15))
    return out


def py_normalize(v):
    top = max(v)
    shift = max(0, top.bit_length() - 15)
    r = (1 << 30) // (top >> shift)
    return [_rs((a >> shift) * r, 15) for a in v]


def py_transition(qg, p, stay):
    s, k = qg.side, qg.kernel.tolist()
    y = [[_rs(sum(k[a][r] * p[r * s + c] for r in range(s)), 15) for c in range(s)] for a in range(s)]
    q = [_rs(sum(y[a][c] * k[d][c] for c in range(s)), 15) for a in range(s) for d in range(s)]
    mean = sum(p) // len(p)
    return [_rs(stay * qk + (32768 - stay) * mean, 15) for qk in q]


def py_forward_filter(qg, energies, unit, t):
    last, winners = {}, []
    for es, u, tt in zip(energies, unit, t):
        em = py_emission(qg, es)
        if u not in last:
            v = em
            winners.append(es.index(max(es)))
        else:
            p, t0 = last[u]
            stay = int(qg.stay_table[min((tt - t0) >> F.STAY_TICK_SHIFT, len(qg.stay_table) - 1)])
            v = [a * b for a, b in zip(py_transition(qg, p, stay), em)]
            winners.append(v.index(max(v)))
        last[u] = (py_normalize(v), tt)
    return winners


def golden_gassom():
    """Four subspaces of a 4-d input on a 2 x 2 map, bases exact in int8 (shift 6)."""
    g = Gassom(GassomParams(n_subspaces=4, dim=4))
    r = 2 ** -0.5
    e = np.eye(4)
    pairs = [(e[0], e[1]), (e[2], e[3]), ((e[0] + e[2]) * r, (e[1] + e[3]) * r), ((e[0] - e[3]) * r, (e[1] + e[2]) * r)]
    g.bases = torch.tensor(np.stack([np.stack(p, 1) for p in pairs], 2), dtype=torch.float32)
    return g


ONE, HALF, ROOT_HALF = 1 << F.X_FRAC_BITS, 1 << (F.X_FRAC_BITS - 1), round(2 ** (F.X_FRAC_BITS - 0.5))
GOLDEN_X = np.array([[ONE, 0, 0, 0], [ROOT_HALF, ROOT_HALF, 0, 0], [HALF, HALF, HALF, HALF],
                     [0, 0, ONE, 0], [0, 0, ROOT_HALF, -ROOT_HALF], [-ONE, 0, 0, 0]], np.int16)
GOLDEN_UNIT = np.array([0, 0, 0, 0, 3, 3])
GOLDEN_T = np.array([0, 100, 101, 9000, 7, 7])


@pytest.mark.parametrize("bits", [8, 16])
def test_golden_case_bit_exact(bits):
    qg = fg.quantize_gassom(golden_gassom(), PARAMS.stay_decay_us, bits)
    assert qg.basis_shift == (6 if bits == 8 else 14)
    counts = collections.Counter()
    e_q = fg.energies(qg, GOLDEN_X, counts)
    assert e_q.tolist() == py_energies(qg, GOLDEN_X)
    assert e_q[0, 0] == 1 << 24 and e_q[0, 1] == 0          # x = e0: all of it in subspace 0
    errors = fg.reconstruction_errors(GOLDEN_X, e_q, counts)
    shift = 2 * F.X_FRAC_BITS - F.ENERGY_FRAC_BITS                 # ||x||^2 into Q24, rounded
    norm2 = [(sum(int(v) ** 2 for v in row) + (1 << shift >> 1)) >> shift for row in GOLDEN_X]
    assert errors.tolist() == [n - max(es) for n, es in zip(norm2, e_q.tolist())]
    assert errors[0] == 0
    assert fg.emissions(qg, e_q).tolist() == [py_emission(qg, es) for es in e_q.tolist()]
    winners = fg.forward_filter(qg, e_q, GOLDEN_UNIT, GOLDEN_T, counts)
    assert winners.tolist() == py_forward_filter(qg, e_q.tolist(), GOLDEN_UNIT.tolist(), GOLDEN_T.tolist())
    assert winners[0] == 0 and winners[3] == 1                # e0 -> subspace 0; e2 long after -> 1
    assert counts["saturated"] == 0


# --- bad input and saturation -------------------------------------------------------------------
def test_bad_input_is_refused_by_name():
    qg = fg.quantize_gassom(golden_gassom(), PARAMS.stay_decay_us)
    x = GOLDEN_X
    with pytest.raises(ValueError, match="int16"):
        fg.energies(qg, x.astype(np.float32))
    with pytest.raises(ValueError, match="shape"):
        fg.energies(qg, x[:, :3])
    with pytest.raises(ValueError, match="shape"):
        fg.energies(qg, x[0])
    with pytest.raises(ValueError, match="int16"):
        fg.energies(qg, np.array([[40000, 0, 0, 0]], np.int32))
    with pytest.raises(ValueError, match="numpy array"):
        fg.energies(qg, x.tolist())
    e_q = fg.energies(qg, x)
    with pytest.raises(ValueError, match="int32"):
        fg.reconstruction_errors(x, e_q.astype(np.int64))
    with pytest.raises(ValueError, match="shape"):
        fg.reconstruction_errors(x[:2], e_q)
    with pytest.raises(ValueError, match="ordered by unit"):
        fg.forward_filter(qg, e_q, GOLDEN_UNIT[::-1], GOLDEN_T)
    with pytest.raises(ValueError, match="time order"):
        fg.forward_filter(qg, e_q, GOLDEN_UNIT, np.array([5, 0, 1, 2, 0, 0]))
    with pytest.raises(ValueError, match="t_ticks"):
        fg.forward_filter(qg, e_q, GOLDEN_UNIT, GOLDEN_T.astype(np.float64))
    with pytest.raises(ValueError, match="bits"):
        fg.quantize_gassom(golden_gassom(), PARAMS.stay_decay_us, bits=12)
    counts = collections.Counter()
    assert fg.quantize_vectors(np.array([[9.0, -9.0, 0.5, 0.0]]), counts).tolist() == [[32767, -32768, HALF, 0]]
    assert counts["clipped"] == 2


def test_no_firings_no_work():
    qg = fg.quantize_gassom(golden_gassom(), PARAMS.stay_decay_us)
    counts = collections.Counter()
    x = np.zeros((0, 4), np.int16)
    e_q = fg.energies(qg, x, counts)
    assert e_q.shape == (0, 4) and e_q.dtype == np.int32
    assert fg.reconstruction_errors(x, e_q, counts).shape == (0,)
    winners = fg.forward_filter(qg, e_q, np.zeros(0, np.int64), np.zeros(0, np.int64), counts)
    assert winners.shape == (0,) and winners.dtype == np.int64
    assert sum(counts.values()) == 0


@pytest.mark.parametrize("bits", [8, 16])
def test_overflow_saturates_and_is_counted(bits):
    """An input of norm far beyond 1 (every component int16's largest) saturates the
    projections or squares and ||x||^2 at int32 instead of wrapping."""
    g = Gassom(GassomParams(n_subspaces=16, dim=400), seed=1)
    qg = fg.quantize_gassom(g, PARAMS.stay_decay_us, bits)
    x = np.full((2, 400), 32767, np.int16)
    x[1] = -32768
    counts = collections.Counter()
    e_q = fg.energies(qg, x, counts)
    errors = fg.reconstruction_errors(x, e_q, counts)
    assert counts["saturated"] > 0
    assert np.all(e_q >= 0) and np.all(e_q <= (2 * 32767 ** 2 + 8) >> 4)
    assert np.all(errors >= np.iinfo(np.int32).max - e_q.max(1))   # ||x||^2 clamped at int32's max
    # a unit input does not saturate
    counts = collections.Counter()
    fg.energies(qg, fg.quantize_vectors(np.full((1, 400), 0.05)), counts)
    assert counts["saturated"] == 0
