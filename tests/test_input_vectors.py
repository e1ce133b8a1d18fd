import numpy as np

import emulator
from aec_events.input_vectors import input_vectors, patches, sub_windows
from aec_events.geometry import PRINCIPAL_POINT
from emulator.renderer import project_to_eye
from helpers import centroid, dot_scene


def test_shapes_and_unit_norm(rng):
    pre = rng.random((110, 110))
    post = rng.random((7, 110, 110))
    x = input_vectors(pre, post, pre, post)
    for scale in ("coarse", "fine"):
        assert x[scale].shape == (7, 100, 400) and x[scale].dtype == np.float32
        assert np.allclose(np.linalg.norm(x[scale], axis=-1), 1.0, atol=1e-5)
        # each of the four parts is zero mean
        parts = x[scale].reshape(7, 100, 4, 100)
        assert np.allclose(parts.mean(-1), 0.0, atol=1e-6)


def test_patches_tile_the_sub_window():
    sub = np.arange(55 * 55, dtype=float).reshape(55, 55)
    p = patches(sub)
    assert p.shape == (100, 100)
    assert np.array_equal(p[0].reshape(10, 10), sub[:10, :10])
    assert np.array_equal(p[11].reshape(10, 10), sub[5:15, 5:15])
    assert np.array_equal(p[99].reshape(10, 10), sub[45:55, 45:55])


def test_scales():
    window = np.zeros((110, 110))
    window[27:82, 27:82] = 1.0
    s = sub_windows(window)
    assert s["fine"].shape == s["coarse"].shape == (55, 55)
    assert s["fine"].min() == 1.0
    assert np.isclose(s["coarse"].mean(), 55 * 55 / 110 ** 2, atol=0.01)


def test_flat_parts_are_zero_not_nan(rng):
    flat = np.full((110, 110), 0.5)
    live = rng.random((110, 110))
    x = input_vectors(flat, live, flat, live)["fine"]
    assert np.isfinite(x).all()
    assert np.allclose(x[..., :100], 0) and np.allclose(x[..., 200:300], 0)
    assert np.allclose(np.linalg.norm(x, axis=-1), 1.0, atol=1e-5)
    assert np.all(input_vectors(flat, flat, flat, flat)["coarse"] == 0)


def test_windows_land_where_project_says_the_target_is():
    scene, target = dot_scene()
    gaze = emulator.Gaze(-6.0, 5.0, 5.0)
    (R_l, c_l), (R_r, c_r) = emulator.eye_poses(gaze, 1.5, -2.0, 7.0)
    uv_l, uv_r = emulator.project(target, *gaze.as_array(), 1.5, -2.0, 7.0)
    for uv, R, c in ((uv_l, R_l, c_l), (uv_r, R_r, c_r)):
        assert np.allclose(project_to_eye(target, R, c), uv)
        window = emulator.render_window(scene, R, c, uv, 110)
        assert np.linalg.norm(centroid(window) - (54.5, 54.5)) < 0.25
    # the post-saccadic window is foveal: fixating the target puts it at the window centre
    from aec_events.geometry import fixation_angles
    P, T, V = (float(a) for a in fixation_angles(target))
    (R_l, c_l), _ = emulator.eye_poses(emulator.Gaze(P, T, V), 2.0, 1.0)
    window = emulator.render_window(scene, R_l, c_l, PRINCIPAL_POINT, 110)
    assert np.linalg.norm(centroid(window) - (54.5, 54.5)) < 0.25
