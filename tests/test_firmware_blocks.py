"""The firmware model's blocks: integer only, the same firings as a per-event integer model,
close to the float event encoder on real emulator fixations, and bad input named or counted."""

import dataclasses
from collections import Counter

import numpy as np
import pytest

from aec_events.build import build_address_filter, build_eyes, build_source
from aec_events.config import TrainConfig
from aec_events import event_encoder as ee
from aec_events.event_windows import remap_torsion
from aec_events.events import EVENT_DTYPE
from firmware_model import blocks as fb
from firmware_model import formats as F

CONFIG = TrainConfig(iterations=100, n_subspaces=16, threads=1, seed=3, prefetch_fixations=0, encoder="event")
PARAMS = ee.EventEncoderParams()
TABLES = fb.BlockTables.of(PARAMS)


@pytest.fixture(scope="module")
def fixation():
    _, eyes = build_eyes(CONFIG)
    source = build_source(CONFIG, eyes, build_address_filter(CONFIG), worker="thread")
    source.next()
    return source.next().events


def per_event_firings(tables, unit, tick, weight):
    """The firing rule one event at a time, as a chip runs it: at each epoch boundary every
    block's sum decays once; an event adds w GROWTH[k]; the block fires at threshold GROWTH[k]."""
    time_order = np.lexsort((np.arange(len(unit)), tick))
    carry = [0] * ee.BLOCKS
    epoch_of = [None] * ee.BLOCKS
    fired = []
    for i in time_order:
        u, t = int(unit[i]), int(tick[i])
        epoch, k = t >> fb.EPOCH_SHIFT, t & (F.EPOCH_TICKS - 1)
        if epoch_of[u] is not None:
            for _ in range(epoch - epoch_of[u]):
                carry[u] = (carry[u] * tables.epoch_decay + (1 << 15)) >> 16
        epoch_of[u] = epoch
        growth = int(tables.growth[k])
        carry[u] += int(weight[i]) * growth
        if carry[u] >= tables.threshold * growth:
            fired.append(i)
            carry[u] = 0
    return np.sort(np.array(fired, np.int64))


def test_the_vectorized_firings_are_the_per_event_integer_model():
    rng = np.random.default_rng(0)
    n = 8000
    unit = np.sort(rng.integers(0, ee.BLOCKS, n))
    tick = np.zeros(n, np.int64)
    for u in np.unique(unit):  # each block's events in time order, over several epochs
        mine = unit == u
        tick[mine] = np.sort(rng.integers(0, 5 * F.EPOCH_TICKS, mine.sum()))
    weight = np.where(unit >= ee.PATCHES_PER_SCALE, 4, 1).astype(np.int64)
    small = dataclasses.replace(TABLES, threshold=12)
    fired = fb.fire(small, unit, tick, weight, Counter())
    assert len(fired) > 100
    np.testing.assert_array_equal(fired, per_event_firings(small, unit, tick, weight))


def test_cos_sin_and_the_remap_are_the_float_ones_to_their_resolution():
    deg = np.linspace(-F.MAX_TORSION_DEG, F.MAX_TORSION_DEG, 2001)
    cos, sin = fb.cos_sin_q(fb.torsion_q(deg))
    assert cos.dtype == np.int64
    one = 1 << F.TRIG_FRAC_BITS
    assert np.abs(cos / one - np.cos(np.radians(deg))).max() < 1.5 / one
    assert np.abs(sin / one - np.sin(np.radians(deg))).max() < 1.5 / one
    x, y = np.meshgrid(np.arange(0, 346, 7), np.arange(0, 260, 7))
    angle = fb.torsion_q([-20.0])[:, None]
    c, s = fb.cos_sin_q(angle)
    shift = F.ADDRESS_FRAC_BITS
    xq, yq = fb.remap_q(x.ravel() << shift, y.ravel() << shift, c, s)
    xf, yf = remap_torsion(x.ravel(), y.ravel(), np.array([[-20.0]]))
    assert np.abs(xq / (1 << shift) - xf).max() < 1e-3 and np.abs(yq / (1 << shift) - yf).max() < 1e-3


def test_the_firings_and_vectors_are_the_float_encoders(fixation):
    rng = np.random.default_rng(1)
    torsions = rng.uniform(-5, 5, size=(2, 10))
    counts = Counter()
    floats = ee.post_firings(PARAMS, fixation.post_left, fixation.post_right, tuple(torsions))
    ints = fb.post_firings_q(TABLES, fixation.post_left, fixation.post_right,
                             tuple(fb.torsion_q(t) for t in torsions), counts)
    assert ints.post.dtype == np.int32 and ints.unit.dtype == np.int64
    assert len(floats.unit) > 1000
    key = lambda unit: unit * 100_000 + ee._rank(unit)   # a block's k-th firing
    _, i, j = np.intersect1d(key(floats.unit), key(ints.unit), return_indices=True)
    assert len(i) >= 0.995 * max(len(floats.unit), len(ints.unit))
    assert np.abs((floats.t_us[i] >> F.TICK_SHIFT) - ints.tick[j]).mean() < 2
    corr = [np.corrcoef(floats.post[a], ints.post[b])[0, 1] for a, b in zip(i[::5], j[::5])]
    assert np.median(corr) > 0.9995 and np.percentile(corr, 5) > 0.99
    assert counts["saturated"] == 0

    targets = (fixation.target_left_px, fixation.target_right_px)
    pre_f = ee.pre_integrators(PARAMS, fixation.pre_left, fixation.pre_right, targets, tuple(torsions), 10)
    pre_q = fb.pre_halves_q(TABLES, fixation.pre_left, fixation.pre_right, tuple(map(fb.centre_q, targets)),
                            tuple(fb.torsion_q(t) for t in torsions), 10, counts)
    x_f = ee.firing_vectors(pre_f, floats)[i]
    x_q = fb.input_vectors_q(pre_q[ints.unit], ints.post, counts)[j]
    assert x_q.dtype == np.int16
    x_q = x_q / (1 << F.X_FRAC_BITS)
    np.testing.assert_allclose(np.linalg.norm(x_q, axis=1), 1.0, atol=2e-3)
    cosine = (x_f * x_q).sum(1)
    assert np.median(cosine) > 0.999 and np.percentile(cosine, 1) > 0.98


def test_a_quiet_fixation_fires_nothing():
    none = np.zeros(0, EVENT_DTYPE)
    firings = fb.post_firings_q(TABLES, none, none, (fb.torsion_q([0.0]), fb.torsion_q([0.0])), Counter())
    assert len(firings.unit) == 0 and firings.post.shape == (0, 200)


def test_what_the_model_cannot_run_is_named_and_saturation_is_counted():
    with pytest.raises(fb.FirmwareError, match="full reset"):
        fb.BlockTables.of(ee.EventEncoderParams(reset_factor=0.5))
    with pytest.raises(fb.FirmwareError, match="smooth deposit"):
        fb.BlockTables.of(ee.EventEncoderParams(deposit="nearest"))
    with pytest.raises(fb.FirmwareError, match="too large"):
        fb.BlockTables.of(ee.EventEncoderParams(threshold=1e6))
    with pytest.raises(fb.FirmwareError, match="not finite"):
        fb.torsion_q([0.0, np.nan])
    with pytest.raises(fb.FirmwareError, match="beyond"):
        fb.torsion_q([50.0])
    with pytest.raises(fb.FirmwareError, match="younger"):
        fb.age_weights(TABLES, np.array([-1]), Counter())
    counts = Counter()
    old = fb.age_weights(TABLES, np.array([0, len(TABLES.age_high) << F.AGE_LOW_BITS]), counts)
    assert old.tolist() == [1 << F.DECAY_FRAC_BITS, 0] and counts["aged_out"] == 1
    bins = np.zeros((1, ee.BINS[1]), np.int64)
    bins[0, :50] = 1 << 45                       # a bin far past int32
    counts = Counter()
    pixels = fb.pixel_values(TABLES, bins, 1, counts)
    assert counts["saturated"] > 0 and pixels.dtype == np.int32
    assert fb.isqrt(np.array([0, 1, 15, 16, (1 << 61) + 12345])).tolist() == [0, 1, 3, 4, int(np.sqrt(2.0 ** 61 + 12345))]
