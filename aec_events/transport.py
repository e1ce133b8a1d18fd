"""Zenoh sessions for the distributed runner and recorder (DESIGN §7).

Thin and explicit, after zenoh-python's examples: peer mode, explicit endpoints, multicast
scouting off, so nothing leaves loopback unless asked. ``DEFAULT_ENDPOINT`` is where ``up``
listens; any outside session that connects there sees all ``aec/**`` traffic. Payloads are the
codec's CDR bytes; the ROS type name travels as the sample's encoding.
"""

from __future__ import annotations

import json

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
KEY_PREFIX = "aec"
KEYS = {"left_events": "aec/sensor/left/events", "right_events": "aec/sensor/right/events",
        "joints": "aec/sensor/joints", "saccade": "aec/sensor/saccade",
        "torsion": "aec/controller/torsion", "reward": "aec/encoder/reward"}
ALIVE = "aec/alive"


def session_config(listen=(), connect=()):
    """A zenoh Config: peer, the given endpoints, no multicast scouting."""
    import zenoh
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def open_session(listen=(), connect=()):
    import zenoh
    return zenoh.open(session_config(listen, connect))


def publish(session_or_publisher, message, key: str | None = None) -> None:
    """Encode a stage message with the codec and put it (on ``key`` for a session)."""
    from .codec import encode
    typename, payload = encode(message)
    if key is None:
        session_or_publisher.put(payload, encoding=typename)
    else:
        session_or_publisher.put(key, payload, encoding=typename)


def key_for(message) -> str:
    """The DESIGN §7 key of a stage message."""
    from .messages import EventPacket, Joints, Reward, SaccadeMarker, TorsionCommand
    if isinstance(message, EventPacket):
        return KEYS[f"{message.eye}_events"]
    return {Joints: KEYS["joints"], SaccadeMarker: KEYS["saccade"], TorsionCommand: KEYS["torsion"],
            Reward: KEYS["reward"]}[type(message)]


def sample_message(sample):
    """(message, None) from a zenoh sample, or (None, reason) for a payload that does not decode."""
    from .codec import CodecError, decode
    typename = str(sample.encoding)
    try:
        return decode(typename, sample.payload.to_bytes()), None
    except CodecError as exc:
        return None, f"{sample.key_expr}: {exc}"
