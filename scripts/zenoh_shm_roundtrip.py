"""Round trip of one payload between two processes over a loopback endpoint, with zenoh's shared
memory on and off (sessions as the nodes open them, transport.session_config), median and p90
over 300 round trips: what the shared memory the nodes keep on saves (docs/processes.md).
    python scripts/zenoh_shm_roundtrip.py [BYTES ...]   (default 30000 300000)
"""
import json
import queue
import statistics
import subprocess
import sys
import time

import zenoh

from aec_events.transport import loopback_endpoint, session_config

ROUND_TRIPS = 300


def config(shared_memory: str, **endpoints):
    c = session_config(**endpoints)
    c.insert_json5("transport/shared_memory/enabled", json.dumps(shared_memory == "on"))
    return c


def echo(shared_memory: str, endpoint: str) -> None:
    with zenoh.open(config(shared_memory, listen=[endpoint])) as session:
        back = session.declare_publisher("pong")
        session.declare_subscriber("ping", lambda sample: back.put(sample.payload))
        print("up", flush=True)
        sys.stdin.read()  # until the parent closes it


def round_trips(shared_memory: str, size: int) -> list[float]:
    endpoint = loopback_endpoint()
    peer = subprocess.Popen([sys.executable, __file__, "--echo", shared_memory, endpoint],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    peer.stdout.readline()
    arrivals: queue.Queue = queue.Queue()
    try:
        with zenoh.open(config(shared_memory, connect=[endpoint])) as session:
            session.declare_subscriber("pong", lambda sample: arrivals.put(time.perf_counter()))
            ping = session.declare_publisher("ping")
            time.sleep(1.0)  # the link and the declarations settle
            ms, payload = [], b"\x01" * size
            for _ in range(ROUND_TRIPS):
                sent = time.perf_counter()
                ping.put(payload)
                ms.append((arrivals.get(timeout=5) - sent) * 1e3)
            return ms
    finally:
        peer.stdin.close()
        peer.wait(timeout=30)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--echo"]:
        echo(sys.argv[2], sys.argv[3])
        sys.exit()
    for size in [int(a) for a in sys.argv[1:]] or [30_000, 300_000]:
        for shared_memory in ("on", "off"):
            ms = sorted(round_trips(shared_memory, size))
            print(f"{size} B, shared memory {shared_memory}: median {statistics.median(ms):.3f} ms, "
                  f"p90 {ms[int(0.9 * len(ms))]:.3f} ms ({len(ms)} round trips)")
