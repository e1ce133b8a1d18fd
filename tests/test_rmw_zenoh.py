"""rmw_zenoh's format (ROS 2 Jazzy and later over zenoh): the keys, tokens, attachments and type
hashes against the examples rmw_zenoh publishes, and live: plain zenoh sessions doing what a ROS 2
node on rmw_zenoh does (no ROS installation here)."""

import json
import re
import struct
import subprocess
import sys
import time
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest
import xxhash
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from zenoh.ext import Int64, z_serialize

from aec_events.ros_zenoh import (LOSSLESS, SUBSCRIPTION, PUBLISHER, TRANSIENT_LOCAL, Attachment, Qos,
                                  RmwFormatError, RosNode, entity_token, gid, node_token, split_topic_key,
                                  topic_key, type_hash)
from aec_events.transport import open_session

from helpers import free_endpoint, wait_for

ROOT = Path(__file__).resolve().parents[1]
MSG_DIR = ROOT / "aec_events" / "msg"

# rmw_zenoh's docs/design.md, "Topic and Service name mapping to Zenoh key expressions" and
# "Graph Cache": the demo_nodes_cpp talker and listener on chatter, ROS_DOMAIN_ID=2
STRING = "std_msgs/msg/String"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
LISTENER, TALKER = "aac3178e146ba6f1fc6e6a4085e77f21", "8b20917502ee955ac4476e0266340d5c"
CHATTER_KEY = f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
LISTENER_NODE = f"@ros2_lv/2/{LISTENER}/0/0/NN/%/%/listener"
LISTENER_SUB = f"@ros2_lv/2/{LISTENER}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
TALKER_PUB = f"@ros2_lv/2/{TALKER}/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"

# upstream's definition (ros-event-camera/event_camera_msgs, msg_ros2/EventPacket.msg), written
# out here so that the subscriber below does not read ours
UPSTREAM_EVENT_PACKET = """std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
"""


def ros_typestore():
    """A ROS 2 Jazzy subscriber's types: the standard ones, upstream's EventPacket and aec_msgs
    from the interface package's .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = get_types_from_msg(UPSTREAM_EVENT_PACKET, "event_camera_msgs/msg/EventPacket")
    for name in ("Gaze", "SaccadeMarker", "TorsionCommand", "Reward"):
        types.update(get_types_from_msg((MSG_DIR / f"{name}.msg").read_text(), f"aec_msgs/msg/{name}"))
    store.register(types)
    return store


def xxh3_gid(token: str) -> bytes:
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


# --- the format, against the published examples -----------------------------------------------
def test_type_hashes_are_the_ones_rosidl_gives():
    assert type_hash(STRING) == STRING_HASH
    # what rmw_zenoh announces on a Jazzy system for /rosout, /tf and /joint_states: nested
    # types, sequences of them, strings, arrays, constants (which the hash leaves out)
    assert type_hash("rcl_interfaces/msg/Log") == "RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac"
    assert type_hash("tf2_msgs/msg/TFMessage") == "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    assert type_hash("sensor_msgs/msg/JointState") == "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    # upstream's EventPacket by the same algorithm, from our copy of its definition: an edit of
    # msg/EventPacket.msg that changed it would cut every ROS 2 subscriber off
    assert type_hash("event_camera_msgs/msg/EventPacket") == ros_typestore().hash_rihs01("event_camera_msgs/msg/EventPacket")
    assert type_hash("event_camera_msgs/msg/EventPacket") == "RIHS01_d6fa176260b1f37e5a40845305315e150a0f18191241eb64f407442aa29844aa"


def test_topic_keys_are_rmw_zenohs():
    assert topic_key(0, "chatter", STRING) == CHATTER_KEY
    assert topic_key(0, "/robot1/chatter", STRING) == f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert split_topic_key(CHATTER_KEY) == (0, "/chatter", STRING, STRING_HASH)
    key = topic_key(7, "aec/sensor/left/events", "event_camera_msgs/msg/EventPacket")
    assert key == ("7/aec/sensor/left/events/event_camera_msgs::msg::dds_::EventPacket_/"
                   "RIHS01_d6fa176260b1f37e5a40845305315e150a0f18191241eb64f407442aa29844aa")
    for bad, says in (("0/chatter", "<domain>/<topic>/<type>/<hash>"),
                      (f"\u00b9/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}", "<domain>"),  # found by the fuzz
                      (f"0/chatter/std_msgs/msg/String/{STRING_HASH}", "DDS message type name"),
                      ("0/chatter/std_msgs::msg::dds_::String_/RIHS01_00", "RIHS01 type hash")):
        with pytest.raises(RmwFormatError, match=says) as error:
            split_topic_key(bad)
        assert error.value.reason == "wrong_type"


def test_liveliness_tokens_are_rmw_zenohs():
    assert node_token(2, LISTENER, 0, "listener") == LISTENER_NODE
    assert entity_token(2, LISTENER, 0, 10, SUBSCRIPTION, "listener", "/chatter", STRING, Qos(depth=10)) == LISTENER_SUB
    assert entity_token(2, TALKER, 0, 10, PUBLISHER, "talker", "chatter", STRING, Qos(depth=7)) == TALKER_PUB
    # rcl's /rosout publisher (KEEP_LAST 1000, RELIABLE, TRANSIENT_LOCAL, a lifespan of 10 s)
    assert Qos(durability=TRANSIENT_LOCAL, depth=1000, lifespan=(10, 0)).keyexpr() == ":1:,1000:,:10,0:,,"
    assert Qos().keyexpr() == "::,:,:,:,,"
    assert LOSSLESS.keyexpr() == "::2,:,:,:,,"   # ours: RELIABLE, KEEP_ALL
    assert node_token(0, LISTENER, 0, "sensor", "/aec").endswith("/0/0/NN/%/%aec/sensor")


def test_attachments_are_rmw_zenohs_33_bytes():
    attachment = Attachment(1, 1_700_000_000_123_456_789, bytes(range(16)))
    # int64 LE sequence number, int64 LE source time (ns), the gid's length, the gid
    expected = bytes.fromhex("0100000000000000" "15cd853dfe9c9717" "10" "000102030405060708090a0b0c0d0e0f")
    assert attachment.encode() == expected
    # rmw_zenoh writes it with zenoh's serializer (int64, int64, a 16-byte array)
    assert z_serialize((Int64(1), Int64(1_700_000_000_123_456_789), bytes(range(16)))).to_bytes() == expected
    assert Attachment.decode(expected) == attachment
    for data, reason in ((None, "no_attachment"), (expected[:-1], "bad_attachment"),
                         (expected[:16] + b"\x0f" + expected[17:], "bad_attachment")):
        with pytest.raises(RmwFormatError) as error:
            Attachment.decode(data)
        assert error.value.reason == reason


def test_a_gid_is_the_xxh3_128_of_the_token_low_half_first():
    # XXH3-128 of nothing is 0x99aa06d3014798d8_6001c324468d497f (xxHash's reference value)
    assert gid("") == bytes.fromhex("7f498d4624c30160" "d8984701d306aa99")
    assert gid(TALKER_PUB) != gid(LISTENER_SUB) and len(gid(TALKER_PUB)) == 16


def test_a_ros_domain_outside_ros_2s_range_is_refused(capsys):
    from aec_events.cli import build_parser
    for command in ("up", "record", "replay", "sensor"):
        with pytest.raises(SystemExit):
            build_parser().parse_args([command, *(["x.mcap"] if command in ("record", "replay") else []),
                                       "--ros-domain", "233"])
        assert "ROS 2 domain ids are 0 to 232, not 233" in capsys.readouterr().err
    session = open_session()
    try:
        with pytest.raises(ValueError, match="0 to 232"):
            RosNode(session, 233, "sensor")
    finally:
        session.close()


def test_the_interface_package_builds_aec_msgs_from_the_codecs_msg_files():
    from aec_events.codec import TYPES
    package = ROOT / "ros" / "aec_msgs"
    cmake = (package / "CMakeLists.txt").read_text()
    listed = set(re.findall(r'"\$\{AEC_EVENTS_DIR\}:msg/(\w+)\.msg"', cmake))
    ours = {t.rsplit("/", 1)[1] for t in TYPES.values() if t.startswith("aec_msgs/")}
    assert listed == ours and all((MSG_DIR / f"{name}.msg").is_file() for name in listed)
    assert "DEPENDENCIES std_msgs" in cmake
    xml = ElementTree.parse(package / "package.xml").getroot()
    assert xml.findtext("name") == "aec_msgs" and xml.findtext("license") == "Apache-2.0"
    assert xml.findtext("member_of_group") == "rosidl_interface_packages"
    assert "std_msgs" in {d.text for d in xml.iter("depend")}
    # every type the messages use comes from std_msgs (its Header) or is a primitive
    store = ros_typestore()
    for name in listed:
        descriptions = [d for _, d in store.fielddefs[f"aec_msgs/msg/{name}"][1]]
        descriptions += [d[1][0] for d in descriptions if d[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE)]
        nested = {d[1] for d in descriptions if d[0] == Nodetype.NAME}
        assert nested <= {"std_msgs/msg/Header"}, name


def test_up_passes_its_ros_domain_to_every_node():
    from aec_events.cli import build_parser
    from aec_events.launch import node_command
    for domain in (None, 0, 42):
        command = node_command("encoder", Path("run/config.json"), "tcp/127.0.0.1:9002", "lockstep",
                               Path("run"), 7.0, domain)
        assert build_parser().parse_args(command[command.index("encoder"):]).ros_domain == domain


# --- live: plain zenoh sessions as ROS 2 nodes on rmw_zenoh ---------------------------------------
def aec(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "aec_events.cli", *args], capture_output=True, text=True,
                          timeout=120, **kwargs)


def test_a_replay_reaches_a_ros_2_subscriber_with_rmw_zenohs_attachment_and_tokens(tmp_path):
    from aec_events.recording import RecordingReader
    store = ros_typestore()
    endpoint = free_endpoint()
    router = open_session(listen=[endpoint], mode="router")
    ros = open_session(connect=[endpoint])   # a ROS 2 session: a peer of the router
    got, tokens = [], []
    try:
        tokens_sub = ros.liveliness().declare_subscriber("@ros2_lv/0/**", lambda s: tokens.append(str(s.key_expr)))
        keys = {topic: f"0/{topic}/{ros_type.replace('/msg/', '::msg::dds_::')}_/{store.hash_rihs01(ros_type)}"
                for topic, ros_type in (("aec/sensor/left/events", "event_camera_msgs/msg/EventPacket"),
                                        ("aec/sensor/joints", "aec_msgs/msg/Gaze"))}
        subs = [ros.declare_subscriber(key, lambda s: got.append(
            (str(s.key_expr), s.payload.to_bytes(), s.attachment and s.attachment.to_bytes()))) for key in keys.values()]
        result = aec("replay", str(ROOT / "recordings" / "emulator_o10.mcap"), "--connect", endpoint,
                     "--ros-domain", "0", "--end-s", "0.3")
        assert result.returncode == 0, result.stderr
        reader = RecordingReader(ROOT / "recordings" / "emulator_o10.mcap")
        sent = [(r.key, r.payload) for r in reader.wire_records(*reader.time_window_ns(None, 0.3, False), False)
                if r.key in keys]
        assert wait_for(lambda: len(got) == len(sent))
        for sub in subs + [tokens_sub]:
            sub.undeclare()
    finally:
        ros.close()
        router.close()

    node = next(t for t in tokens if "/NN/" in t)
    zid = node.split("/")[2]
    assert node == f"@ros2_lv/0/{zid}/0/0/NN/%/%aec/replay"
    publishers = {t.split("/")[9]: t for t in tokens if "/MP/" in t}   # by their topic, mangled
    for topic, key in keys.items():
        mangled = "%" + topic.replace("/", "%")
        entity_id = publishers[mangled].split("/")[4]
        assert entity_id.isdigit() and entity_id != "0"
        assert publishers[mangled] == (f"@ros2_lv/0/{zid}/0/{entity_id}/MP/%/%aec/replay/{mangled}/"
                                       f"{key.split('/')[-2]}/{key.split('/')[-1]}/::2,:,:,:,,")
    # what came is what the recording holds, each with the publisher's attachment
    assert sorted((k, p) for k, p, _ in got) == sorted((keys[k], p) for k, p in sent)
    for topic, key in keys.items():
        attachments = [Attachment.decode(a) for k, _, a in got if k == key]
        assert [a.sequence_number for a in attachments] == list(range(1, len(attachments) + 1))
        assert {a.gid for a in attachments} == {xxh3_gid(publishers["%" + topic.replace("/", "%")])}
        stamps = [a.source_timestamp_ns for a in attachments]
        assert stamps == sorted(stamps) and stamps[0] > 1_600_000_000 * 10**9   # the wall clock, ns
    packets = [store.deserialize_cdr(p, "event_camera_msgs/msg/EventPacket") for k, p, _ in got
               if k == keys["aec/sensor/left/events"]]
    assert packets and all(m.encoding == "evt3" and m.header.frame_id == "left_camera_optical_frame" for m in packets)
    joints = [store.deserialize_cdr(p, "aec_msgs/msg/Gaze") for k, p, _ in got if k == keys["aec/sensor/joints"]]
    assert joints and {m.phase for m in joints} <= {"pre", "post"}


def test_a_ros_2_publisher_reaches_the_recorder_and_samples_without_its_attachment_are_counted(tmp_path):
    from aec_events.messages import PICTURES
    from aec_events.recording import RecordingReader
    store = ros_typestore()
    gaze_hash = store.hash_rihs01("aec_msgs/msg/Gaze")
    key = f"0/aec/sensor/joints/aec_msgs::msg::dds_::Gaze_/{gaze_hash}"
    endpoint = free_endpoint()
    router = open_session(listen=[endpoint], mode="router")
    ros = open_session(connect=[endpoint])
    try:
        recorder = subprocess.Popen([sys.executable, "-m", "aec_events.cli", "record", str(tmp_path / "out.mcap"),
                                     "--connect", endpoint, "--ros-domain", "0", "--idle-s", "2"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        subscriptions = lambda: [str(r.ok.key_expr) for r in ros.liveliness().get("@ros2_lv/0/**") if r.ok  # noqa: E731
                                 and "/MS/" in str(r.ok.key_expr)]
        assert wait_for(lambda: len(subscriptions()) == 6, timeout=60)   # all six topics, after the subscriber
        assert any(t.endswith(f"/MS/%/%aec/record/%aec%sensor%joints/aec_msgs::msg::dds_::Gaze_/{gaze_hash}/::2,:,:,:,,")
                   for t in subscriptions())
        Gaze, Header, Time = (store.types[t] for t in ("aec_msgs/msg/Gaze", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
        token = f"@ros2_lv/0/{ros.info.zid()}/0/1/MP/%/%/head/%aec%sensor%joints/aec_msgs::msg::dds_::Gaze_/{gaze_hash}/::,10:,:,:,,"
        talker = ros.liveliness().declare_token(token)
        publisher = ros.declare_publisher(key)
        sent = [Gaze(header=Header(stamp=Time(sec=1, nanosec=1000 * k), frame_id=""), fixation=k, phase="pre",
                     version_deg=1.5 * k, tilt_deg=-2.0, vergence_deg=5.0) for k in range(3)]
        for k, message in enumerate(sent, start=1):
            publisher.put(bytes(store.serialize_cdr(message, "aec_msgs/msg/Gaze")),
                          attachment=struct.pack("<qqB16s", k, time.time_ns(), 16, xxh3_gid(token)))
        payload = bytes(store.serialize_cdr(sent[0], "aec_msgs/msg/Gaze"))
        publisher.put(payload)                                            # no attachment
        publisher.put(payload, attachment=b"\x01" * 32)                   # not rmw_zenoh's
        ros.put(key.replace(gaze_hash, "RIHS01_" + "0" * 64), payload,     # another definition of Gaze
                attachment=struct.pack("<qqB16s", 1, time.time_ns(), 16, xxh3_gid(token)))
        out, err = recorder.communicate(timeout=60)
        assert recorder.returncode == 0, err
        publisher.undeclare()
        talker.undeclare()
    finally:
        ros.close()
        router.close()
    assert "3 messages" in out and "3 malformed not recorded" in out
    assert "no_attachment" in err and "bad_attachment" in err and "wrong_type" in err
    recorded = [m for _, m, _ in RecordingReader(tmp_path / "out.mcap").messages() if not isinstance(m, PICTURES)]
    assert [(m.fixation, m.version, m.t_us) for m in recorded] == [(k, 1.5 * k, 1_000_000 + k) for k in range(3)]
    assert RecordingReader(tmp_path / "out.mcap").info["ros_domain"] == 0


def test_up_on_a_ros_domain_runs_its_nodes_as_ros_2_nodes(tmp_path):
    endpoint = free_endpoint()
    up = subprocess.Popen([sys.executable, "-m", "aec_events.cli", "up", "--iterations", "20", "--subspaces", "16",
                           "--threads", "1", "--ros-domain", "0", "--listen", endpoint, "--out", str(tmp_path)],
                          stdout=subprocess.DEVNULL, stderr=open(tmp_path / "up.err", "w"))
    rewards, nodes = [], set()
    try:
        watcher = open_session(connect=[endpoint], mode="client", connect_timeout_s=60)
        watcher.liveliness().declare_subscriber("@ros2_lv/0/**", lambda s: nodes.add(str(s.key_expr)), history=True)
        watcher.declare_subscriber("0/aec/encoder/reward/*/*", lambda s: rewards.append(
            Attachment.decode(s.attachment and s.attachment.to_bytes())))
        assert up.wait(timeout=240) == 0, (tmp_path / "up.err").read_text()
        watcher.close()
    finally:
        if up.poll() is None:
            up.kill()
    assert {t.split("/")[-1] for t in nodes if "/NN/" in t and t.split("/")[-2] == "%aec"} == {"sensor", "encoder", "controller"}
    assert rewards and [a.sequence_number for a in rewards] == list(range(1, len(rewards) + 1))
    for name in ("sensor", "encoder", "controller"):
        assert json.loads((tmp_path / f"{name}_stats.json").read_text())["dropped"] == {}
    assert (tmp_path / "policy.pt").is_file()
