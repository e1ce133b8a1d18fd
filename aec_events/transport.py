"""Zenoh sessions for the distributed runner and recorder (docs/processes.md).

Thin and explicit, after zenoh-python's examples: explicit endpoints, multicast scouting off,
so nothing leaves loopback unless asked. Topology: one session listens and routes (``up``, or a
node given ``--listen``: zenoh's router mode); the nodes are clients that connect to it. Any
outside session, client or peer, that connects to ``DEFAULT_ENDPOINT`` sees all ``aec/**``
traffic. (Peers connected to one listening peer do not forward for each other, measured: hence
a router.) Payloads are the codec's CDR bytes; the ROS type name travels as the sample's
encoding. A publisher keeps one ``codec.MessageEncoder`` (each topic's packets numbered), a
subscriber one ``codec.MessageDecoder`` (one EVT 3.0 decoder per key). With a ROS domain
(``ros``: a ``ros_zenoh.RosNode``) publishers and subscribers speak rmw_zenoh instead: its keys,
attachments and liveliness tokens (docs/ros2.md). With ``--secure`` (``security``) a session
speaks TLS with its role's certificate, and one that listens lets each role publish only its
own keys (docs/security.md).
"""

from __future__ import annotations

import json

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
KEY_PREFIX = "aec"
KEYS = {"left_events": "aec/sensor/left/events", "right_events": "aec/sensor/right/events",
        "joints": "aec/sensor/joints", "saccade": "aec/sensor/saccade",
        "torsion": "aec/controller/torsion", "reward": "aec/encoder/reward",
        # pictures for people (aec_events/pictures.py): images beside their camera_info, as
        # ROS cameras publish them; TF on the keys ROS tools read (zenoh-bridge-ros2dds: /tf)
        "left_image": "aec/view/left/image", "right_image": "aec/view/right/image",
        "left_camera_info": "aec/view/left/camera_info", "right_camera_info": "aec/view/right/camera_info",
        "joint_states": "aec/view/joint_states", "tf": "tf", "tf_static": "tf_static"}
ALIVE = "aec/alive"          # + "/<node>": each node's liveliness token
NODES = ("sensor", "encoder", "controller")
CLOCKS = ("lockstep", "realtime")
WAIT_S = 60.0                # how long a session waits for its router, a node for its peers
# How long a link may go silent (its peer stopped: a debugger, swapping, SIGSTOP) or stay full
# (a consumer that takes nothing) before zenoh closes it. zenoh's own limits, a 10 s lease and
# 5 s blocked, closed the link of a node stopped for longer and lost what was queued for it
# uncounted, so the run hung; with the nodes' own wait, a peer that is gone for longer ends the
# run by the nodes' rule (``NodeError``, or a restart) first.
LINK_STALL_S = WAIT_S


def loopback_endpoint() -> str:
    """A zenoh endpoint on a free loopback port (for a run of its own, as the benches make)."""
    import socket
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


class NodeError(RuntimeError):
    """A node cannot go on: a peer is missing or went away, or nothing came for too long."""


MODES = ("peer", "client", "router")


def session_config(listen=(), connect=(), mode: str = "peer", connect_timeout_s: float | None = None,
                   secure=None, role: str | None = None):
    """A zenoh Config: the mode, the given endpoints, no multicast scouting, links kept through
    a stall of up to ``LINK_STALL_S``. A client waits up
    to ``connect_timeout_s`` for its router (None: forever). With ``secure`` (a
    ``security.SecureConfig``) the session speaks TLS only, with ``role``'s certificate, and
    one that listens enforces the access control."""
    import zenoh
    if mode not in MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    if secure is not None:
        from .security import tls_endpoints
        listen, connect = tls_endpoints(listen), tls_endpoints(connect)
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/link/tx/lease", json.dumps(int(LINK_STALL_S * 1000)))  # ms
    config.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                        json.dumps(int(LINK_STALL_S * 1e6)))  # us
    if connect:
        timeout_ms = -1 if connect_timeout_s is None else int(connect_timeout_s * 1000)
        config.insert_json5("connect/timeout_ms", json.dumps(timeout_ms))
    if secure is not None:
        from .security import zenoh_settings
        for key, value in zenoh_settings(secure, role, listening=bool(listen)).items():
            config.insert_json5(key, json.dumps(value))
    return config


def open_session(listen=(), connect=(), mode: str = "peer", connect_timeout_s: float | None = None,
                 secure=None, role: str | None = None):
    import zenoh
    return zenoh.open(session_config(listen, connect, mode, connect_timeout_s, secure, role))


def declare_publisher(session, key: str, ros=None, typename: str | None = None):
    """A lossless publisher: zenoh's default congestion control drops samples when the link's
    queue is full (measured: 3 of 12 event packets put back to back), and a lost marker or
    packet breaks the address filter's fixation; blocking shows as latency instead. With
    ``ros``, the ROS 2 publisher of topic ``key`` (type ``typename``, else that of the key)."""
    if ros is not None:
        return ros.publisher(key, typename or key_types()[key])
    import zenoh
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def declare_subscriber(session, key_expr: str, callback, ros=None, on_dropped=None):
    """A subscriber on ``key_expr``; with ``ros``, on rmw_zenoh's keys of the topics of KEYS
    under it: ``callback`` gets each valid sample as a ``ros_zenoh.TopicSample`` (read as a plain
    one), ``on_dropped(reason, detail)`` hears of the others (no attachment, another type)."""
    if ros is None:
        return session.declare_subscriber(key_expr, callback)
    import zenoh
    under = zenoh.KeyExpr(key_expr)
    topics = {key: typename for key, typename in key_types().items() if under.intersects(zenoh.KeyExpr(key))}
    return ros.subscribe(key_expr, topics, callback, on_dropped)


def publish(session_or_publisher, message, key: str | None = None, encoder=None,
            attachment: bytes | None = None) -> None:
    """Encode a stage message with the codec (``encoder``: the publisher's MessageEncoder, else a
    one-off one) and put it (on ``key`` for a session, lossless), with ``attachment`` if any
    (a ``ros_zenoh.RosPublisher`` attaches rmw_zenoh's own and takes none)."""
    import zenoh
    from .codec import MessageEncoder
    typename, payload = (encoder or MessageEncoder()).encode(message)
    extra = {} if attachment is None else {"attachment": attachment}
    if key is None:
        session_or_publisher.put(payload, encoding=typename, **extra)
    else:
        session_or_publisher.put(key, payload, encoding=typename, congestion_control=zenoh.CongestionControl.BLOCK,
                                 **extra)


def key_for(message) -> str:
    """The key (``KEYS``) a stage message is published on."""
    from .messages import (CameraModel, EventImage, EventPacket, EyeTransforms, HeadJointState, Joints,
                           Reward, SaccadeMarker, TorsionCommand)
    if isinstance(message, EventPacket):
        return KEYS[f"{message.eye}_events"]
    if isinstance(message, EventImage):
        return KEYS[f"{message.eye}_image"]
    if isinstance(message, CameraModel):
        return KEYS[f"{message.eye}_camera_info"]
    if isinstance(message, EyeTransforms):
        return KEYS["tf_static" if message.static else "tf"]
    return {Joints: KEYS["joints"], SaccadeMarker: KEYS["saccade"], TorsionCommand: KEYS["torsion"],
            Reward: KEYS["reward"], HeadJointState: KEYS["joint_states"]}[type(message)]


def key_types() -> dict[str, str]:
    """The ROS type published on each of KEYS."""
    from .codec import TYPES
    from .messages import EventPacket, Joints, Reward, SaccadeMarker, TorsionCommand
    classes = {"left_events": EventPacket, "right_events": EventPacket, "joints": Joints,
               "saccade": SaccadeMarker, "torsion": TorsionCommand, "reward": Reward}
    return {KEYS[name]: TYPES[cls] for name, cls in classes.items()}


def sample_message(sample, decoder=None):
    """(message, None) from a zenoh sample, or (None, reason) for a payload that does not decode;
    ``decoder``: the subscriber's MessageDecoder (else a one-off one)."""
    return payload_message(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(), decoder)


def payload_message(key: str, typename: str, payload: bytes, decoder=None):
    """(message, None) from a sample's key, ROS type and CDR bytes, or (None, reason) where they
    do not decode; ``decoder``: the subscriber's MessageDecoder (else a one-off one)."""
    from .codec import CodecError, MessageDecoder
    try:
        return (decoder or MessageDecoder()).decode(typename, payload, key), None
    except CodecError as exc:
        return None, f"{key}: {exc}"


class Pacer:
    """The wall clock of a real-time publisher: ``wait(t_ns)`` sleeps until a message's sensor
    time (``speed`` x the recorded pace) has come, and counts what is already more than 1 ms
    late: the real-time clock's late work."""

    LATE_NS = 1_000_000

    def __init__(self, speed: float = 1.0):
        import time
        self._now = time.monotonic_ns
        self._sleep = time.sleep
        self.speed = speed
        self.wall0_ns = self.sensor0_ns = None
        self.late = 0
        self.late_ns_max = 0

    def wait(self, sensor_ns: int) -> None:
        if self.wall0_ns is None:
            self.wall0_ns, self.sensor0_ns = self._now(), sensor_ns
        ahead_ns = self.wall0_ns + (sensor_ns - self.sensor0_ns) / self.speed - self._now()
        if ahead_ns > 0:
            self._sleep(ahead_ns * 1e-9)
        elif ahead_ns < -self.LATE_NS:
            self.late += 1
            self.late_ns_max = max(self.late_ns_max, int(-ahead_ns))
