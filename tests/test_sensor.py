"""The event-camera head: eye movements, markers and the event stream of a fixation."""

import numpy as np
import pytest

from aec_events.geometry import FOCAL_PX, PRINCIPAL_POINT
from aec_events.messages import EventPacket, Joints, SaccadeMarker
from emulator import Gaze, Head, Schedule, load_textures, project
from emulator.eye_movements import fixational_offsets_deg, saccade_duration_us, saccade_path
from emulator.sensor import EventSensor, SensorConfig


@pytest.fixture(scope="module")
def textures():
    return load_textures()[:2]


def test_fixational_motion_is_a_closed_circle_of_two_pixels():
    offsets = fixational_offsets_deg(2.0, 16)
    point = np.array([[0.0, 0.0, 1.0]])
    pixels = np.array([project(point, *o, 0.0)[0][0] for o in offsets])
    assert np.allclose(pixels[0], pixels[-1])
    radius = np.hypot(*(pixels - pixels.mean(0)).T)
    assert np.allclose(radius[:-1], 2.0, atol=0.15)  # about 2 px: the eye turns, the image is not a plane shift
    steps = np.hypot(*np.diff(pixels, axis=0).T)
    assert steps.max() < 1.0  # 2 pi 2 / 16 = 0.79 px per sub-frame


def test_the_fixational_circle_moves_at_a_microsaccades_speed():
    # 1 deg of radius around in one slice: 10-100 deg/s is the range of microsaccades; the 10 ms
    # slice of earlier releases made 628 deg/s, faster than a large saccade's peak
    config = SensorConfig()
    offsets = fixational_offsets_deg(config.fixational_radius_px, config.subframes)
    path_deg = np.hypot(*np.diff(offsets, axis=0).T).sum()
    speed_deg_s = path_deg / (config.slice_us * 1e-6)
    assert 10 <= speed_deg_s <= 100


def test_saccades_follow_the_main_sequence_and_no_pixel_jumps_more_than_one():
    assert saccade_duration_us(10) == 43_000 and saccade_duration_us(0) == 21_000
    start, end = Gaze(-10.0, 5.0, 6.0), Gaze(12.0, -8.0, 4.0)
    extent = 100.0
    gazes, times = saccade_path(start, end, max_step_px=1.0, extent_px=extent)
    assert np.allclose(gazes[0], start.as_array()) and np.allclose(gazes[-1], end.as_array())
    assert times[0] == 0 and np.all(np.diff(times) > 0)
    # points seen at the corners and the centre of the emulated region, on a far plane
    corners = np.array([[u, v] for u in (-extent, 0, extent) for v in (-extent, 0, extent)]) / np.sqrt(2)
    rays = np.c_[corners / FOCAL_PX, np.ones(len(corners))]
    for a, b in zip(gazes[:-1], gazes[1:]):
        # where the scene point under pixel p at gaze a is seen at gaze b, for the left eye
        from aec_events.geometry import eye_pans, eye_rotation
        Ra = eye_rotation(a[1], eye_pans(a[0], a[2])[0])
        Rb = eye_rotation(b[1], eye_pans(b[0], b[2])[0])
        dirs = rays @ Ra.T
        cam = dirs @ Rb
        moved = cam[:, :2] / cam[:, 2:] * FOCAL_PX
        assert np.max(np.hypot(*(moved - corners).T)) <= 1.0 + 1e-6


def test_a_fixation_streams_markers_and_events_in_order(textures):
    head = Head(offset_deg=5.0)
    schedule = Schedule(textures, head, np.random.default_rng(0))
    sensor = EventSensor(head, SensorConfig(saccade="emulate"), seed=0)
    for _ in range(2):
        fixation = schedule.next_fixation()
        messages = sensor.fixation_stream(fixation)
        kinds = [m.kind if isinstance(m, SaccadeMarker) else type(m).__name__ for m in messages]
        assert kinds == ["Joints", "plan", "EventPacket", "EventPacket", "onset", "EventPacket",
                         "EventPacket", "offset", "Joints", "EventPacket", "EventPacket"]
        plan = messages[1]
        uv_l, uv_r = project(fixation.target_m, *fixation.pre_actual.as_array(), offset_deg=5.0)
        assert np.allclose(plan.target_left_px, uv_l) and np.allclose(plan.target_right_px, uv_r)
        stamps = [m.t_us for m in messages if not isinstance(m, EventPacket)]
        assert stamps == sorted(stamps)
        onset, offset = messages[4].t_us, messages[7].t_us
        for m in messages:
            if isinstance(m, EventPacket) and len(m.events):
                assert np.all(np.diff(m.events["t"]) >= 0)
                assert m.t_start_us <= m.events["t"].min() and m.events["t"].max() <= m.t_end_us
        pre, saccade, post = messages[2], messages[5], messages[9]
        assert pre.t_end_us <= onset and saccade.t_start_us >= onset and saccade.t_end_us <= offset
        assert post.t_start_us >= offset
        # pre events around the target, post events around the fovea
        assert np.all(np.abs(pre.events["x"] - plan.target_left_px[0]) <= 72)
        assert np.all(np.abs(post.events["x"] - PRINCIPAL_POINT[0]) <= 72)
        assert len(pre.events) > 1000 and len(post.events) > 1000
        assert isinstance(messages[8], Joints)
        assert np.allclose(messages[8].as_array(), fixation.post_commanded.as_array())


def test_the_same_seed_gives_the_same_stream(textures):
    streams = []
    for seed in (3, 3):
        head = Head()
        schedule = Schedule(textures, head, np.random.default_rng(1))
        sensor = EventSensor(head, SensorConfig(), seed=seed)
        streams.append(sensor.fixation_stream(schedule.next_fixation()))
    for a, b in zip(*streams):
        if isinstance(a, EventPacket):
            assert np.array_equal(a.events, b.events)
        else:
            assert a == b
