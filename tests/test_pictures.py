"""Pictures for the tools people look with: event images, camera info, joint states and TF in
recordings and from the live nodes, read by independent decoders."""

import json
import subprocess
import sys
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

from aec_events.events import EVENT_DTYPE
from aec_events.messages import EventPacket, Joints, TorsionCommand
from aec_events.pictures import (BACKGROUND_RGB, FRAME_PERIOD_US, JOINT_NAMES, OFF_RGB, ON_RGB, EventFrames,
                                 HeadPose, accumulate_events)
from aec_events.recording import RecordedSensor, RecordingReader, RecordingWriter
from helpers import free_endpoint

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"
PICTURE_TOPICS = {"/aec/view/left/image": "sensor_msgs/msg/Image", "/aec/view/right/image": "sensor_msgs/msg/Image",
                  "/aec/view/left/camera_info": "sensor_msgs/msg/CameraInfo",
                  "/aec/view/right/camera_info": "sensor_msgs/msg/CameraInfo",
                  "/aec/view/joint_states": "sensor_msgs/msg/JointState",
                  "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage"}


def painted(events, width, height):
    """The reference drawing, event by event in time order: each pixel the colour of its latest."""
    image = np.empty((height, width, 3), np.uint8)
    image[:] = BACKGROUND_RGB
    for x, y, p in zip(events["x"].tolist(), events["y"].tolist(), events["p"].tolist()):
        image[y, x] = ON_RGB if p else OFF_RGB
    return image


def random_events(rng, n, t_end, width=346, height=260):
    events = np.zeros(n, EVENT_DTYPE)
    events["t"] = np.sort(rng.integers(0, t_end, n))
    events["x"], events["y"] = rng.integers(0, 20, n), rng.integers(0, 10, n)  # many per pixel
    events["x"][: n // 2] = rng.integers(0, width, n // 2)
    events["y"][: n // 2] = rng.integers(0, height, n // 2)
    events["p"] = rng.random(n) < 0.5
    return events


def test_an_image_shows_each_pixels_latest_event():
    events = random_events(np.random.default_rng(0), 3000, 10_000)
    image = accumulate_events(events, 346, 260)
    assert np.array_equal(image, painted(events, 346, 260))
    assert {tuple(c) for c in image.reshape(-1, 3)} == {BACKGROUND_RGB, ON_RGB, OFF_RGB}


def test_images_cut_the_stream_at_frame_periods_however_it_is_packeted():
    rng = np.random.default_rng(1)
    events = random_events(rng, 5000, 5 * FRAME_PERIOD_US)
    silence = 10 * FRAME_PERIOD_US  # then a long silence, then events again
    late = random_events(rng, 200, FRAME_PERIOD_US)
    late["t"] += 5 * FRAME_PERIOD_US + silence

    def images(cuts):
        frames, out, start = EventFrames(), [], 0
        stream = np.concatenate([events, late])
        for end_us in cuts:
            inside = stream[(stream["t"] >= start) & (stream["t"] < end_us)]
            out += frames.take(EventPacket("left", start, end_us, inside))
            start = end_us
        return out + frames.flush()

    end = int(late["t"][-1]) + 1
    fine = images(np.r_[np.arange(1, 6) * FRAME_PERIOD_US * 0.37, 5 * FRAME_PERIOD_US, end].astype(int))
    coarse = images([7 * FRAME_PERIOD_US, 5 * FRAME_PERIOD_US + silence, end])
    assert [type(m).__name__ for m in fine[:1]] == ["CameraModel"]
    fine, coarse = fine[1:], coarse[1:]
    assert [m.t_us for m in fine] == [m.t_us for m in coarse]
    assert all(np.array_equal(a.rgb, b.rgb) for a, b in zip(fine, coarse))
    # one image per period with events, one dark one after them, none for the rest of the silence
    periods = [k * FRAME_PERIOD_US for k in range(1, 7)] + [(int(late["t"][0]) // FRAME_PERIOD_US + 1) * FRAME_PERIOD_US]
    assert [m.t_us for m in fine][:7] == periods
    stream = np.concatenate([events, late])
    for image in fine:
        inside = stream[(stream["t"] >= image.t_us - FRAME_PERIOD_US) & (stream["t"] < image.t_us)]
        assert np.array_equal(image.rgb, painted(inside, 346, 260))
    assert not (fine[5].rgb != BACKGROUND_RGB).any()  # the dark one


def rewritten(path, out, **config):
    """A sample recording's messages written again, so that the writer draws their pictures."""
    reader = RecordingReader(path)
    info = {**reader.info, "config": {**reader.info.get("config", {}), **config}}
    with RecordingWriter(out, info) as writer:
        for _, message, _ in reader.messages():
            writer.write(message)
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The two emulated sample recordings with their pictures: the head alone (offset +10 deg)
    and a lock-step run (torsion commands)."""
    folder = tmp_path_factory.mktemp("pictures")
    return (rewritten(RECORDINGS / "emulator_o10.mcap", folder / "emulator.mcap"),
            rewritten(RECORDINGS / "up_lockstep.mcap", folder / "run.mcap"))


def decoded(path):
    """(schema, topic, log time, message) of every record, by mcap-ros2-support's decoder (which
    reads the schemas in the file; not our codec)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(schema, channel.topic, message.log_time, msg)
                for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False)]


def test_a_recording_opens_with_standard_image_camera_info_joint_state_and_tf_channels(recorded):
    import evt3
    from rosbags.typesys import Stores, get_typestore
    emulator, _ = recorded
    records = decoded(emulator)
    topics = {topic: schema for schema, topic, _, _ in records}
    assert {t: topics[t].name for t in PICTURE_TOPICS} == PICTURE_TOPICS
    standard = get_typestore(Stores.ROS2_JAZZY)  # the definitions as ROS 2 ships them
    for topic, typename in PICTURE_TOPICS.items():
        assert topics[topic].encoding == "ros2msg"
        assert topics[topic].data.decode() == standard.generate_msgdef(typename, ros_version=2)[0]
    assert [t for _, _, t, _ in records] == sorted(t for _, _, t, _ in records)  # file order is time order

    # every image holds its period's events (decoded by the evt3 package), drawn event by event
    decoders, events = {}, {"left": [], "right": []}
    for _, topic, _, msg in records:
        if topic.endswith("/events"):
            eye = topic.split("/")[3]
            batch = decoders.setdefault(eye, evt3.Decoder(346, 260)).feed(bytes(msg.events))
            events[eye].append(np.rec.fromarrays([batch.timestamp.astype(np.int64), batch.x, batch.y,
                                                  batch.polarity.astype(bool)], names="t,x,y,p"))
    images = 0
    for _, topic, _, msg in records:
        if topic.endswith("/image"):
            eye = topic.split("/")[3]
            t_us = msg.header.stamp.sec * 1_000_000 + msg.header.stamp.nanosec // 1000
            stream = np.concatenate(events[eye])
            inside = stream[(stream["t"] >= t_us - FRAME_PERIOD_US) & (stream["t"] < t_us)]
            assert (msg.encoding, msg.step, msg.header.frame_id) == ("rgb8", 3 * 346, f"{eye}_camera_optical_frame")
            if images < 8:  # the reference draws in Python, event by event
                assert np.array_equal(np.frombuffer(bytes(msg.data), np.uint8).reshape(260, 346, 3),
                                      painted(inside, 346, 260))
            images += 1
    assert images >= 2 * (np.concatenate(events["left"])["t"][-1] // FRAME_PERIOD_US) // 2

    infos = [(topic, msg) for _, topic, _, msg in records if topic.endswith("camera_info")]
    assert sorted(topic for topic, _ in infos) == ["/aec/view/left/camera_info", "/aec/view/right/camera_info"]
    for topic, msg in infos:  # latched: one per eye, the emulated DAVIS346
        assert (msg.width, msg.height, msg.distortion_model) == (346, 260, "plumb_bob")
        assert np.allclose(msg.k, [114.5, 0, 172.5, 0, 114.5, 129.5, 0, 0, 1])
        assert np.allclose(msg.p, [114.5, 0, 172.5, 0, 0, 114.5, 129.5, 0, 0, 0, 1, 0])

    statics = [msg for _, topic, _, msg in records if topic == "/tf_static"]
    assert len(statics) == 1
    right = next(t for t in statics[0].transforms if t.child_frame_id == "right_camera_optical_frame")
    assert right.header.frame_id == "right_eye"  # rolled by the camera offset, +10 deg about z
    assert np.allclose([right.transform.rotation.z, right.transform.rotation.w],
                       [np.sin(np.radians(5)), np.cos(np.radians(5))])


def test_rerun_opens_the_recordings_images(recorded):
    chunk = pytest.importorskip("rerun.chunk", reason="rerun-sdk (pip install -e '.[view]')")
    emulator, _ = recorded
    ours = {msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec: bytes(msg.data)
            for _, topic, _, msg in decoded(emulator) if topic == "/aec/view/left/image"}
    theirs = {}
    for part in chunk.McapReader(emulator, timeline_type="duration_ns",
                                 include_topic_regex=["/aec/view/left/image"]).stream():
        batch = part.to_record_batch()
        if "Image:buffer" in batch.schema.names:  # Rerun's own ROS 2 image decoder
            for stamp, buffer, shape in zip(batch.column("ros2_timestamp").to_pylist(),
                                            batch.column("Image:buffer").to_pylist(),
                                            batch.column("Image:format").to_pylist()):
                assert (shape[0]["width"], shape[0]["height"]) == (346, 260)
                theirs[stamp // timedelta(microseconds=1) * 1000] = bytes(buffer[0])
    assert theirs == ours


def test_joint_states_and_tf_follow_the_gaze_and_the_torsion_applied(recorded):
    from scipy.spatial.transform import Rotation
    _, run = recorded
    gaze = torsion = None
    states = 0
    for _, topic, _, msg in decoded(run):
        if topic == "/aec/sensor/joints":
            gaze = msg
        elif topic == "/aec/controller/torsion":
            torsion = msg
        elif topic == "/aec/view/joint_states":
            assert tuple(msg.name) == JOINT_NAMES
            version, tilt, vergence = gaze.version_deg, gaze.tilt_deg, gaze.vergence_deg
            left, right = (torsion.left_deg, torsion.right_deg) if torsion else (0.0, 0.0)
            expected = [version, tilt, vergence, version + vergence / 2, version - vergence / 2,
                        (left + right) / 2, right - left, left, right]
            assert np.allclose(msg.position, np.radians(expected))
            states += 1
        elif topic == "/tf":
            frames = {t.child_frame_id: t for t in msg.transforms}
            eye = frames["left_eye"]
            assert eye.header.frame_id == "head"
            assert np.allclose([eye.transform.translation.x, eye.transform.translation.y], [0, 0.034])
            q = eye.transform.rotation
            pan, t = np.radians(gaze.version_deg + gaze.vergence_deg / 2), np.radians(gaze.tilt_deg)
            # the optical axis in REP 103's head frame (x forward, y left, z up)
            axis = Rotation.from_quat([q.x, q.y, q.z, q.w]).apply([0, 0, 1])
            assert np.allclose(axis, [np.cos(t) * np.cos(pan), -np.sin(pan), np.sin(t) * np.cos(pan)])
            roll = frames["right_eye_torsion_frame"].transform.rotation
            applied = torsion.right_deg if torsion else 0.0
            assert np.isclose(2 * np.degrees(np.arctan2(roll.z, roll.w)), applied)
    assert torsion is not None and states == 4 + 20  # at each of the 4 joints and 20 commands


def test_recordings_without_pictures_still_read_and_with_them_replay_the_same_sensor(recorded):
    emulator, _ = recorded
    old = RecordingReader(RECORDINGS / "emulator_o10.mcap")
    assert not {k for k in old.channels() if k.startswith("aec/view")}
    before, after = RecordedSensor(RECORDINGS / "emulator_o10.mcap", loop=False), RecordedSensor(emulator, loop=False)
    for _ in range(3):
        a, b = before.next_fixation(), after.next_fixation()
        assert len(a.messages) == len(b.messages) and a.post_commanded == b.post_commanded
    # our reader decodes the pictures too
    kinds = {type(m).__name__ for _, m, _ in RecordingReader(emulator).messages()}
    assert {"EventImage", "CameraModel", "HeadJointState", "EyeTransforms"} <= kinds


def test_a_head_pose_needs_a_gaze_and_checks_its_geometry():
    pose = HeadPose()
    assert pose.take(TorsionCommand(0, 0, 1.0, 2.0)) == []
    first = pose.take(Joints(10, 1.0, 2.0, 5.0, 0, "pre"))
    assert [type(m).__name__ for m in first] == ["EyeTransforms", "HeadJointState", "EyeTransforms"]
    assert first[0].static and not first[2].static
    assert np.isclose(first[1].positions_rad[JOINT_NAMES.index("eyes_cyclovergence")], np.radians(2.0))
    with pytest.raises(ValueError, match="baseline"):
        HeadPose(baseline_m=0.0)


def test_the_live_nodes_publish_pictures_with_images(tmp_path):
    """up --images: the sensor's images and camera info, the controller's joint states and TF,
    as a ROS 2 tool subscribed over zenoh receives them (decoded by rosbags' standard types)."""
    from rosbags.typesys import Stores, get_typestore
    from aec_events.transport import open_session
    standard = get_typestore(Stores.ROS2_JAZZY)
    endpoint = free_endpoint()
    got = {}
    up = subprocess.Popen([sys.executable, "-m", "aec_events.cli", "up", "--iterations", "20", "--subspaces", "16",
                           "--threads", "1", "--out", str(tmp_path / "up"), "--listen", endpoint, "--images"],
                          stdout=subprocess.DEVNULL, stderr=open(tmp_path / "up.err", "w"))
    try:
        session = open_session(connect=[endpoint], mode="client", connect_timeout_s=60)  # up's router

        def take(sample):
            key = str(sample.key_expr)
            got.setdefault(key, []).append(standard.deserialize_cdr(sample.payload.to_bytes(), str(sample.encoding)))
        subscribers = [session.declare_subscriber(key, take) for key in ("aec/view/**", "tf", "tf_static")]
        assert up.wait(timeout=180) == 0, (tmp_path / "up.err").read_text()[-2000:]
        for subscriber in subscribers:
            subscriber.undeclare()
        session.close()
    finally:
        if up.poll() is None:
            up.kill()
    assert set(got) >= {"aec/view/left/image", "aec/view/right/image", "aec/view/left/camera_info",
                        "aec/view/joint_states", "tf", "tf_static"}
    assert len(got["aec/view/left/camera_info"]) == len(got["aec/view/left/image"])  # one with each image
    image = got["aec/view/left/image"][0]
    assert image.encoding == "rgb8" and (np.asarray(image.data).reshape(-1, 3) != BACKGROUND_RGB).any()
    commanded = [s.position[JOINT_NAMES.index("eyes_cyclovergence")] for s in got["aec/view/joint_states"]]
    assert len(set(commanded)) > 2  # the torsion the controller applies, sample by sample
    assert json.loads((tmp_path / "up" / "config.json").read_text())["iterations"] == 20

