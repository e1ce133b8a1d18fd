"""The policy nets in fixed point (firmware_model/policy.py) against the float nets."""

import dataclasses

import numpy as np
import pytest
import torch

from aec_events.metrics import evaluation_grid
from aec_events.policy import TorsionNet
from aec_events.policy_file import load_policy, net_means
from aec_events.pretrained import shipped_names
from firmware_model import formats
from firmware_model.policy import (COUNT_KEYS, STATE_MAX_Q, QuantizedTorsionNet, _saturate32, _tanh_q15,
                                   agreement, quantize_net, quantize_policy, state_to_q,
                                   tanh_table, torsion, torsion_to_deg, zero_net)

BAR_DEG = 0.05  # the project's acceptance: fixed point within 0.05 deg of the float policy


@pytest.fixture(scope="module")
def subsample():
    """10^4 points of the paper's 10^6 evaluation grid (the full grid: python -m
    firmware_model.policy)."""
    grid = evaluation_grid()
    return grid[np.random.default_rng(0).choice(len(grid), 10_000, replace=False)]


@pytest.fixture(scope="module")
def policy():
    return load_policy("events-o+15-seed0")


@pytest.mark.parametrize("name", shipped_names())
def test_agreement_with_every_shipped_policy(name, subsample):
    result = agreement(load_policy(name), subsample)
    for net, a in result.items():
        assert a["net_max"] <= BAR_DEG, (name, net, a)
        assert a["policy_max"] <= BAR_DEG, (name, net, a)
        assert a["net_p99.9"] <= a["net_max"]


def test_integer_dtypes_only(policy):
    qnet = quantize_net(policy.cycloversion_net)
    for field in dataclasses.fields(qnet):
        value = getattr(qnet, field.name)
        if isinstance(value, np.ndarray):
            assert value.dtype.kind == "i", field.name
        else:
            assert isinstance(value, (int, np.integer)) and not isinstance(value, bool), field.name
    assert qnet.w1.dtype == qnet.w2.dtype == np.int16 and qnet.b1.dtype == np.int32
    assert tanh_table().dtype == np.int16 and len(tanh_table()) == formats.TANH_TABLE_SIZE
    out = torsion(qnet, state_to_q([[5.0, -3.0, 9.0], [0.0, 0.0, 3.0]]))
    assert out.dtype == np.int32 and out.shape == (2,)


def test_anchor_primary_is_honoured(policy):
    qcs, qcg = quantize_net(policy.cycloversion_net), quantize_net(policy.cyclovergence_net)
    assert qcs.anchor_primary == 1 and qcg.anchor_primary == 0
    primary = state_to_q(np.stack([np.zeros(13), np.zeros(13), np.linspace(3, 15, 13)], -1))
    assert np.all(torsion(qcs, primary) == 0)            # exactly zero at the primary position
    assert np.any(torsion(qcg, primary) != 0)


def test_unlearned_net_is_held_at_zero():
    policy = load_policy("recorded-o+10-seed0")
    assert not policy.learned("cycloversion")
    qnets = quantize_policy(policy)
    states = state_to_q(evaluation_grid(5))
    assert np.all(torsion(qnets["cycloversion"], states) == 0)
    assert np.any(torsion(qnets["cyclovergence"], states) != 0)


def test_shapes_broadcast_and_scalar(policy):
    qnet = quantize_net(policy.cyclovergence_net)
    states = state_to_q(evaluation_grid(4)).reshape(4, 16, 3)
    out = torsion(qnet, states)
    assert out.shape == (4, 16)
    assert np.array_equal(out.ravel(), torsion(qnet, states.reshape(-1, 3)))
    assert torsion(qnet, states[0, 0]).shape == ()
    assert torsion(qnet, np.zeros((0, 3), np.int32)).shape == (0,)


@pytest.mark.parametrize("state, problem", [
    (np.zeros((4, 3)), "dtype"),                                  # float
    (np.zeros((4, 3), np.int64), "dtype"),
    (np.zeros((4, 3), np.int16), "dtype"),
    ([[0, 0, 2304]], "numpy"),                                    # a list
    (np.zeros((4, 2), np.int32), "shape"),
    (np.zeros((), np.int32), "shape"),
    (np.array([0, 0, STATE_MAX_Q + 1], np.int32), "out of range"),
    (np.array([-STATE_MAX_Q - 1, 0, 2304], np.int32), "out of range"),
    (np.array([np.iinfo(np.int32).min, 0, 0], np.int32), "out of range"),
])
def test_bad_input_is_a_value_error(policy, state, problem):
    qnet = quantize_net(policy.cycloversion_net)
    with pytest.raises(ValueError, match=problem):
        torsion(qnet, state)


def test_state_to_q_checks():
    with pytest.raises(ValueError, match="finite"):
        state_to_q([[np.nan, 0, 9]])
    with pytest.raises(ValueError, match="deg"):
        state_to_q([[65.0, 0, 9]])
    assert np.array_equal(state_to_q([[1.0, -0.5, 9.0]]), [[256, -128, 2304]])


def test_extreme_states_do_not_saturate(policy):
    m = STATE_MAX_Q
    corners = np.array(np.meshgrid(*[[-m, 0, m]] * 3, indexing="ij"), np.int32).reshape(3, -1).T.copy()
    for net in (policy.cycloversion_net, policy.cyclovergence_net):
        counts = {}
        out = torsion(quantize_net(net), corners, counts)
        assert counts["saturated"] == 0 and counts["tanh_clamped"] > 0
        # far outside the table's range tanh is +-1: the float net agrees there too
        assert np.abs(torsion_to_deg(out) - net_means(net, corners / 256.0)).max() <= BAR_DEG


def test_saturation_is_clamped_and_counted():
    counts = {}
    x = np.array([2 ** 31, -(2 ** 31) - 5, 7], np.int64)
    assert _saturate32(x, counts).tolist() == [2 ** 31 - 1, -(2 ** 31), 7]
    assert counts["saturated"] == 2


def test_a_net_that_could_overflow_is_refused():
    w1 = np.full((10, 3), 32767, np.int16)
    with pytest.raises(ValueError, match="overflow"):
        QuantizedTorsionNet(w1, np.full(10, 2 ** 30, np.int32), np.zeros(10, np.int16), 0, 15, 0)
    with pytest.raises(ValueError, match="w1"):
        QuantizedTorsionNet(w1.astype(np.int32), np.zeros(10, np.int32), np.zeros(10, np.int16), 0, 15, 0)


def test_quantize_large_net_lowers_fraction_bits():
    net = TorsionNet(generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        net.hidden.weight.mul_(40.0)
        net.out.weight.fill_(30.0)
        net.out.bias.fill_(-50.0)
    qnet = quantize_net(net)
    small = quantize_net(TorsionNet(generator=torch.Generator().manual_seed(0)))
    assert qnet.w1_frac < small.w1_frac and qnet.w2_frac < small.w2_frac
    grid = evaluation_grid(11)
    counts = {}
    fixed, float_ = torsion_to_deg(torsion(qnet, state_to_q(grid), counts)), net_means(net, grid)
    assert counts["saturated"] == 0
    # an output range of hundreds of degrees: coarser weights, still within 0.1% of it
    assert np.abs(fixed - float_).max() <= 1e-3 * np.abs(float_).max()


def test_tanh_table_accuracy():
    """Interpolation error <= h^2/8 max|tanh''| = 9.4e-5 plus the entries' Q15 rounding;
    beyond +-8 the end entries (tanh(8) = 1 - 2.3e-7)."""
    x_q = np.arange(-12 << 15, (12 << 15) + 1, 7, dtype=np.int64)    # Q15 positions of x
    counts = {}
    t = _tanh_q15(x_q, 0, counts) / 2.0 ** formats.TANH_FRAC_BITS
    assert np.abs(t - np.tanh(x_q / 2.0 ** 15)).max() < 1.2e-4
    assert counts["tanh_clamped"] == np.count_nonzero(np.abs(x_q) > 8 << 15)
    assert t.max() == tanh_table()[-1] / 2.0 ** 15 == -t.min()


def test_counts(policy):
    states = state_to_q(evaluation_grid(3))
    counts = {}
    torsion(quantize_net(policy.cyclovergence_net), states, counts)
    assert set(COUNT_KEYS) <= set(counts)
    n, hidden = len(states), 10
    # layer 1: 3 per hidden unit, the interpolation: 1, layer 2: 1
    assert counts["mac"] == n * hidden * 5
    assert counts["table_read"] == n * hidden * 2
    anchored = {}
    torsion(quantize_net(policy.cycloversion_net), states, anchored)
    assert anchored["mac"] == 2 * counts["mac"] and anchored["table_read"] == 2 * counts["table_read"]
    assert counts["saturated"] == anchored["saturated"] == 0
    assert counts["shift"] > 0 and counts["compare"] > 0 and counts["add"] > 0


def test_zero_net_is_zero():
    states = state_to_q(evaluation_grid(4))
    assert np.all(torsion(zero_net(), states) == 0)


def test_quantized_net_is_frozen_and_leaves_its_inputs_alone():
    w1 = np.zeros((10, 3), np.int16)
    qnet = QuantizedTorsionNet(w1, np.zeros(10, np.int32), np.zeros(10, np.int16), 0, 15, 0)
    assert w1.flags.writeable and not qnet.w1.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        qnet.b2 = 1
