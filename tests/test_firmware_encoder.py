"""The firmware encoder on real emulator fixations: its integer rewards and winners against the
float event encoder's under the same GASSOMs, determinism and resume, learning, bad input."""

import dataclasses

import numpy as np
import pytest
import torch

from aec_events.build import build_address_filter, build_encoder, build_eyes, build_source
from aec_events.config import ConfigError, TrainConfig
from aec_events.event_encoder import EventEncoder, EventEncoderParams, _rank
from aec_events.messages import TorsionCommand
from firmware_model.encoder import FirmwareEncoder

CONFIG = TrainConfig(iterations=100, n_subspaces=16, threads=1, seed=3, prefetch_fixations=0,
                     encoder="firmware", event_encoder={"batch_firings": 300})
FROZEN = EventEncoderParams(batch_firings=2 ** 62)   # a batch never fills: the code stays as it is


@pytest.fixture(scope="module")
def fixations():
    _, eyes = build_eyes(CONFIG)
    source = build_source(CONFIG, eyes, build_address_filter(CONFIG), worker="thread")
    return [source.next().events for _ in range(3)]


def commands(torsions, fixation=0):
    return [TorsionCommand(0, fixation * len(torsions) + i, cs, cg, cs, cg, fixation)
            for i, (cs, cg) in enumerate(torsions)]


SAMPLES = [(0.0, 0.0), (2.0, -1.0), (0.0, 0.0), (-3.0, 2.0), (1.0, 4.0), (-1.5, -3.0)]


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
    assert agree / firings > 0.98, agree / firings
    assert ints.statistics()["saturated"] == 0
    assert ints.last_integers["reward"].dtype == np.int64


def test_same_seed_same_result_and_resume_equals_straight(fixations):
    def run(encoder, parts):
        return [[r.reward for r in encoder.score(f, commands(SAMPLES, k), 0)] for k, f in parts]
    config = dataclasses.replace(CONFIG)
    straight = build_encoder(config)
    straight.requantize_every = 2
    expected = run(straight, enumerate(fixations))
    assert straight.state.updates > 0
    again = build_encoder(config)
    again.requantize_every = 2
    assert run(again, enumerate(fixations)) == expected
    first = build_encoder(config)
    first.requantize_every = 2
    run(first, enumerate(fixations[:1]))
    resumed = build_encoder(config)
    resumed.load_state_dict(first.state_dict())   # the chip's code (quantized at fixation 0) too
    assert resumed.requantize_every == 2
    assert run(resumed, list(enumerate(fixations))[1:]) == expected[1:]
    for scale in straight.gassoms:
        assert torch.equal(straight.gassoms[scale].bases, resumed.gassoms[scale].bases)


def test_events_off_the_sensor_and_back_in_time_are_counted_and_dropped(fixations):
    f = fixations[0]
    expected = [r.reward for r in build_encoder(CONFIG).score(f, commands(SAMPLES), 0)]
    bad = f.post_left.copy()
    off, back = bad[100].copy(), bad[200].copy()
    off["x"] = 400
    back["t"] = bad["t"][0] - 1
    bad = np.insert(bad, [100, 200], [off, back])
    encoder = build_encoder(CONFIG)
    rewards = [r.reward for r in encoder.score(dataclasses.replace(f, post_left=bad), commands(SAMPLES), 0)]
    assert encoder.state.dropped == {"outside_sensor": 1, "time_backwards": 1}
    assert rewards == expected


def test_the_config_says_what_the_firmware_cannot_run():
    with pytest.raises(ConfigError, match="full reset"):
        TrainConfig(encoder="firmware", event_encoder={"reset_factor": 0.5})
    with pytest.raises(ConfigError, match="smooth deposit"):
        TrainConfig(encoder="firmware", event_encoder={"deposit": "nearest"})
    with pytest.raises(ConfigError, match="firmware encoder takes events"):
        TrainConfig(input="frames", encoder="firmware")


def test_a_short_training_with_the_firmware_improves_the_reward():
    from aec_events.embedded import EmbeddedTrainer
    trainer = EmbeddedTrainer(TrainConfig(iterations=200, n_subspaces=16, threads=1, seed=3, snapshots=10,
                                          offset_deg=5.0, encoder="firmware"))
    trainer.train(progress=False)
    r = np.array(trainer.fixation_rewards)
    assert len(r) == 20 and np.all(np.isfinite(r))
    assert r[-10:].mean() > r[:5].mean() + 0.05
    assert trainer.encoder.state.updates > 0 and trainer.encoder.statistics()["saturated"] == 0
