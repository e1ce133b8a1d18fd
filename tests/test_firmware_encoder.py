"""The firmware encoder on real emulator fixations: its integer rewards and winners against the
float event encoder's under the same GASSOMs; what it cannot run. (Determinism, resume,
learning and bad input: tests/test_event_encoder.py, for both encoders.)"""

import numpy as np
import pytest

from aec_events.config import ConfigError, TrainConfig
from aec_events.event_encoder import EventEncoder, EventEncoderParams, _rank
from firmware_model.encoder import FirmwareEncoder
from test_event_encoder import SAMPLES, commands, fixations  # noqa: F401 (a fixture)

FROZEN = EventEncoderParams(batch_firings=2 ** 62)   # a batch never fills: the code stays as it is


SAMPLES = SAMPLES + [(1.0, 4.0), (-1.5, -3.0)]


def test_the_integer_rewards_and_winners_are_the_float_encoders(fixations):
    """Under one GASSOM pair (N = 100, a little trained on firings), the same fixations and
    commands: the float encoder's and the firmware's rewards and winners."""
    trained = EventEncoder(100, {}, 0, EventEncoderParams(batch_firings=200))
    for k, f in enumerate(fixations):
        trained.score(f, commands(SAMPLES, k), 0)
    assert trained.state.updates >= 10
    floats, ints = EventEncoder(100, {}, 0, FROZEN), FirmwareEncoder(100, {}, 0, FROZEN)
    for encoder in (floats, ints):
        encoder.load_state_dict({"gassoms": trained.state_dict()["gassoms"]})
    rng = np.random.default_rng(2)
    rewards, agree, firings = [], 0, 0
    for k, f in enumerate(fixations):
        torsions = [tuple(t) for t in rng.uniform(-6, 6, size=(10, 2))]
        a = floats.score(f, commands(torsions, k), 0)
        b = ints.score(f, commands(torsions, k), 0)
        rewards += [(x.reward, y.reward) for x, y in zip(a, b)]
        # winners of the same firings: a block's k-th firing in both
        key = lambda unit: unit * 100_000 + _rank(unit)
        fl, fq = floats.last_firings, ints.last_firings
        _, i, j = np.intersect1d(key(fl.unit), key(fq.unit), return_indices=True)
        agree += int((floats.last_winners[i] == ints.last_winners[j]).sum())
        firings += max(len(fl.unit), len(fq.unit))
    r = np.corrcoef(np.array(rewards).T)[0, 1]
    assert r > 0.99, r
    assert agree / firings > 0.985, agree / firings      # 99.15% measured
    assert ints.statistics()["saturated"] == 0
    assert ints.last_integers["reward"].dtype == np.int64


def test_the_config_says_what_the_firmware_cannot_run():
    with pytest.raises(ConfigError, match="full reset"):
        TrainConfig(encoder="firmware", event_encoder={"reset_factor": 0.5})
    with pytest.raises(ConfigError, match="smooth deposit"):
        TrainConfig(encoder="firmware", event_encoder={"deposit": "nearest"})
    with pytest.raises(ConfigError, match="firmware encoder takes events"):
        TrainConfig(input="frames", encoder="firmware")
