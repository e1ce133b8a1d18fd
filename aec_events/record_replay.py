"""Record and replay over zenoh, and record the emulator alone (docs/recordings.md).

- ``ZenohRecorder``: every sample on ``aec/**`` into a recording, the CDR bytes as they came
  (a payload that does not decode is counted, not written: a recording always replays), and
  the pictures the writer draws of them (pictures published by nodes are not written twice).
  Of a run with restarts, the run as it was learned: each fixation once (``FixationLog``).
- ``record_emulator``: the event camera's messages for a number of saccades, no agent.
- ``replay_paced``: a recording's messages on zenoh at the recorded pace (any recording,
  imported ones too). Lock-step replay, as fast as the consumers go, is the sensor node fed
  by the recording (``aec-events replay --clock lockstep``).
"""

from __future__ import annotations

import sys
import threading
import time

from .codec import MessageDecoder
from .config import TrainConfig
from .messages import PICTURES, Joints, SaccadeMarker
from .recording import RecordingReader, RecordingWriter, message_time_ns
from .restart import sample_epoch
from .ros_zenoh import RosNode
from .transport import ALIVE, Pacer, declare_publisher, declare_subscriber, sample_message


class FixationLog:
    """What a recorder writes of a run whose nodes tag their messages with an epoch (``up
    --restart``): in lock-step every message of fixation k comes after the sensor's first of k
    (its pre-saccadic joints) and before its first of k + 1, so the messages are held a
    fixation at a time and written when the next one begins. A newer epoch means the nodes went back to a checkpoint: the fixation held
    is dropped (``undone``: it is sent again whole), and the fixations sent again that were
    written already are not written twice (``resent``: the sensor's and encoder's bytes are
    the same, the commands the same but for their numbers). A message of an older epoch than
    the newest, or of none, is dropped (``stale_epoch``, ``no_epoch``) as the nodes drop it."""

    def __init__(self, write):
        self._write = write          # (sample's key, encoding, payload, time ns, message) -> None
        self.epoch = None            # the newest epoch heard
        self.held: list[tuple] = []  # the current fixation's messages
        self.fixation = None         # the current fixation, from its plan (None: before one)
        self.written_through = -1    # the last fixation written whole
        self.dropped: dict[str, int] = {}

    def put(self, epoch: int | None, item: tuple) -> None:
        message = item[-1]
        if epoch is None or (self.epoch is not None and epoch < self.epoch):
            self._drop("no_epoch" if epoch is None else "stale_epoch")
            return
        if self.epoch is not None and epoch > self.epoch:  # gone back: what is held comes again
            self._drop("undone", len(self.held))
            self.held, self.fixation = [], None
        self.epoch = epoch
        if isinstance(message, (Joints, SaccadeMarker)) and message.fixation != self.fixation:
            self.flush()  # the sensor's first message of a fixation: its pre-saccadic joints
            self.fixation = message.fixation
        if self.fixation is not None and self.fixation <= self.written_through:
            self._drop("resent")
            return
        self.held.append(item)

    def flush(self) -> None:
        for item in self.held:
            self._write(*item)
        if self.held and self.fixation is not None:
            self.written_through = max(self.written_through, self.fixation)
        self.held = []

    def _drop(self, reason: str, n: int = 1) -> None:
        if n:
            self.dropped[reason] = self.dropped.get(reason, 0) + n


def not_written_line(counts: dict) -> str:
    """A recorder's ``not_written`` counts, for a person."""
    return ", ".join(f"{n} {reason}" for reason, n in sorted(counts.items()))


class ZenohRecorder:
    """``ros_domain``: record what ROS 2 nodes publish there in rmw_zenoh's format, as the ROS 2
    node /aec/record (a sample without a valid attachment is counted, not written)."""

    def __init__(self, session, path, info: dict | None = None, key_expr: str = "aec/**", log=None,
                 ros_domain: int | None = None):
        self.writer = RecordingWriter(path, {"source": "zenoh", **(info or {})})
        self._decoder = MessageDecoder()  # one EVT 3.0 decoder per key, as the samples come
        self.dropped = 0
        self.fixations: FixationLog | None = None  # once a sample carries an epoch (a restartable run)
        self.last_message = None  # monotonic time of the last sample
        self._lock = threading.Lock()
        self._log = log or (lambda line: print(f"aec-events record: {line}", file=sys.stderr, flush=True))
        self._ros = None if ros_domain is None else RosNode(session, ros_domain, "record")
        self._subscriber = declare_subscriber(session, key_expr, self._on_sample, self._ros, self._not_recorded)
        self._token = session.liveliness().declare_token(f"{ALIVE}/record")  # after the subscriber

    def _on_sample(self, sample) -> None:
        message, reason = sample_message(sample, self._decoder)
        if message is None:
            self._not_recorded("malformed", reason)
            return
        with self._lock:
            self.last_message = time.monotonic()
            if self.writer is None or (self.writer.pictures is not None and isinstance(message, PICTURES)):
                return  # the writer draws its own, from the events (nodes run with --images publish them too)
            item = (str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(),
                    message_time_ns(message), message)
            epoch = sample_epoch(sample) if self._ros is None else None  # (rmw_zenoh owns the attachment)
            if epoch is not None and self.fixations is None:
                self.fixations = FixationLog(self._write)
            if self.fixations is None:
                self._write(*item)
            else:
                self.fixations.put(epoch, item)

    def _write(self, key: str, encoding: str, payload: bytes, t_ns: int, message) -> None:
        self.writer.write_payload(key, encoding, payload, t_ns)
        self.writer.draw(message)

    def _not_recorded(self, reason: str, detail: str) -> None:
        with self._lock:
            self.last_message = time.monotonic()
            self.dropped += 1
            if self.dropped <= 5:
                self._log(f"not recorded ({reason}): {detail}")

    @property
    def messages(self) -> int:
        return sum(self.writer.counts.values())

    def close(self) -> dict:
        self._token.undeclare()
        self._subscriber.undeclare()
        if self._ros is not None:
            self._ros.close()
        with self._lock:
            if self.fixations is not None:
                self.fixations.flush()
            writer, self.writer = self.writer, None
        writer.close()
        return {"messages": dict(writer.counts), "pictures": dict(writer.picture_counts),
                "bytes": writer.bytes_written, "dropped": self.dropped,
                "not_written": {} if self.fixations is None else dict(self.fixations.dropped)}


def record_session(session, path, duration_s: float | None = None, idle_s: float | None = None,
                   info: dict | None = None, log=None, ros_domain: int | None = None) -> dict:
    """Record until Ctrl-C, ``duration_s``, or ``idle_s`` without a sample after the first."""
    recorder = ZenohRecorder(session, path, info, log=log, ros_domain=ros_domain)
    start = time.monotonic()
    try:
        while True:
            time.sleep(0.05)
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            if idle_s is not None and recorder.last_message is not None and now - recorder.last_message >= idle_s:
                break
    except KeyboardInterrupt:
        pass
    return recorder.close()


def record_emulator(path, config: TrainConfig, fixations: int, progress: bool = True) -> dict:
    """The event camera's messages over ``fixations`` saccades of the schedule (no agent: the
    torsion is applied downstream, so what the eyes deliver does not depend on it)."""
    from .build import build_eyes
    if config.recording:
        raise ValueError("record --emulator makes a recording; it does not read one")
    _, eyes = build_eyes(config)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=fixations, unit="fixation", desc="record", dynamic_ncols=True, mininterval=1.0)
    with RecordingWriter(path, {"source": "emulator", "config": config.to_dict(), "seed": config.seed,
                                "fixations": fixations}) as writer:
        for _ in range(fixations):
            for message in eyes.deliver().messages:
                writer.write(message)
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    return {"messages": dict(writer.counts), "pictures": dict(writer.picture_counts), "bytes": writer.bytes_written}


def replay_paced(path, session, start_s: float | None = None, end_s: float | None = None,
                 speed: float = 1.0, allow_truncated: bool = False, ros_domain: int | None = None) -> dict:
    """Publish every message of a recording at its recorded pace (``speed`` x), in file order,
    from ``start_s`` to ``end_s`` seconds after the recording's first message, in the codec's
    current wire format (a recording of an older one is converted on the way); with
    ``ros_domain``, in rmw_zenoh's format as the ROS 2 node /aec/replay."""
    reader = RecordingReader(path)
    ros = None if ros_domain is None else RosNode(session, ros_domain, "replay")
    start_ns, end_ns = reader.time_window_ns(start_s, end_s, allow_truncated)
    publishers, counts, pacer = {}, {}, Pacer(speed)
    wall0 = time.monotonic_ns()
    for record in reader.wire_records(start_ns, end_ns, allow_truncated):
        pacer.wait(record.log_time_ns)
        if record.key not in publishers:
            publishers[record.key] = declare_publisher(session, record.key, ros, record.typename)
        publishers[record.key].put(record.payload, encoding=record.typename)
        counts[record.key] = counts.get(record.key, 0) + 1
    reader.close()
    if ros is not None:
        ros.close()
    return {"messages": counts, "late": pacer.late, "wall_s": (time.monotonic_ns() - wall0) / 1e9}
