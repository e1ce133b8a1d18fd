"""The DVS pixel model (emulator.DVS) on frames whose log intensity we control exactly."""

import numpy as np
import pytest

from emulator import DVS

QUIET = dict(threshold_sigma=0.0, leak_rate_hz=0.0, shot_noise_rate_hz=0.0, refractory_us=0)


def test_a_rise_of_k_thresholds_gives_k_on_events_and_no_off():
    theta = 0.2
    dvs = DVS(width=4, height=3, pos_threshold=theta, neg_threshold=theta, log_eps=1e-9, **QUIET)
    base = np.full((3, 4), 0.1)
    k = np.arange(12).reshape(3, 4)  # pixel i rises by k_i + 0.5 thresholds
    dvs.emit(base, 0)
    events = dvs.emit(base * np.exp((k + 0.5) * theta), 10_000)
    per_pixel = np.zeros((3, 4), int)
    np.add.at(per_pixel, (events["y"], events["x"]), 1)
    assert events["p"].all()
    assert np.array_equal(per_pixel, k)
    # falling a quarter threshold below the start: k OFF events each (the reference kept the half)
    events = dvs.emit(base * np.exp(-0.25 * theta), 20_000)
    assert not events["p"].any() and len(events) == k.sum()


def test_crossing_times_are_interpolated_inside_their_sub_frame():
    theta, slope_per_us = 0.25, 4 * 0.25 / 1000  # four thresholds in the second interval
    dvs = DVS(width=1, height=1, pos_threshold=theta, neg_threshold=theta, log_eps=1e-9, **QUIET)
    start = np.full((1, 1), 0.2)
    dvs.emit(start, 0)
    assert len(dvs.emit(start, 1000)) == 0                      # still
    events = dvs.emit(start * np.exp(slope_per_us * 1000), 2000)  # linear rise over 1000..2000
    assert len(dvs.emit(start * np.exp(slope_per_us * 1000), 3000)) == 0
    # level j is met at 1000 + j theta / slope, not spread uniformly
    assert np.array_equal(events["t"], [1250, 1500, 1750, 2000])
    assert np.all(np.diff(events["t"]) >= 0)


def test_timestamps_sorted_and_inside_the_interval_on_a_moving_image():
    rng = np.random.default_rng(0)
    image = rng.uniform(0.05, 1.0, (40, 50))
    dvs = DVS(width=50, height=40, seed=3)
    dvs.emit(image, 0)
    for step, t in enumerate((625, 1250, 1875), start=1):
        events = dvs.emit(np.roll(image, step, axis=1), t)
        assert len(events) > 100
        assert np.all(np.diff(events["t"]) >= 0)
        assert events["t"].min() >= t - 625 and events["t"].max() <= t


def test_a_static_scene_emits_only_noise_at_the_configured_rates():
    leak_hz, shot_hz, seconds = 2.0, 3.0, 20.0
    dvs = DVS(width=50, height=40, threshold_sigma=0.05, leak_rate_hz=leak_hz,
              shot_noise_rate_hz=shot_hz, refractory_us=100, seed=1)
    image = np.random.default_rng(1).uniform(0.1, 1.0, (40, 50))
    events = [dvs.emit(image, int(t)) for t in np.linspace(0, seconds * 1e6, 201)]
    events = np.concatenate(events)
    pixels = 50 * 40
    on, off = int(events["p"].sum()), int((~events["p"]).sum())
    leak_per_pixel_hz = leak_hz * 0.25 / dvs.theta_on  # the nominal threshold over each pixel's
    expected_on = (leak_per_pixel_hz.sum() + shot_hz / 2 * pixels) * seconds
    expected_off = shot_hz / 2 * seconds * pixels
    assert abs(on - expected_on) < 0.05 * expected_on
    assert abs(off - expected_off) < 5 * np.sqrt(expected_off)
    assert dvs.counts["shot_noise"] == pytest.approx(shot_hz * seconds * pixels, rel=0.05)


def test_the_refractory_period_holds():
    theta, refractory = 0.1, 100
    dvs = DVS(width=1, height=1, pos_threshold=theta, neg_threshold=theta, log_eps=1e-9,
              threshold_sigma=0.0, leak_rate_hz=0.0, shot_noise_rate_hz=0.0, refractory_us=refractory)
    start = np.full((1, 1), 0.1)
    dvs.emit(start, 0)
    times = []
    for k in range(1, 5):  # 20.5 thresholds per 1000 us: crossings every ~49 us, too fast
        times.append(dvs.emit(start * np.exp(20.5 * theta * k), 1000 * k)["t"])
    times = np.concatenate(times)
    spacing = 1000 / 20.5
    # a crossing is lost while the pixel is dead; the next one after the dead time fires
    assert np.all(np.diff(times) >= refractory)
    assert np.all(np.diff(times) <= refractory + spacing + 1)
    assert 81 <= dvs.counts["refractory_lost"] + len(times) <= 82  # float32 levels


def test_the_same_seed_gives_the_same_events():
    image = np.random.default_rng(2).uniform(0.05, 1.0, (30, 30))
    runs = []
    for seed in (5, 5, 6):
        dvs = DVS(width=30, height=30, seed=seed, shot_noise_rate_hz=50.0)
        dvs.emit(image, 0)
        runs.append(np.concatenate([dvs.emit(np.roll(image, k, 0), 1000 * k) for k in (1, 2, 3)]))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_bad_frames_and_times_are_clear_errors():
    dvs = DVS(width=8, height=6)
    dvs.emit(np.ones((6, 8)), 100)
    with pytest.raises(ValueError, match="6 x 8"):
        dvs.emit(np.ones((8, 6)), 200)
    with pytest.raises(ValueError, match="finite"):
        dvs.emit(np.full((6, 8), np.nan), 200)
    with pytest.raises(ValueError, match="time must increase"):
        dvs.emit(np.ones((6, 8)), 50)
    with pytest.raises(ValueError, match="float"):
        dvs.emit(np.ones((6, 8), np.uint8), 300)
    with pytest.raises(ValueError, match="threshold"):
        DVS(pos_threshold=-0.1)


def test_a_stack_of_frames_gives_the_events_of_one_call_per_frame():
    # a stack works only on the pixels that can cross somewhere in it: the bound must be exact,
    # mismatch, refractory period and noise included (the leak is left out: a stack folds it
    # into the references once, n calls n times, which rounds differently in float32)
    rng = np.random.default_rng(5)
    texture = np.exp(rng.normal(0.0, 0.6, (40, 60)))
    frames = [np.roll(texture, (k // 3, k % 4), axis=(0, 1))[:30, :50] / texture.max() for k in range(12)]
    frames[6] = frames[5]  # a still sub-frame: only leak and noise
    times = np.cumsum(rng.integers(50, 900, len(frames)))
    params = dict(width=50, height=30, leak_rate_hz=0.0, shot_noise_rate_hz=30.0, refractory_us=300, seed=9)
    one_by_one, stacked = DVS(**params), DVS(**params)
    expected = np.concatenate([one_by_one.emit(f, int(t)) for f, t in zip(frames, times)])
    got = stacked.emit_many(np.array(frames), times)
    assert len(expected) > 500
    assert np.array_equal(got, expected)
    assert np.array_equal(stacked.reference, one_by_one.reference)
    assert stacked.counts == one_by_one.counts
