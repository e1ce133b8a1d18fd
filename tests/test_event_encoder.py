"""The event-driven encoder on real emulator fixations: paired rewards, firings that follow the
events, quiet fixations, determinism, resume, bad input."""

import dataclasses

import numpy as np
import pytest
import torch

from aec_events.build import build_address_filter, build_encoder, build_eyes, build_source
from aec_events.config import ConfigError, TrainConfig
from aec_events.event_encoder import EventEncoder, EventEncoderParams
from aec_events.events import EVENT_DTYPE
from aec_events.messages import TorsionCommand

CONFIG = TrainConfig(iterations=100, n_subspaces=16, threads=1, seed=3, prefetch_fixations=0,
                     encoder="event", event_encoder={"batch_firings": 300})


@pytest.fixture(scope="module")
def fixations():
    _, eyes = build_eyes(CONFIG)
    source = build_source(CONFIG, eyes, build_address_filter(CONFIG), worker="thread")
    return [source.next().events for _ in range(3)]


def commands(torsions, fixation=0):
    """Torsion commands (cycloversion, cyclovergence) for the pre and post halves alike."""
    return [TorsionCommand(0, fixation * len(torsions) + i, cs, cg, cs, cg, fixation)
            for i, (cs, cg) in enumerate(torsions)]


SAMPLES = [(0.0, 0.0), (2.0, -1.0), (0.0, 0.0), (-3.0, 2.0)]


def test_rewards_are_finite_and_paired(fixations):
    encoder = build_encoder(CONFIG)
    assert isinstance(encoder, EventEncoder)
    rewards = [r.reward for r in encoder.score(fixations[0], commands(SAMPLES), 7)]
    assert np.all(np.isfinite(rewards)) and all(r < 0 for r in rewards)
    assert rewards[0] == rewards[2]          # the same torsion on the same events
    assert rewards[1] != rewards[0] and rewards[3] != rewards[0]
    fired = encoder.last_firings
    sample = fired.unit // 200
    assert set(sample) == set(range(len(SAMPLES)))
    assert np.sum(sample == 0) == np.sum(sample == 2)
    same_block = np.diff(fired.unit) == 0
    assert same_block.any() and np.all(np.diff(fired.t_us)[same_block] >= 0)  # each block's in time


def test_firings_grow_with_the_events(fixations):
    f = fixations[0]
    counts = []
    for fraction in (0.25, 0.5, 1.0):
        part = dataclasses.replace(f, post_left=f.post_left[:int(len(f.post_left) * fraction)],
                                   post_right=f.post_right[:int(len(f.post_right) * fraction)])
        encoder = build_encoder(CONFIG)
        encoder.score(part, commands(SAMPLES[:2]), 0)
        counts.append(len(encoder.last_firings.unit))
    assert 0 < counts[0] < counts[1] < counts[2]
    # a lower threshold fires more often on the same events
    low = EventEncoder(16, {}, 0, EventEncoderParams(threshold=EventEncoderParams().threshold / 2))
    low.score(f, commands(SAMPLES[:2]), 0)
    assert len(low.last_firings.unit) > counts[2]


def test_a_quiet_fixation_costs_almost_nothing_and_gives_zero_reward(fixations):
    from aec_events.bench import GassomWork
    none = np.zeros(0, EVENT_DTYPE)
    quiet = dataclasses.replace(fixations[0], pre_left=none, pre_right=none, post_left=none, post_right=none)
    encoder = build_encoder(CONFIG)
    work = GassomWork(encoder.gassoms)     # the work, counted: no wall time in a test
    rewards = encoder.score(quiet, commands(SAMPLES), 0)
    assert [r.reward for r in rewards] == [0.0] * len(SAMPLES)
    assert len(encoder.last_firings.unit) == 0
    assert work.snapshot() == {"vectors": 0, "projection": 0, "filter": 0, "update": 0}
    encoder.score(fixations[0], commands(SAMPLES), 0)
    assert work.snapshot()["vectors"] > 0 and work.snapshot()["projection"] > 0


# the firmware model (firmware_model.encoder) is the same encoder in integers: what holds for
# one holds for the other
STREAMING = ["event", "firmware"]


@pytest.mark.parametrize("encoder", STREAMING)
def test_same_seed_same_result_and_resume_equals_straight(fixations, encoder):
    def run(encoder, parts):
        return [[r.reward for r in encoder.score(f, commands(SAMPLES, k), 0)] for k, f in parts]
    config = dataclasses.replace(CONFIG, encoder=encoder)
    straight = build_encoder(config)
    expected = run(straight, enumerate(fixations))
    assert straight.state.updates > 0 and len(straight.state.pending_x["fine"]) > 0
    again = build_encoder(config)
    assert run(again, enumerate(fixations)) == expected
    first = build_encoder(config)
    run(first, enumerate(fixations[:1]))
    resumed = build_encoder(config)   # the firmware's: with the code its chip held
    resumed.load_state_dict(first.state_dict())
    assert run(resumed, list(enumerate(fixations))[1:]) == expected[1:]
    for scale in straight.gassoms:
        assert torch.equal(straight.gassoms[scale].bases, resumed.gassoms[scale].bases)
        assert torch.equal(straight.state.pending_x[scale], resumed.state.pending_x[scale])
    assert straight.statistics() == resumed.statistics()
    other = build_encoder(dataclasses.replace(config, seed=4))
    assert run(other, enumerate(fixations[:1])) != expected[:1]


@pytest.mark.parametrize("encoder", STREAMING)
def test_events_off_the_sensor_and_back_in_time_are_counted_and_dropped(fixations, encoder):
    config = dataclasses.replace(CONFIG, encoder=encoder)
    f = fixations[0]
    clean = build_encoder(config)
    expected = [r.reward for r in clean.score(f, commands(SAMPLES), 0)]
    bad = f.post_left.copy()
    off, back = bad[100].copy(), bad[200].copy()
    off["x"] = 400
    back["t"] = bad["t"][0] - 1
    bad = np.insert(bad, [100, 200], [off, back])
    encoder = build_encoder(config)
    rewards = [r.reward for r in encoder.score(dataclasses.replace(f, post_left=bad), commands(SAMPLES), 0)]
    assert encoder.state.dropped == {"outside_sensor": 1, "time_backwards": 1}
    assert rewards == expected


def test_the_config_says_what_the_event_encoder_cannot_do():
    with pytest.raises(ConfigError, match="event encoder takes events"):
        TrainConfig(input="frames", encoder="event")
    with pytest.raises(ConfigError, match="post_slices must be 1"):
        TrainConfig(encoder="event", sensor={"post_slices": 10})
    with pytest.raises(ConfigError, match="reset_factor"):
        TrainConfig(encoder="event", event_encoder={"reset_factor": 1.0})
    with pytest.raises(ConfigError, match="unknown parameter"):
        TrainConfig(encoder="event", event_encoder={"threshhold": 10.0})
    with pytest.raises(ConfigError, match="unknown encoder"):
        TrainConfig(encoder="spiking")


@pytest.mark.parametrize("encoder", STREAMING)
def test_a_short_training_improves_the_reward(encoder):
    from aec_events.embedded import EmbeddedTrainer
    # threshold 200: half the firings of the default, a faster test of the same learning
    trainer = EmbeddedTrainer(TrainConfig(iterations=200, n_subspaces=16, threads=1, seed=3, snapshots=10,
                                          offset_deg=5.0, encoder=encoder, event_encoder={"threshold": 200.0}))
    trainer.train(progress=False)
    r = np.array(trainer.fixation_rewards)
    assert len(r) == 20 and np.all(np.isfinite(r))
    assert r[-10:].mean() > r[:5].mean() + 0.05  # the code learns: reconstruction error falls
    assert trainer.encoder.state.updates > 0


@pytest.mark.parametrize("reset_factor", [0.0, 0.5])
def test_the_stream_fires_as_the_per_event_model(fixations, reset_factor):
    """post_firings (all events at once) against block_step (one event at a time)."""
    from aec_events.event_encoder import (EYE_OFFSET, BlockState, block_codes, block_step, block_vectors,
                                          post_firings)
    from aec_events.geometry import PRINCIPAL_POINT
    params = EventEncoderParams(threshold=8.0, decay_us=5_000.0, reset_factor=reset_factor)
    f = fixations[1]
    left, right = f.post_left[:600], f.post_right[:600]
    torsions = (np.array([0.0, 4.0]), np.array([1.0, -2.0]))     # (C_L, C_R) of 2 samples
    fast = post_firings(params, left, right, torsions)
    events = np.concatenate([left, right])
    eye = np.repeat([0, 1], [len(left), len(right)])
    order = np.argsort(events["t"], kind="stable")
    events, eye = events[order], eye[order]
    units = np.zeros((2, len(events), 8), np.int64)
    inputs = np.zeros_like(units)
    for e in (0, 1):
        codes = block_codes(events["x"][eye == e], events["y"][eye == e], torsions[e], PRINCIPAL_POINT)
        units[:, eye == e] = np.where(codes >= 0, codes >> 16, -1)
        inputs[:, eye == e] = (codes & 0xFFFF) + EYE_OFFSET * e
    fired = []
    for s in range(2):
        state = BlockState.empty(int(events["t"][0]))
        for i, t in enumerate(events["t"]):
            ok = units[s, i] >= 0
            state, blocks, vectors = block_step(params, state, int(t), units[s, i][ok], inputs[s, i][ok],
                                                np.where(units[s, i][ok] >= 100, 1.0, 0.25))
            fired += [(s * 200 + b, int(t), v) for b, v in zip(blocks, vectors)]
    fired.sort(key=lambda f: (f[0], f[1]))
    assert len(fired) > 50 and len({u for u, _, _ in fired}) < len(fired)  # blocks fire again
    assert [(u, t) for u, t, _ in fired] == list(zip(fast.unit.tolist(), fast.t_us.tolist()))
    pixels = np.concatenate([block_vectors(v[None], int(u % 200 >= 100), params.deposit) for u, _, v in fired])
    assert np.allclose(pixels, fast.post)


def test_blocks_are_the_dense_paths_patches():
    """Each window pixel lands, at zero torsion, in the patches that hold it in input_vectors."""
    from aec_events.event_encoder import block_codes
    from aec_events.geometry import PRINCIPAL_POINT
    from aec_events.input_vectors import patches
    row, col = np.mgrid[:110, :110]
    x, y = col.ravel() + PRINCIPAL_POINT[0] - 54.5, row.ravel() + PRINCIPAL_POINT[1] - 54.5
    codes = block_codes(x, y, [0.0], PRINCIPAL_POINT)[0]               # (pixels, 8)
    sub = {0: 6, 1: 3}                                                   # sub-positions per axis
    fine = (row - 27) * 55 + (col - 27)
    fine = np.where((row >= 27) & (row < 82) & (col >= 27) & (col < 82), fine, -1).ravel()
    for scale, sub_pixel, slots in ((0, ((row // 2) * 55 + col // 2).ravel(), slice(0, 4)),
                                    (1, fine, slice(4, 8))):
        holder = patches(np.arange(55 * 55).reshape(55, 55))             # (block, input) -> pixel
        mine = codes[:, slots]
        ok = mine >= 0
        pixel = np.broadcast_to(np.arange(len(x))[:, None], ok.shape)[ok]
        block = (mine[ok] >> 16) - 100 * scale
        (row_in, sub_row), (col_in, sub_col) = (np.divmod(a, sub[scale]) for a in
                                                np.divmod(mine[ok] & 0xFFFF, 10 * sub[scale]))
        place = row_in * 10 + col_in
        # at zero torsion an address is on its pixel: the middle phase of its window pixel
        assert np.all(sub_row % 3 == 1) and np.all(sub_col % 3 == 1)
        if scale == 0:   # which window pixel of the coarse one
            assert np.array_equal(sub_col // 3, (col.ravel()[pixel]) % 2)
        assert np.all(holder[block, place] == sub_pixel[pixel])
        # every (block, input) is some pixel's: coarse 4 window pixels each, fine one
        counts = np.bincount(block * 100 + place, minlength=100 * 100)
        assert np.all(counts == (4 if scale == 0 else 1))


def test_a_resumed_training_continues_the_same_run(tmp_path):
    from aec_events.embedded import EmbeddedTrainer
    config = dataclasses.replace(CONFIG, iterations=30, sensor_worker="thread", checkpoint_every=10)
    straight = EmbeddedTrainer(config)
    straight.train(progress=False)
    first = EmbeddedTrainer(dataclasses.replace(config, iterations=10))
    first.train(out_dir=tmp_path, progress=False)
    resumed = EmbeddedTrainer.resume(tmp_path / "checkpoint.pt", iterations=30)
    assert resumed.encoder.state.fixations == 1
    resumed.train(progress=False)
    assert resumed.fixation_rewards == straight.fixation_rewards
    for scale in straight.gassoms:
        assert torch.equal(straight.gassoms[scale].bases, resumed.gassoms[scale].bases)
    assert resumed.encoder.statistics() == straight.encoder.statistics()


def test_the_smooth_deposit_is_as_sharp_at_every_sub_pixel_position():
    """One event's footprint (its pixel variance, sum of squares over mass squared) does not
    depend on where in its pixel it fell: no torsion is preferred for how it is sampled."""
    from aec_events.event_encoder import PHASES, deposit_matrix
    fine = deposit_matrix(1, "smooth")[:, 5 * PHASES:6 * PHASES]     # block pixel 5, each phase
    sharpness = (fine ** 2).sum(0) / fine.sum(0) ** 2
    assert sharpness.max() / sharpness.min() < 1.01
    # coarse: a 2 x 2 mean varies with the window pixel's place in the coarse one, as the dense
    # path's downsampling does; on average over places it is the on-pixel value
    coarse = deposit_matrix(0, "smooth")[:, 5 * 2 * PHASES:6 * 2 * PHASES]
    sharpness = (coarse ** 2).sum(0) / coarse.sum(0) ** 2
    assert sharpness.mean() == pytest.approx(sharpness[PHASES // 2], rel=0.01)
    nearest = deposit_matrix(1, "nearest")
    assert np.array_equal(nearest.sum(0), np.ones(nearest.shape[1]))


def test_a_sample_without_firings_gets_no_advantage_and_a_too_long_window_is_an_error(fixations):
    from aec_events.event_encoder import post_firings, sample_rewards
    errors = np.array([0.2, 0.4, 0.6, 0.1])
    sample, scale = np.array([0, 0, 2, 2]), np.array([0, 1, 0, 1])
    rewards, scale_errors = sample_rewards(errors, sample, scale, 3)
    assert rewards[0] == pytest.approx(-0.3) and rewards[2] == pytest.approx(-0.35)
    assert rewards[1] == pytest.approx(rewards[[0, 2]].mean())   # no firing: the others' mean
    assert scale_errors[1].tolist() == pytest.approx([0.4, 0.25])
    # 4 firings over 3 samples: at 2 per sample the fixation is too quiet, at 1 it is not
    assert sample_rewards(errors, sample, scale, 3, min_firings=1)[0].tolist() == rewards.tolist()
    quiet, quiet_scales = sample_rewards(errors, sample, scale, 3, min_firings=2)
    assert quiet.tolist() == pytest.approx([rewards.mean()] * 3)
    assert np.allclose(quiet_scales, scale_errors.mean(0))
    from firmware_model.encoder import sample_rewards_q   # the chip's integers, the same rule
    q, q_scales = sample_rewards_q(np.rint(errors * 2 ** 24).astype(np.int64), sample, scale, 3, min_firings=2)
    assert np.allclose(q / 2 ** 24, quiet, atol=1e-6) and np.allclose(q_scales / 2 ** 24, quiet_scales, atol=1e-6)
    for bad in (-1, 1.5):
        with pytest.raises(ValueError, match="min_firings"):
            EventEncoderParams(min_firings=bad)
    with pytest.raises(ValueError, match="decay times"):
        post_firings(EventEncoderParams(decay_us=1.0), fixations[0].post_left, fixations[0].post_right,
                     (np.zeros(1), np.zeros(1)))


def test_the_time_aware_filter_is_the_dense_filter_at_no_delay_and_forgets_with_time():
    from aec_events.event_encoder import forward_filter
    from aec_events.gassom import Gassom, GassomParams
    g = Gassom(GassomParams(n_subspaces=16, dim=400), seed=1)
    x = torch.nn.functional.normalize(torch.randn(12, 400, generator=torch.Generator().manual_seed(2)), dim=1)
    energies = g.energies(x)
    unit = np.repeat([7, 9], 6)                      # two blocks, six firings each
    at_once = np.zeros(12, np.int64)                 # every firing of a block at the same time
    params = EventEncoderParams()
    winners = forward_filter(g, params, energies, unit, at_once)
    dense = g.forward_filter_winners(energies.reshape(2, 6, 16).transpose(0, 1)).T.reshape(-1)
    assert torch.equal(winners, dense) and not torch.equal(dense, energies.argmax(-1))
    # long between firings the posterior forgets: each winner is its own emission's
    apart = np.tile(np.arange(6) * 10 ** 9, 2)
    assert torch.equal(forward_filter(g, params, energies, unit, apart), energies.argmax(-1))


def test_shared_firings_are_the_same_for_every_sample_and_each_codes_its_own_events(fixations):
    f = fixations[1]
    own = build_encoder(CONFIG)
    shared = build_encoder(dataclasses.replace(CONFIG, event_encoder={**CONFIG.event_encoder, "firing": "shared"}))
    torsions = [(0.0, 0.0), (0.0, 0.0), (3.0, -2.0), (-4.0, 6.0)]
    a = [r.reward for r in own.score(f, commands(torsions), 0)]
    b = [r.reward for r in shared.score(f, commands(torsions), 0)]
    firings = shared.last_firings
    per_sample = [(firings.unit[firings.unit // 200 == s] % 200, firings.t_us[firings.unit // 200 == s]) for s in range(4)]
    for unit, t in per_sample[1:]:
        assert np.array_equal(unit, per_sample[0][0]) and np.array_equal(t, per_sample[0][1])
    # at zero torsion a sample's own firings are the shared ones
    zero = own.last_firings.unit < 200
    assert np.array_equal(own.last_firings.unit[zero], firings.unit[firings.unit < 200])
    assert a[0] == pytest.approx(b[0]) and b[0] == b[1]
    post = firings.post.reshape(4, -1, 200)
    assert not np.allclose(post[2], post[0])       # a torsion moves the sample's own events
    with pytest.raises(ConfigError, match="full reset"):
        TrainConfig(encoder="event", event_encoder={"firing": "shared", "reset_factor": 0.5})


def test_firings_project_in_two_parts_as_their_whole_vectors_and_updates_learn_from_them(fixations):
    from aec_events import event_encoder as ee
    encoder = EventEncoder(16, {}, 0, EventEncoderParams(batch_firings=150))
    g = encoder.gassoms["fine"]
    before = g.bases.clone()
    learned = []
    learn = g.learn
    g.learn = lambda x, c, w: (learned.append((x.clone(), c.clone())), learn(x, c, w))
    encoder.score(fixations[0], commands(SAMPLES), 0)
    firings = encoder.last_firings
    # the pre halves projected once per sample block, the post halves per firing: the same
    # projections as the whole vectors' (to float32 rounding)
    x, pre_parts, which, post_parts, inverse = ee.firing_inputs(np.random.default_rng(0).random((800, 200)), firings)
    assert np.array_equal(x, ee.firing_vectors(np.random.default_rng(0).random((800, 200)), firings))
    assert len(pre_parts) == len(np.unique(firings.unit)) < len(x)
    whole = g.projections(torch.from_numpy(x))
    split = ee.firing_projections(g, pre_parts, which, post_parts, inverse)
    assert torch.allclose(split, whole, atol=1e-6) and not torch.equal(whole, torch.zeros_like(whole))
    # several updates in one fixation, each from the projections its firings were scored with,
    # under the code before the first of them
    assert len(learned) >= 2
    for xb, cb in learned:
        scored = xb.reshape(-1, 400) @ before.reshape(400, -1)
        assert torch.allclose(cb.reshape(len(xb), -1), scored, atol=1e-5)
    later = learned[1][0] @ g.bases.reshape(400, -1)
    assert not torch.allclose(learned[1][1].reshape(len(later), -1), later, atol=1e-5)
    # "current": every batch projected again under the code at its update
    current = EventEncoder(16, {}, 0, EventEncoderParams(batch_firings=150, update_projections="current"))
    assert torch.equal(current.gassoms["fine"].bases, before)
    g2, seen = current.gassoms["fine"], []
    learn2 = g2.learn
    g2.learn = lambda x, c, w: (seen.append(torch.allclose(c.reshape(len(x), -1), x @ g2.bases.reshape(400, -1),
                                                           atol=1e-5)), learn2(x, c, w))
    current.score(fixations[0], commands(SAMPLES), 0)
    assert len(seen) == len(learned) and all(seen)
    with pytest.raises(ValueError, match="update_projections must be one of scored, current"):
        EventEncoderParams(update_projections="stale")
