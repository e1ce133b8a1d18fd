import numpy as np
import pytest

import emulator
from aec_events.geometry import PRINCIPAL_POINT, fixation_angles
from helpers import centroid, dot_scene


@pytest.mark.parametrize("angles", [(0, 0, 4, 0, 0, 0), (12, -8, 6, 2, -3, 0), (-15, 10, 9, -1, 4, 10)])
def test_project_agrees_with_renderer(angles):
    scene, point = dot_scene()
    P, T, V, cs, cg, o = angles
    uv_l, uv_r = emulator.project(point, P, T, V, cs, cg, o)
    (R_l, c_l), (R_r, c_r) = emulator.eye_poses(emulator.Gaze(P, T, V), cs, cg, o)
    for uv, R, c in ((uv_l, R_l, c_l), (uv_r, R_r, c_r)):
        image = emulator.render(scene, R, c)
        image = np.where(np.hypot(*(np.mgrid[:260, :346][::-1] - uv[:, None, None])) < 12, image, 0)
        assert np.linalg.norm(centroid(image) - uv) < 0.25


def test_fixated_point_projects_to_the_principal_point():
    point = np.array([0.12, -0.05, 0.7])
    P, T, V = (float(a) for a in fixation_angles(point))
    uv_l, uv_r = emulator.project(point, P, T, V, cycloversion_deg=3.0, cyclovergence_deg=-2.0)
    assert np.allclose(uv_l, PRINCIPAL_POINT, atol=1e-9) and np.allclose(uv_r, PRINCIPAL_POINT, atol=1e-9)


def test_torsion_rotates_the_image_about_the_principal_point():
    point = np.array([0.2, 0.1, 1.0])
    P, T, V = 0.0, 0.0, 0.0
    a, _ = emulator.project(point, P, T, V)
    b, _ = emulator.project(point, P, T, V, cycloversion_deg=10.0)
    ra = a - PRINCIPAL_POINT
    rb = b - PRINCIPAL_POINT
    assert np.isclose(np.linalg.norm(ra), np.linalg.norm(rb))
    angle = np.degrees(np.arctan2(rb[1], rb[0]) - np.arctan2(ra[1], ra[0]))
    assert np.isclose(angle, -10.0)  # the eye turns +10 deg, the image -10 deg


def test_project_rejects_nan_angles():
    with pytest.raises(ValueError, match="finite"):
        emulator.project(np.zeros(3) + 1, np.nan, 0, 0)


def test_texture_folder_without_images(tmp_path):
    (tmp_path / "notes.txt").write_text("not an image")
    with pytest.raises(emulator.TextureError, match="no readable images"):
        emulator.load_textures(tmp_path)


def test_texture_folder_is_read(tmp_path):
    import cv2
    cv2.imwrite(str(tmp_path / "a.png"), (np.random.default_rng(0).random((64, 80)) * 255).astype(np.uint8))
    textures = emulator.load_textures(tmp_path)
    assert len(textures) == 1 and textures[0].shape == (64, 80) and textures[0].dtype == np.float32


def test_schedule_follows_the_protocol():
    textures = [np.random.default_rng(0).random((128, 128)).astype(np.float32)]
    head = emulator.Head(rng=np.random.default_rng(0))
    schedule = emulator.Schedule(textures, head, np.random.default_rng(1), vergence_sampling="depth")
    fixations = [schedule.next_fixation() for _ in range(30)]
    assert [f.scene_changed for f in fixations].count(True) == 3
    for f in fixations:
        assert abs(f.post_commanded.version) <= 25 and abs(f.post_commanded.tilt) <= 25
        # vergence fixates the target
        P, T, V = fixation_angles(f.target_m)
        assert np.allclose([P, T, V], f.post_commanded.as_array())
        assert 0.3 <= f.scene.depth_m <= 1.5
        # the target's pre-saccadic windows lie inside both sensors
        for uv in emulator.project(f.target_m, *f.pre_actual.as_array()):
            assert 55 <= uv[0] <= 345 - 55 and 55 <= uv[1] <= 259 - 55
    for prev, nxt in zip(fixations, fixations[1:]):
        if not nxt.scene_changed:
            assert nxt.pre_commanded == prev.post_commanded


def test_a_disc_saccade_field_makes_saccades_alike_in_pan_and_tilt():
    # the sensor's 4:3 field lets saccades reach farther in pan than in tilt; the disc does not
    textures = [np.random.default_rng(0).random((128, 128)).astype(np.float32)]
    steps = {}
    for field in ("sensor", "disc"):
        schedule = emulator.Schedule(textures, emulator.Head(rng=np.random.default_rng(0)),
                                     np.random.default_rng(1), saccade_field=field)
        fixations = [schedule.next_fixation() for _ in range(300)]
        for f in fixations:
            for uv in emulator.project(f.target_m, *f.pre_actual.as_array()):
                assert 55 <= uv[0] <= 345 - 55 and 55 <= uv[1] <= 259 - 55
                if field == "disc":
                    assert np.hypot(*(uv - np.asarray(PRINCIPAL_POINT))) <= 74.5 + 1e-9
        step = np.array([f.post_commanded.as_array()[:2] - f.pre_commanded.as_array()[:2]
                         for f in fixations if not f.scene_changed])
        steps[field] = step.std(0)
    assert steps["sensor"][0] > 1.15 * steps["sensor"][1]        # pan steps longer than tilt's
    assert abs(steps["disc"][0] / steps["disc"][1] - 1) < 0.1    # alike
    with pytest.raises(ValueError, match="saccade field"):
        emulator.Schedule(textures, emulator.Head(), np.random.default_rng(1), saccade_field="square")


def test_reflected_scenes_come_in_point_reflected_pairs_and_resume():
    textures = [np.random.default_rng(0).random((128, 128)).astype(np.float32)]
    def make():
        return emulator.Schedule(textures, emulator.Head(rng=np.random.default_rng(0)),
                                 np.random.default_rng(1), saccade_field="disc", scene_order="reflected")
    schedule = make()
    fixations = [schedule.next_fixation() for _ in range(40)]
    for first, second in ((fixations[i:i + 10], fixations[i + 10:i + 20]) for i in (0, 20)):
        a, b = first[0].scene, second[0].scene
        assert b.texture_index == a.texture_index and b.depth_m == a.depth_m
        assert (b.origin_u, b.origin_v) == (a.origin_u, a.origin_v)
        assert np.isclose((b.texture_angle_deg - a.texture_angle_deg) % 360, 180)
        reflected = [np.allclose(g.post_commanded.as_array()[:2], -f.post_commanded.as_array()[:2])
                     and np.isclose(g.post_commanded.vergence, f.post_commanded.vergence)
                     for f, g in zip(first, second)]
        # a reflected target out of the gaze's reach is drawn instead, and counted
        assert sum(reflected) >= 8 and sum(reflected) + schedule.reflection_misses >= 10
    # resumes in the middle of a reflected scene (fixations 50-59)
    for _ in range(15):
        schedule.next_fixation()
    state = schedule.state_dict()
    fixations = [schedule.next_fixation() for _ in range(15)]
    resumed = make()
    resumed.load_state_dict(state)
    assert [f.post_actual for f in fixations] == [resumed.next_fixation().post_actual for _ in range(15)]


def test_schedule_is_reproducible_and_resumable():
    textures = [np.random.default_rng(0).random((128, 128)).astype(np.float32)]
    def make():
        return emulator.Schedule(textures, emulator.Head(1.0, rng=np.random.default_rng(5)),
                                 np.random.default_rng(6))
    a, b = make(), make()
    for _ in range(13):
        fa, fb = a.next_fixation(), b.next_fixation()
    assert fa.post_actual == fb.post_actual
    state = a.state_dict()
    c = make()
    c.load_state_dict(state)
    for _ in range(9):
        fa, fc = a.next_fixation(), c.next_fixation()
        assert fa.post_actual == fc.post_actual and np.allclose(fa.target_m, fc.target_m)


def test_motor_noise_moves_actual_not_commanded():
    head = emulator.Head(2.0, rng=np.random.default_rng(0))
    commanded = emulator.Gaze(1.0, 2.0, 3.0)
    actual = np.array([head.actual(commanded).as_array() for _ in range(2000)])
    assert np.allclose(actual.mean(0), commanded.as_array(), atol=0.2)
    assert np.allclose(actual.std(0), 2.0, atol=0.15)


def test_a_runs_motor_noise_moves_the_eyes_off_the_command_once_a_saccade():
    # paper §4.3: the actual pan (version), tilt and vergence drawn from independent Gaussians
    # about the commanded ones, equal sd; the policies' input is the command; torsion exact
    from aec_events.build import build_eyes
    from aec_events.config import TrainConfig
    from aec_events.messages import SaccadeMarker, TorsionCommand

    def deliveries(n=60, **kw):
        head, eyes = build_eyes(TrainConfig(**{"input": "frames", "motor_noise_deg": 2.0, "seed": 1, **kw}))
        return head, [eyes.deliver() for _ in range(n)]
    head, delivered = deliveries()
    commanded = np.array([d.fixation.post_commanded.as_array() for d in delivered])
    actual = np.array([d.fixation.post_actual.as_array() for d in delivered])
    targets = np.array([d.fixation.target_m for d in delivered])
    assert np.allclose(np.stack(fixation_angles(targets), -1), commanded)           # the command fixates
    assert np.array_equal(np.array([d.joints_post.as_array() for d in delivered]), commanded)  # seen
    noise = actual - commanded
    assert np.all(np.abs(noise.mean(0)) < 0.8) and np.allclose(noise.std(0), 2.0, atol=0.5), noise.std(0)
    assert np.abs(np.corrcoef(noise.T) - np.eye(3)).max() < 0.4                      # independent
    for before, after in zip(delivered, delivered[1:]):   # no new draw until the next saccade
        if not after.fixation.scene_changed:
            assert after.fixation.pre_actual == before.fixation.post_actual
    # frames: every torsion sample of a fixation seen from the one actual gaze, with its own torsion
    fixation = delivered[1].fixation
    commands = [TorsionCommand(0, 10 + i, 1.0, 2.0, 0.5, -0.5, 1) for i in range(2)]
    windows = emulator.render_fixation_windows(head, fixation, commands)
    assert np.array_equal(windows[:, 0], windows[:, 1])
    for gaze, same in ((fixation.post_actual, True), (fixation.post_commanded, False)):
        _, (R_r, c_r) = head.poses(gaze, 1.0, 2.0)
        right = emulator.render_window(fixation.scene, R_r, c_r, PRINCIPAL_POINT, 110)
        assert (np.abs(right - windows[3, 0]).max() < 1e-6) == same
    # events: the sensor renders the actual gaze (the plan's target pixel), the joints say the command
    _, eyes = build_eyes(TrainConfig(motor_noise_deg=2.0, seed=1))
    delivery = eyes.deliver()
    plan = next(m for m in delivery.messages if isinstance(m, SaccadeMarker) and m.kind == "plan")
    fixation = delivery.fixation
    at = {which: emulator.project(fixation.target_m, *gaze.as_array())[0]
          for which, gaze in (("actual", fixation.pre_actual), ("commanded", fixation.pre_commanded))}
    assert np.allclose(plan.target_left_px, at["actual"]) and not np.allclose(plan.target_left_px, at["commanded"])
    assert np.array_equal(delivery.joints_pre.as_array(), fixation.pre_commanded.as_array())
    # seeded: the run's seed draws it; no noise, no offset
    assert np.array_equal(actual[:5], [d.fixation.post_actual.as_array() for d in deliveries(5)[1]])
    assert not np.array_equal(actual[:5], [d.fixation.post_actual.as_array() for d in deliveries(5, seed=2)[1]])
    quiet = deliveries(5, motor_noise_deg=0.0)[1]
    assert all(d.fixation.post_actual == d.fixation.post_commanded for d in quiet)


def test_a_turned_texture_renders_as_the_turned_image():
    # --texture-orientation random turns each scene's texture on the plane about the gaze
    # straight ahead; by a quarter turn the image is the aligned one turned (y down: clockwise)
    from emulator import render_window
    from emulator.scene import load_textures, make_scene
    from aec_events.geometry import FOCAL_PX, PRINCIPAL_POINT
    textures = load_textures()
    aligned = make_scene(textures, 0, 0.8, 200.0, 150.0, FOCAL_PX)
    turned = make_scene(textures, 0, 0.8, 200.0, 150.0, FOCAL_PX, texture_angle_deg=90.0)
    view = [render_window(s, np.eye(3), np.zeros(3), PRINCIPAL_POINT, 110) for s in (aligned, turned)]
    assert np.abs(view[1] - np.rot90(view[0], -1)).max() < 1e-6
    assert np.abs(view[1] - view[0]).max() > 0.1


def test_random_texture_orientation_turns_each_scene_and_resumes():
    textures = [np.random.default_rng(0).random((128, 128)).astype(np.float32)]
    def make(orientation):
        return emulator.Schedule(textures, emulator.Head(rng=np.random.default_rng(5)),
                                 np.random.default_rng(6), texture_orientation=orientation)
    aligned, turned = make("aligned"), make("random")
    first = aligned.next_fixation().scene, turned.next_fixation().scene
    # the angle is drawn after the scene's other parameters: the same plane and texture part
    assert first[0].depth_m == first[1].depth_m and first[0].origin_u == first[1].origin_u
    assert first[0].texture_angle_deg == 0.0 and 0.0 < first[1].texture_angle_deg < 360.0
    angles = {turned.next_fixation().scene.texture_angle_deg for _ in range(40)}
    assert len(angles) == 5  # a new angle with each new scene (every 10 saccades): five scenes
    resumed = make("random")
    resumed.load_state_dict(turned.state_dict())
    assert resumed.next_fixation().scene.texture_angle_deg == turned.next_fixation().scene.texture_angle_deg
    with pytest.raises(ValueError, match="texture orientation"):
        make("sideways")


def test_the_emulator_bench_times_each_phase_over_several_scenes():
    from aec_events.bench import bench_emulator
    result = bench_emulator(fixations=2, per_scene=1, sensor={"subframes": 4})
    assert result["scenes"] == 2 and result["subframes"] == 4
    for phase in ("fixation", "saccade"):
        r = result[phase]
        assert r["events_per_frame"] > 0 and r["sensor_seconds_per_wall_second"] > 0
        assert sum(r["dvs_counts"][k] for k in ("on", "off")) > 0


def test_rays_that_miss_the_plane_see_a_uniform_sky():
    # a near plane and an eccentric gaze: the full sensor's far corner looks past the plane's
    # horizon, where OpenCV's border arithmetic would read outside the texture
    import cv2

    from emulator.renderer import _every_ray_meets_the_plane, plane_homography
    from aec_events.geometry import camera_matrix
    texture = np.random.default_rng(0).uniform(0.1, 0.9, (64, 64)).astype(np.float32)
    scene = emulator.make_scene([texture], 0, 0.33, 32.0, 32.0, 114.5)
    head = emulator.Head()
    R, c = head.poses(emulator.Gaze(24.7, 10.9, 9.5), 0.0, 0.0)[0]
    H = plane_homography(scene, R, c, camera_matrix())
    assert not _every_ray_meets_the_plane(H, 346, 260)
    image = emulator.render(scene, R, c)
    assert image.min() >= texture.min() - 1e-6 and image.max() <= texture.max() + 1e-6
    sky = np.isclose(image, texture.mean(), atol=1e-6)
    assert 0 < sky.mean() < 0.5                               # a corner, not the view
    # where the rays meet the plane near the centre it is the plain warp
    warp = cv2.warpPerspective(texture, H, (346, 260), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT_101)
    centre = (slice(100, 160), slice(140, 200))
    assert np.allclose(image[centre], warp[centre], atol=1e-3)
