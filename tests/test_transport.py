"""Real zenoh sessions on loopback carry the codec's messages; liveliness shows who is up."""

import numpy as np
import pytest

from aec_events.events import make_events
from aec_events.messages import EventPacket, Joints, SaccadeMarker
from aec_events.transport import ALIVE, key_for, open_session, publish, sample_message
from helpers import free_endpoint, wait_for


@pytest.fixture
def sessions():
    endpoint = free_endpoint()
    a = open_session(listen=[endpoint])
    b = open_session(connect=[endpoint])
    yield a, b
    b.close()
    a.close()


def test_messages_cross_a_real_session_and_bad_payloads_are_reported(sessions):
    a, b = sessions
    got, bad = [], []

    def on_sample(sample):
        message, reason = sample_message(sample)
        (got if message is not None else bad).append(message or reason)
    subscriber = a.declare_subscriber("aec/**", on_sample)
    events = make_events(np.array([10, 20]), np.array([1, 2]), np.array([3, 4]), np.array([True, False]))
    sent = [Joints(5, 1.0, 2.0, 6.0, 0, "pre"), SaccadeMarker("plan", 6, 0, (80.0, 60.0), (70.0, 62.0)),
            EventPacket("left", 0, 30, events, 0)]
    publishers = {key: b.declare_publisher(key) for key in {key_for(m) for m in sent}}
    # a publisher knows when the subscriber's interest has reached it
    assert wait_for(lambda: all(p.matching_status.matching for p in publishers.values()))
    for message in sent:
        publish(publishers[key_for(message)], message)
    publishers["aec/sensor/joints"].put(b"\x01\x02", encoding="aec_msgs/msg/Gaze")  # malformed
    assert wait_for(lambda: len(got) == 3 and len(bad) == 1)
    assert got[0] == sent[0] and got[1] == sent[1]
    assert np.array_equal(got[2].events, events)
    assert "aec/sensor/joints" in bad[0] and "malformed" in bad[0]
    for p in publishers.values():
        p.undeclare()
    subscriber.undeclare()


def test_liveliness_tokens_show_which_nodes_are_up(sessions):
    a, b = sessions
    token = b.liveliness().declare_token(f"{ALIVE}/sensor")
    alive = lambda: [str(r.ok.key_expr) for r in a.liveliness().get(f"{ALIVE}/**") if r.ok]  # noqa: E731
    assert wait_for(lambda: alive() == [f"{ALIVE}/sensor"])
    token.undeclare()
    assert wait_for(lambda: alive() == [])


KILLED_SESSION = """
import sys, time
from aec_events.transport import open_session
session = open_session(listen=[sys.argv[1]])
session.put("aec/test/big", b"x" * 300_000)
print("up", flush=True)
time.sleep(120)
"""
NEXT_SESSION = """
import sys
from aec_events.transport import open_session
with open_session(listen=[sys.argv[1]]):
    pass
"""


def test_a_killed_nodes_shared_memory_is_removed_when_the_next_session_starts():
    """docs/processes.md: a SIGKILLed session's /dev/shm files stay until a session starts anew
    (a restarted node's), so restarts never pile them up."""
    import subprocess
    import sys
    from pathlib import Path
    if not Path("/dev/shm").is_dir():
        pytest.skip("no /dev/shm on this machine")
    killed = subprocess.Popen([sys.executable, "-c", KILLED_SESSION, free_endpoint()], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert killed.stdout.readline() == "up\n"
        maps = Path(f"/proc/{killed.pid}/maps").read_text().splitlines()
        mapped = {Path(line.split()[-1]) for line in maps if line.endswith(".zenoh") and "/dev/shm/" in line}
    finally:
        killed.kill()
        killed.wait()
    assert mapped and all(path.exists() for path in mapped)   # SIGKILL leaves them behind
    subprocess.run([sys.executable, "-c", NEXT_SESSION, free_endpoint()], check=True, timeout=60)
    assert wait_for(lambda: not any(path.exists() for path in mapped), timeout=5.0), sorted(mapped)
