"""Address filter and event encoding on synthetic event streams."""

import numpy as np
import pytest

from aec_events.address_filter import AddressFilter, in_window, window_bounds
from aec_events.event_windows import count_windows, remap_torsion
from aec_events.events import make_events
from aec_events.geometry import PRINCIPAL_POINT
from aec_events.messages import EventPacket, SaccadeMarker
from emulator import project

TARGET_L, TARGET_R = (80.0, 60.0), (70.0, 62.0)


def packet(eye, t, x, y):
    t = np.broadcast_to(np.asarray(t), np.shape(x))
    return EventPacket(eye, int(np.min(t)), int(np.max(t)) + 1, make_events(t, x, y, True))


def plan(t=0, k=0):
    return SaccadeMarker("plan", t, k, TARGET_L, TARGET_R)


def test_events_are_routed_by_window_and_phase():
    f = AddressFilter()
    pp = np.array(PRINCIPAL_POINT)
    f.on_marker(plan())
    # pre phase: 3 events at the left target, 2 at the fovea (not a pre window), 1 far away
    f.on_events(packet("left", [1, 2, 3, 4, 5, 6], [80, 81, 79, 172, 173, 300], [60, 61, 59, 129, 130, 250]))
    f.on_events(packet("right", [1, 2], [70, 71], [62, 63]))
    f.on_marker(SaccadeMarker("onset", 10, 0))
    f.on_events(packet("left", np.arange(11, 61), np.full(50, 80), np.full(50, 60)))
    f.on_events(packet("right", np.arange(11, 31), np.full(20, 172), np.full(20, 129)))
    f.on_marker(SaccadeMarker("offset", 70, 0))
    f.on_events(packet("left", [71, 72, 73], [172, 173, 20], [129, 130, 20]))
    f.on_events(packet("right", [71], [172], [129]))
    got = f.fixation_events()
    assert np.array_equal(got.pre_left["x"], [80, 81, 79]) and len(got.pre_right) == 2
    assert np.array_equal(got.post_left["x"], [172, 173]) and len(got.post_right) == 1
    assert np.all(np.abs(got.post_left["x"] - pp[0]) <= 71)
    assert f.dropped["suppressed"] == 70
    assert f.dropped["outside_windows"] == 3 + 1  # fovea + far during pre, far during post
    assert got.target_left_px == TARGET_L and got.fixation == 0
    # the next plan opens new pre buffers, the post buffers wait for the next offset
    f.on_marker(plan(t=80, k=1))
    assert len(f.fixation_events().pre_left) == 0 and len(f.fixation_events().post_left) == 2


@pytest.mark.parametrize("centre", [(172.5, 129.5), (80.0, 60.0), (80.25, 59.75), (-3.5, 300.0), (100.3, 0.1)])
@pytest.mark.parametrize("size", [142.0, 143.0])
def test_window_bounds_select_the_addresses_within_the_square(centre, size):
    # integer compares against bounds made once per packet select what |x - c| <= size / 2 does:
    # every sensor address, centres on, between and off the pixel grid, windows even and odd
    ys, xs = np.mgrid[0:260, 0:346]
    events = make_events(np.zeros(xs.size, np.int64), xs.ravel(), ys.ravel(), True)
    square = (np.abs(xs.ravel() - centre[0]) <= size / 2) & (np.abs(ys.ravel() - centre[1]) <= size / 2)
    assert square.any() and not square.all()
    assert np.array_equal(in_window(events, window_bounds(centre, size)), square)
    x_lo, x_hi, y_lo, y_hi = window_bounds(centre, size)
    assert all(isinstance(b, int) for b in (x_lo, x_hi, y_lo, y_hi))


def test_bad_input_is_dropped_and_counted_never_raised():
    f = AddressFilter()
    f.on_events(packet("left", [1], [10], [10]))            # before any plan
    assert f.dropped["before_first_plan"] == 1
    f.on_marker(SaccadeMarker("onset", 5, 0))                # onset without a plan
    f.on_marker(SaccadeMarker("offset", 5, 0))
    assert f.dropped["marker_out_of_order"] == 2 and f.state == "idle"
    assert not f.on_marker(SaccadeMarker("plan", 6, 0, (np.nan, 1.0), TARGET_R))
    assert f.dropped["bad_marker"] == 1
    f.on_marker(plan(t=10))
    f.on_events(packet("left", [20, 21, 22], [80, 400, 81], [60, 60, 300]))  # two off the sensor
    assert f.dropped["outside_sensor"] == 2
    f.on_events(packet("left", [15, 30], [80, 80], [60, 60]))  # 15 < 22: back in time
    assert f.dropped["time_backwards"] == 1
    f.on_marker(SaccadeMarker("plan", 5, 1, TARGET_L, TARGET_R))  # marker time backwards
    assert f.dropped["marker_time_backwards"] == 1
    f.on_events(EventPacket("middle", 0, 1, make_events([40], [1], [1], True)))
    assert f.dropped["unknown_eye"] == 1
    assert len(f.fixation_events().pre_left) == 2


def test_buffers_have_a_fixed_capacity_and_count_overflow():
    f = AddressFilter(capacity=5)
    f.on_marker(plan())
    f.on_events(packet("left", np.arange(1, 9), np.full(8, 80), np.full(8, 60)))
    assert len(f.fixation_events().pre_left) == 5
    assert f.overflow == 3 and f.counts()["overflow"] == 3


def test_remap_agrees_with_the_renderer_and_inverts_to_a_neighbour():
    point = np.array([[0.08, -0.05, 0.7]])
    for torsion in (-7.0, 3.0, 12.0):
        before = project(point, 5, 3, 6)[0][0]
        after = project(point, 5, 3, 6, cycloversion_deg=torsion)[0][0]
        assert np.allclose(remap_torsion(*before, torsion), after, atol=1e-9)
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 346, 2000), rng.integers(0, 260, 2000)
    for a in (0.7, 5.0, -11.0):
        xr, yr = (np.rint(v) for v in remap_torsion(x, y, a))  # an address is an integer
        xb, yb = remap_torsion(xr, yr, -a)
        assert np.all(np.hypot(np.rint(xb) - x, np.rint(yb) - y) <= np.sqrt(2))


def test_count_windows_follow_the_target_under_torsion():
    target = (100.0, 80.0)
    events = make_events([1, 2, 3], [100, 100, 110], [80, 80, 80], [True, False, True])
    windows = count_windows(events, target, [0.0, 10.0, -10.0], interpolation="nearest")
    assert windows.shape == (3, 110, 110)
    c = 54  # the window's centre pixel: (110 - 1) / 2 rounded down
    for w in windows:
        assert w.sum() == 3
        assert w[c:c + 2, c:c + 2].sum() == 2  # both events at the target stay at the centre
    # the event 10 px to the right of the target turns with the eye: up for positive torsion
    ys, xs = np.nonzero(windows[1] == 1)
    dx, dy = xs[0] - 54.5, ys[0] - 54.5
    assert dy == pytest.approx(-10 * np.sin(np.radians(10)), abs=0.75)
    assert dx == pytest.approx(10 * np.cos(np.radians(10)), abs=0.75)


def splat(events, centre, torsions, window=110):
    """Reference for bilinear counting: each remapped event shared among its four pixels."""
    out = np.zeros((len(torsions), window + 2, window + 2))
    half = (window - 1) / 2
    for i, a in enumerate(torsions):
        xr, yr = remap_torsion(events["x"], events["y"], a)
        cx, cy = remap_torsion(centre[0], centre[1], a)
        col, row = xr - (cx - half), yr - (cy - half)
        c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
        fc, fr = col - c0, row - r0
        inside = (c0 >= -1) & (c0 < window) & (r0 >= -1) & (r0 < window)
        for dc, dr, w in ((0, 0, (1 - fc) * (1 - fr)), (1, 0, fc * (1 - fr)), (0, 1, (1 - fc) * fr), (1, 1, fc * fr)):
            np.add.at(out[i], (r0[inside] + dr + 1, c0[inside] + dc + 1), w[inside])
    return out[:, 1:-1, 1:-1]


def test_bilinear_windows_share_each_event_among_its_pixels():
    rng = np.random.default_rng(1)
    # a smooth blob of events, as a fixational circle over a texture gives
    n = 20_000
    x = np.clip(rng.normal(172, 25, n), 0, 345).astype(int)
    y = np.clip(rng.normal(130, 20, n), 0, 259).astype(int)
    events = make_events(np.arange(n), x, y, rng.random(n) < 0.5)
    for centre in (PRINCIPAL_POINT, (150.3, 120.7)):
        torsions = [0.0, 4.5, -9.0]
        warped = count_windows(events, centre, torsions, interpolation="bilinear")
        reference = splat(events, centre, torsions)
        assert np.corrcoef(warped.ravel(), reference.ravel())[0, 1] > 0.999
        assert warped.sum() == pytest.approx(reference.sum(), rel=1e-3)


def test_smooth_windows_are_equally_sharp_at_every_torsion():
    # bilinear counts are sharpest where window pixels fall on sensor pixels (zero torsion of
    # the fovea), a reward peak the learner follows; smoothed counts are not
    rng = np.random.default_rng(2)
    n = 60_000
    events = make_events(np.arange(n), rng.integers(100, 250, n), rng.integers(60, 200, n), rng.random(n) < 0.5)
    torsions = [0.0, 0.3, 1.0, 5.0, -7.5]
    bilinear = [w.var() for w in count_windows(events, PRINCIPAL_POINT, torsions, interpolation="bilinear")]
    smooth = count_windows(events, PRINCIPAL_POINT, torsions, interpolation="smooth")
    assert bilinear[0] > 1.5 * max(bilinear[1:])
    variances = [w.var() for w in smooth]
    assert max(variances) / min(variances) < 1.05
    assert all(abs(w.sum() / smooth[0].sum() - 1) < 0.01 for w in smooth)
