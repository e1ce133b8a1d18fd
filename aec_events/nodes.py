"""The distributed runner: sensor, encoder and torsion controller as zenoh nodes that only wire
stages (docs/processes.md).

Each node is one process with its own zenoh session. It builds only its own stages from the run
config (``aec_events.build``: the same objects and seeds as the embedded runner), declares the
liveliness token ``aec/alive/<node>``, waits for its peers' tokens, and exchanges the stages'
messages, serialized by the codec, on the keys of ``transport.KEYS`` (with a ROS domain, on
rmw_zenoh's keys as the ROS 2 node ``/aec/<node>``: ``ros_zenoh``). Per fixation k (iterations k n ... k n + n - 1):

    sensor     -> Joints(pre), plan, pre-saccadic packets, onset, saccade packets, offset,
                  Joints(post), post-saccadic packets
    controller -> on Joints(post): n TorsionCommands (each sample's post and pre torsion)
    encoder    -> address filter on markers and packets; once both eyes' post-saccadic slices
                  are in and the n commands too: windows, GASSOM step, n Rewards
    controller -> on the n Rewards: the natural-gradient update

Clocks. ``lockstep`` (training, tests): the sensor publishes fixation k + 1 once the rewards of
k are back, and the controller samples k + 1 only after learning k, so every draw, hence the
result, equals the embedded runner's. ``realtime``: the sensor publishes each message at its
sensor time on the wall clock, like a camera; the encoder skips fixations it cannot catch up
with, the controller drops samples whose rewards never come, all counted.

Restarts (``up --restart on-failure``, aec_events.restart): a restartable node checkpoints at
fixation boundaries, tags what it publishes with its epoch and takes only its own epoch's
messages; when a restarted peer announces a newer epoch it goes back to the peer's fixation
(``Rewind``), so in lock-step the run ends as it would have without the restart. Not with a ROS
domain: the epoch travels in the zenoh attachment, which rmw_zenoh's format takes for its own.

Each node's subscribers hand what they hear to its ``inbox`` (``aec_events.inbox``): the small
messages decoded, the event packets as bytes, which the node's thread decodes as it takes them
(with the decoder of the epoch the packet's sample carried). The inbox holds at most
``inbox_mb`` of event packets: beyond, a packet is dropped and counted with its events
(``inbox_full``), so a storm of events or a stalled node never takes the memory; the small
messages are kept. A restartable node drops what is of an older epoch than its own before it
takes any of the budget (``stale_epoch``).

With ``--images`` the sensor also publishes each eye's events drawn as images (with its camera
model) and the controller the head's joint states and the eyes' TF (``aec_events.pictures``),
for the tools people look with (a fixation sent again after a rewind draws its pictures again).

Bad input never stops a node: a payload that does not decode, a message of the wrong type on a
key, non-finite angles, ids out of sequence, and torsion commands the ``command_guard`` rejects
(out of range, from another controller, replayed, stale, for another fixation) are dropped,
counted by reason and logged (the first few of each reason). A peer whose token goes away is an
error naming it (a restartable node waits for it to come back).
"""

from __future__ import annotations

import json
import math
import queue
import resource
import sys
import time
from collections import Counter, deque
from pathlib import Path

import numpy as np
import torch

from .checkpoint import CheckpointError
from .codec import TYPES, MessageDecoder, MessageEncoder
from .command_guard import CONTROLLER_IDENTITY, CommandGuard, CommandNumbering, Rejection
from .config import ConfigError, TrainConfig
from .build import (build_address_filter, build_controller, build_encoder, build_event_scoring,
                    build_eyes, build_source, post_window_us, use_threads)
from .history import TrainingHistory
from .inbox import EVENT_PACKET_TYPE, MB, Inbox, PendingPacket
from .messages import EYES, EventPacket, Joints, Reward, SaccadeMarker, TorsionCommand
from .recording import message_time_ns
from .restart import (CHECKPOINT_DIR, CHECKPOINT_FORMAT, EPOCH_TOKENS, ROS_REFUSED, NodeCheckpoints, Rewind,
                      checkpoint_interval, epoch_attachment, epoch_token, parse_epoch_token, sample_epoch)
from .ros_zenoh import RosNode
from .transport import (ALIVE, CLOCKS, DEFAULT_ENDPOINT, KEYS, NodeError, Pacer, declare_publisher,
                        declare_subscriber, key_for, open_session, payload_message)

LOGGED_PER_REASON = 5  # log lines per drop reason; the counts go on
GONE_GRACE_S = 2.0     # silence after a peer's token is gone before it counts as gone
READY_FIXATIONS = 4    # encoder, real time: complete fixations held for their commands (a stalled controller)


def connect_session(name: str, listen=(), connect=(), wait_s: float = 60.0, secure=None):
    """The node's session: a router where it listens, else a client of the router at
    ``connect`` (default: DEFAULT_ENDPOINT), waiting up to ``wait_s`` for it. With ``secure``
    (``security.SecureConfig``): over TLS, with the certificate of the name's role."""
    from .security import SecurityError, role_of, tls_endpoints
    if listen:
        return open_session(listen=listen, connect=connect, mode="router", secure=secure, role=role_of(name))
    connect = list(connect) or [DEFAULT_ENDPOINT]
    connect = connect if secure is None else tls_endpoints(connect)
    try:
        return open_session(connect=connect, mode="client", connect_timeout_s=wait_s, secure=secure,
                            role=role_of(name))
    except SecurityError:
        raise
    except Exception as exc:  # zenoh's own error, named
        raise NodeError(f"{name}: no zenoh router at {', '.join(connect)} after {wait_s:.0f} s ({exc})") from None


class Node:
    name = ""
    subscribes: tuple[str, ...] = ()
    accepts: tuple[type, ...] = ()
    peers: tuple[str, ...] = ()

    def __init__(self, config: TrainConfig, session, clock: str = "lockstep", wait_s: float = 60.0,
                 log=None, ros=None, controller_identity: str = CONTROLLER_IDENTITY,
                 images: bool = False, checkpoints: NodeCheckpoints | None = None, epoch: int = 0):
        if config.input != "events":
            raise ConfigError("the distributed runner carries events; frame input is embedded only")
        if clock not in CLOCKS:
            raise ConfigError(f"unknown clock {clock!r}: choose one of {', '.join(CLOCKS)}")
        if checkpoints is not None and clock != "lockstep":
            raise ConfigError("restarts need the lockstep clock: a real-time sensor does not "
                              "send a fixation again")
        if checkpoints is not None and ros is not None:
            raise ConfigError(ROS_REFUSED)
        self.config, self.session, self.clock, self.wait_s = config, session, clock, wait_s
        self.ros = ros  # the ROS 2 node this one appears as (ros_zenoh.RosNode), None: plain keys
        self.controller_identity = controller_identity  # whose torsion commands count (command_guard)
        self.log = log or (lambda line: print(f"aec-events {self.name}: {line}", file=sys.stderr, flush=True))
        self.n = config.iterations_per_fixation
        self.fixations = math.ceil(config.iterations / self.n)
        self.inbox = Inbox(int(config.inbox_mb * MB))
        self.dropped: Counter = Counter()
        self.published: Counter = Counter()  # event packets, their events, other messages
        self.peak_rss_mb = None              # the run's, before its outputs are written (run_node)
        self.timeline: dict[int, dict] = {}   # fixation -> monotonic ns stamps and stage seconds
        self.decode_seconds = 0.0
        self.alive: set[str] = set()
        self._seen_peers: set[str] = set()
        self.wire_in, self.wire_out = MessageDecoder(), MessageEncoder()  # one per node: per-topic state
        # restarts (aec_events.restart): None, or where this node's checkpoints go
        self.checkpoints, self.epoch = checkpoints, int(epoch)
        self.boundary = 0                    # the fixations before it are done here
        self.completed: Counter = Counter()  # fixation -> times done in this run's lineage
        self.undone: Counter = Counter()     # fixation -> times a rewind undid it
        self.restarts: list[dict] = []       # this node's resumes and rewinds, in order
        self.peer_epochs: dict[str, tuple[int, int]] = {}  # peer -> (epoch, fixation) of its token
        self._decoders: dict[int, MessageDecoder] = {}     # epoch -> the decoder of its messages
        self._epoch_token = None
        # subscribers before the token: whoever sees the token finds them declared
        self._subs = [declare_subscriber(session, key, self._on_sample, ros, self.drop) for key in self.subscribes]
        self._liveliness = session.liveliness()
        self._alive_sub = self._liveliness.declare_subscriber(f"{ALIVE}/*", self._on_alive, history=True)
        self._epoch_sub = (self._liveliness.declare_subscriber(EPOCH_TOKENS, self._on_epoch, history=True)
                           if checkpoints is not None else None)
        self._token = None  # declared once the node is built (and resumed) and runs: announce()
        self._publishers: dict[str, object] = {}
        self.pictures = self.picture_stage() if images else None

    def picture_stage(self):
        """The stage that draws this node's pictures (``--images``; None: it draws none)."""
        return None

    def restart_pictures(self) -> None:
        """A fresh picture stage (after a rewind): the images it had open were of the fixations
        undone, and those are drawn again as they are sent again."""
        if self.pictures is not None:
            self.pictures = self.picture_stage()

    def draw(self, message) -> None:
        """Publish the pictures of a message, where this node draws them."""
        for picture in self.pictures.take(message) if self.pictures is not None else ():
            self.publish(picture)

    # --- inputs (zenoh's threads) -----------------------------------------------------------
    def _on_alive(self, sample) -> None:
        import zenoh
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(name)
            self._seen_peers.add(name)
        else:
            self.alive.discard(name)

    def _on_epoch(self, sample) -> None:
        import zenoh
        token = parse_epoch_token(str(sample.key_expr))
        if token is None or token[0] == self.name or sample.kind != zenoh.SampleKind.PUT:
            return  # a token withdrawn: its node's last word stands (a finished one's included)
        node, epoch, fixation = token
        if epoch >= self.peer_epochs.get(node, (-1, 0))[0]:
            self.peer_epochs[node] = (epoch, fixation)

    def _on_sample(self, sample) -> None:
        t_ns, key, typename = time.monotonic_ns(), str(sample.key_expr), str(sample.encoding)
        # only a restartable node's peers tag their messages, and never on rmw_zenoh's keys,
        # whose attachment (``ros_zenoh.TopicSample``'s) is rmw_zenoh's own
        epoch = sample_epoch(sample) if self.checkpoints is not None else None
        if epoch is not None and epoch < self.epoch:  # a dead lineage's: not worth the budget
            self.drop("stale_epoch", f"{key}: of epoch {epoch}, this node's is {self.epoch}")
            return
        payload = sample.payload.to_bytes()
        if typename == EVENT_PACKET_TYPE:  # decoded by the node's thread, when it takes it
            reason = self.inbox.put_packet(t_ns, key, payload, epoch)
        else:
            message = self._checked(key, typename, payload, epoch)
            reason = None if message is None else self.inbox.put_message(t_ns, message, len(payload), epoch)
        if reason is not None:
            self.drop(reason, f"{key}: {len(payload)} B, with {self.inbox.held_event_bytes} B of event "
                              f"packets held (inbox_mb {self.config.inbox_mb:g})")

    def _checked(self, key: str, typename: str, payload: bytes, epoch: int | None):
        """The message of a sample's bytes (decoded as of ``epoch``), or None for one dropped
        (counted) or not this node's."""
        t0 = time.perf_counter()
        message, reason = payload_message(key, typename, payload, self._decoder(epoch))
        self.decode_seconds += time.perf_counter() - t0
        if message is None:
            self.drop("malformed", reason)
        elif key_for(message) != key:
            self.drop("wrong_type", f"{key}: a {type(message).__name__} does not belong here")
        elif isinstance(message, self.accepts):  # others on the keys heard are not this node's
            return message
        return None

    def _decoder(self, epoch: int | None) -> MessageDecoder:
        """Each epoch's packets decoded on their own: a dead lineage's must not move the clock
        of the stream that replaces it."""
        return self.wire_in if epoch is None else self._decoders.setdefault(epoch, MessageDecoder())

    def _decoded(self, taken):
        """(receive time ns, message) of an inbox item (a packet decoded now), or None for one
        dropped (counted): of another epoch, superseded, or not decoding."""
        t_ns, item, epoch = taken
        packet = isinstance(item, PendingPacket)
        if not self._of_this_epoch("EventPacket" if packet else type(item).__name__, epoch):
            return None
        if packet:
            if self._superseded():
                self.inbox.discard(item, "superseded")
                self.drop("superseded", f"{item.key}: {item.events} events of a fixation that will be skipped")
                return None
            item = self._checked(item.key, EVENT_PACKET_TYPE, item.payload, epoch)
        return None if item is None else (t_ns, item)

    def _superseded(self) -> bool:
        """Whether the event packets taken now need no decoding (see EncoderNode)."""
        return False

    def drop(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        if self.dropped[reason] <= LOGGED_PER_REASON:
            self.log(f"dropped ({reason}): {detail}")

    # --- waiting ------------------------------------------------------------------------------
    def announce(self) -> None:
        """Declare this node's token ``aec/alive/<node>`` (once). It comes once the node's stages
        are built and, restarted, resumed from its checkpoint: a sensor that saw it earlier
        would stream to a node not yet taking (measured: the encoder's first fixations lost,
        its commands refused as wrong_fixation). A restartable node's epoch token comes later
        still (``_enter_epoch``)."""
        if self._token is None:
            self._token = self._liveliness.declare_token(f"{ALIVE}/{self.name}")

    def wait_for_peers(self) -> None:
        """Announce this node, then wait for its peers' tokens."""
        self.announce()
        end = time.monotonic() + self.wait_s
        while not set(self.peers) <= self.alive:
            if time.monotonic() > end:
                missing = sorted(set(self.peers) - self.alive)
                raise NodeError(f"{self.name}: no {', '.join(missing)} after {self.wait_s:.0f} s")
            time.sleep(0.02)

    def next_message(self, timeout_s: float | None = None):
        """(receive time ns, message); a peer that went away is a NodeError naming it, once
        nothing more has come for ``GONE_GRACE_S`` (a peer's last messages may arrive after
        its liveliness token is withdrawn: they travel by another route). A restartable node
        waits for it to come back instead, takes only messages of its own epoch, and raises
        ``Rewind`` when a peer has started a newer one."""
        end = time.monotonic() + (self.wait_s if timeout_s is None else timeout_s)
        gone_since = None
        while True:
            self._check_epoch()
            try:
                taken = self._decoded(self.inbox.get(timeout=0.1))
                if taken is not None:
                    return taken
            except queue.Empty:
                gone = sorted((set(self.peers) & self._seen_peers) - self.alive)
                if gone and self.checkpoints is None:
                    gone_since = gone_since or time.monotonic()
                    if time.monotonic() - gone_since > GONE_GRACE_S:
                        raise NodeError(f"{self.name}: {', '.join(gone)} went away") from None
                if time.monotonic() > end:
                    raise NodeError(f"{self.name}: nothing from {', '.join(self.peers)} for "
                                    f"{self.wait_s:.0f} s") from None

    def poll_message(self):
        """(receive time ns, message) of the next message already in, else queue.Empty."""
        while True:
            taken = self._decoded(self.inbox.get_nowait())
            if taken is not None:
                return taken

    # --- outputs ------------------------------------------------------------------------------
    def publish(self, message) -> None:
        from .transport import publish
        key = key_for(message)
        if key not in self._publishers:
            self._publishers[key] = declare_publisher(self.session, key, self.ros, TYPES[type(message)])
        publish(self._publishers[key], message, encoder=self.wire_out,
                attachment=None if self.checkpoints is None else epoch_attachment(self.epoch))
        if isinstance(message, EventPacket):
            self.published["event_packets"] += 1
            self.published["events"] += len(message.events)
        else:
            self.published["messages"] += 1

    def stamp(self, fixation: int, what: str, value=None) -> None:
        self.timeline.setdefault(int(fixation), {})[what] = time.monotonic_ns() if value is None else value

    def stats(self) -> dict:
        stats = {"node": self.name, "clock": self.clock, "dropped": dict(self.dropped),
                 "decode_seconds": self.decode_seconds, "inbox": self.inbox.stats(),
                 "published": dict(self.published),
                 "peak_rss_mb": self.peak_rss_mb or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                 "timeline": {str(k): v for k, v in sorted(self.timeline.items())}}
        if self.checkpoints is not None:
            stats.update(epoch=self.epoch, restarts=self.restarts,
                         completed={str(k): v for k, v in sorted(self.completed.items())},
                         undone={str(k): v for k, v in sorted(self.undone.items())})
        return stats

    def write_stats(self, path) -> None:
        Path(path).write_text(json.dumps(self.stats(), indent=1))

    # --- the run, and restarts (aec_events.restart, docs/processes.md) ------------------------
    def run(self) -> None:
        """Wait for the peers, then do this node's part of every fixation. A restartable node
        enters its epoch first (its token, then its peers in the same epoch), and after the
        last fixation waits until every peer has finished too (until then one may die and need
        this one to go back); a ``Rewind`` on the way sends it back to a peer's fixation."""
        if self.checkpoints is None:
            self.wait_for_peers()
            self.run_from(0)
            return
        # resumed after its last fixation: its peers may have finished and gone already
        at_end = self.boundary == self.fixations
        self.announce()
        if not at_end:
            self.wait_for_peers()
        while True:
            try:
                self.reached(self.boundary)
                if not at_end:
                    self._enter_epoch()
                self.run_from(self.boundary)
                self._await_end(self._alive_now() if at_end else set(self.peers))
                return
            except Rewind as rewind:
                self._rewind(rewind)
                at_end = False

    def run_from(self, fixation: int) -> None:
        """This node's part of the fixations from ``fixation`` to the end."""
        raise NotImplementedError

    def reached(self, boundary: int) -> None:
        """The fixations before ``boundary`` are done here and all their messages sent: a
        restartable node checkpoints if one is due, then takes a rewind that waited for it."""
        self.boundary = boundary
        if self.checkpoints is None:
            return
        interval = checkpoint_interval(self.config.checkpoint_every, self.n)
        if boundary % interval == 0 or boundary == self.fixations:
            self.checkpoints.write(self.checkpoint())
        self._check_epoch()

    def checkpoint(self) -> dict:
        """This node's state at its boundary (``stage_state``) and its counts so far."""
        return {"format": CHECKPOINT_FORMAT, "node": self.name, "fixation": self.boundary,
                "epoch": self.epoch, "config": self.config.to_dict(),
                "counts": {"dropped": dict(self.dropped), "timeline": self.timeline,
                           "completed": dict(self.completed), "undone": dict(self.undone),
                           "restarts": list(self.restarts)},
                **self.stage_state()}

    def stage_state(self) -> dict:
        raise NotImplementedError

    def load_stage_state(self, state: dict) -> None:
        """The stages as ``stage_state`` held them, the messages of a fixation begun forgotten."""
        raise NotImplementedError

    def resume(self) -> None:
        """Start from the newest checkpoint (a new process for a node that died): its stages,
        its boundary and its counts. Without one it died before its first, at the start, and
        its peers cannot have gone on without it: it starts afresh."""
        state = self.checkpoints.newest(self.log)
        if state is None:
            self.restarts.append({"resumed": 0, "epoch": self.epoch})
            self.log(f"no checkpoint in {self.checkpoints.folder} yet: from the start, epoch {self.epoch}")
            return
        if TrainConfig.from_dict(state["config"]) != self.config:
            raise ConfigError(f"{self.checkpoints.path(state['fixation'])}: a checkpoint of another run")
        self._load(state)
        counts = state["counts"]
        self.dropped.update(counts["dropped"])
        self.timeline.update(counts["timeline"])
        self.undone.update(counts["undone"])
        self.restarts = [*counts["restarts"], {"resumed": self.boundary, "epoch": self.epoch}]
        self.log(f"resumed from its checkpoint at fixation {self.boundary}, epoch {self.epoch}")

    def _load(self, state: dict) -> None:
        try:
            self.load_stage_state(state)
        except (KeyError, IndexError, AttributeError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{self.checkpoints.path(state['fixation'])}: damaged checkpoint "
                                  f"({type(exc).__name__}: {str(exc)[:200]})") from None
        self.boundary = int(state["fixation"])
        self.completed = Counter(state["counts"]["completed"])

    def _rewind(self, rewind: Rewind) -> None:
        """Go to the state at ``rewind.fixation`` (back, or ahead to a checkpoint held) in its epoch."""
        undone = sorted(k for k in self.completed if k >= rewind.fixation)
        try:
            state = self.checkpoints.read(rewind.fixation)
        except CheckpointError as exc:
            raise NodeError(f"{self.name}: cannot follow {rewind} ({exc})") from None
        self._load(state)
        self.undone.update(undone)
        self.epoch = rewind.epoch
        for older in [e for e in list(self._decoders) if e < self.epoch]:  # list: subscribers add to it
            del self._decoders[older]
        self.restarts.append({"rewound": rewind.fixation, "epoch": self.epoch, "after": rewind.peer,
                              "undone": len(undone)})
        self.log(f"{rewind}: back to fixation {rewind.fixation}, {len(undone)} fixation(s) undone")

    def _check_epoch(self) -> None:
        """Raise ``Rewind`` when a peer has started a newer epoch from a fixation this node can
        go to: one it has passed, or one it holds a checkpoint of. From a later one, it first
        finishes the fixations before it (their messages are still on their way)."""
        if self.checkpoints is None:
            return
        newer = [(e, k, p) for p, (e, k) in list(self.peer_epochs.items()) if e > self.epoch]
        if newer:
            epoch, fixation, peer = max(newer)
            if fixation <= self.boundary or self.checkpoints.has(fixation):
                raise Rewind(epoch, fixation, peer)

    def _of_this_epoch(self, what: str, epoch) -> bool:
        """Whether an item taken (a ``what``) is of this node's epoch; else dropped, counted."""
        if self.checkpoints is None:
            return True
        if epoch is None:
            self.drop("no_epoch", f"a {what} without an epoch")
        elif epoch != self.epoch:
            self.drop("stale_epoch" if epoch < self.epoch else "future_epoch",
                      f"a {what} of epoch {epoch}, this node's is {self.epoch}")
        return epoch == self.epoch

    def _declare_epoch_token(self, fixation: int) -> None:
        if self._epoch_token is not None:
            self._epoch_token.undeclare()
        self._epoch_token = self.session.liveliness().declare_token(epoch_token(self.name, self.epoch, fixation))

    def _enter_epoch(self) -> None:
        """Say this node's epoch and fixation, then wait until every peer is in the same epoch
        (a restarted one from the start, the others once they have gone back)."""
        self._declare_epoch_token(self.boundary)
        self._wait_for_peer_epochs(lambda epoch, fixation: epoch == self.epoch, set(self.peers), "enter")

    def _await_end(self, peers: set) -> None:
        """Say this node has finished, then wait until ``peers`` have too."""
        self._declare_epoch_token(self.fixations)
        self._wait_for_peer_epochs(lambda epoch, fixation: (epoch, fixation) == (self.epoch, self.fixations),
                                   peers, "finish")

    def _wait_for_peer_epochs(self, holds, peers: set, what: str) -> None:
        """Until ``holds(epoch, fixation)`` of the last token of each of ``peers``."""
        end = time.monotonic() + self.wait_s
        while True:
            self._check_epoch()
            waiting = {p for p in peers if not holds(*self.peer_epochs.get(p, (-1, -1)))}
            if not waiting:
                return
            if any(e > self.epoch for e, _ in self.peer_epochs.values()):
                raise NodeError(f"{self.name}: a peer started a newer epoch from a fixation this "
                                f"node neither reached nor holds ({self.peer_epochs})")
            if time.monotonic() > end:
                raise NodeError(f"{self.name}: {', '.join(sorted(waiting))} not at epoch {self.epoch} "
                                f"after {self.wait_s:.0f} s (to {what})")
            time.sleep(0.02)

    def _alive_now(self) -> set:
        """The peers whose liveliness tokens are up now (asked of the router)."""
        return {str(reply.ok.key_expr).rsplit("/", 1)[-1] for reply in self.session.liveliness().get(f"{ALIVE}/*")
                if reply.ok is not None} & set(self.peers)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._alive_sub.undeclare()
        for declared in (self._token, self._epoch_sub, self._epoch_token):
            if declared is not None:
                declared.undeclare()


class SensorNode(Node):
    """The emulated head: the schedule, the event camera, and (lock-step) the pacing by rewards."""
    name = "sensor"
    subscribes = (KEYS["reward"],)
    accepts = (Reward,)
    peers = ("encoder", "controller")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.rewarded: dict[int, set] = {}
        self.pacer = Pacer()
        _, eyes = build_eyes(self.config)
        self.source = build_source(self.config, eyes, worker="thread")  # beside zenoh's own threads

    def run_from(self, fixation: int) -> None:
        for k in range(fixation, self.fixations):
            messages = self.source.next().messages
            for message in messages:
                if self.clock == "realtime":  # like a camera: when the sensor time comes
                    self.pacer.wait(message_time_ns(message))
                self.publish(message)
                self.draw(message)
            self.stamp(k, "last_packet_ns")
            self.stamp(k, "sensor_end_us", int(messages[-1].t_end_us))
            self.stamp(k, "events", sum(len(m.events) for m in messages if isinstance(m, EventPacket)))
            if self.clock == "lockstep":
                self._wait_rewards(k)
                self.completed[k] += 1
                self.reached(k + 1)
            else:
                self._take_rewards(block=False)
        for picture in self.pictures.flush() if self.pictures is not None else ():
            self.publish(picture)  # the images still open
        if self.clock == "realtime":
            self._wait_rewards(self.fixations - 1)
            self.log(f"real time: {self.pacer.late} message(s) published late, at most "
                     f"{self.pacer.late_ns_max / 1e6:.1f} ms")

    def picture_stage(self):
        from .pictures import EventFrames
        return EventFrames(latched=False)  # a camera_info with each image, as ROS cameras send

    def stage_state(self) -> dict:
        # the wire's packet numbers and clock too: a fixation sent again is the same bytes
        return {"source": self.source.state_dict(),
                "wire": {"seq": dict(self.wire_out.seq), "end_us": dict(self.wire_out.end_us)}}

    def load_stage_state(self, state: dict) -> None:
        self.source.close()  # the fixations it made ahead are of the lineage left
        self.source.load_state_dict(state["source"])
        self.wire_out.seq, self.wire_out.end_us = dict(state["wire"]["seq"]), dict(state["wire"]["end_us"])
        self.rewarded.clear()
        self.restart_pictures()

    def close(self) -> None:
        self.source.close()
        super().close()

    def stats(self) -> dict:
        return {**super().stats(), "late_messages": self.pacer.late, "late_ms_max": self.pacer.late_ns_max / 1e6}

    def _take_rewards(self, block: bool) -> None:
        while True:
            try:
                _, reward = self.next_message() if block else self.poll_message()
            except queue.Empty:
                return
            k = reward.iteration // self.n
            self.rewarded.setdefault(k, set()).add(reward.iteration)
            if block:
                return

    def _wait_rewards(self, k: int) -> None:
        """Until the rewards of fixation k are back (the encoder skips none of them in
        lock-step; in real time only the newest fixation is sure to be scored)."""
        while len(self.rewarded.get(k, ())) < self.n:
            self._take_rewards(block=True)


class EncoderNode(Node):
    """Address filter, event windows and the encoder (GASSOM), or the event encoder on the
    buffers themselves: scores the torsion commands."""
    name = "encoder"
    # one subscriber for all the sensor's keys: zenoh may run the callbacks of different
    # subscribers on different threads, and the address filter needs the sensor's order
    subscribes = ("aec/sensor/**", KEYS["torsion"])
    accepts = (EventPacket, SaccadeMarker, TorsionCommand)
    peers = ("sensor", "controller")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        use_threads(self.config.threads)
        self.address_filter = build_address_filter(self.config)
        self.encoder = build_encoder(self.config)
        self.scoring = build_event_scoring(self.config, self.encoder)
        self.post_window_us = post_window_us(self.config)
        self.commands: dict[int, dict[int, TorsionCommand]] = {}
        self.guard = CommandGuard(self.n, self.controller_identity)
        self.ready: dict[int, object] = {}   # fixation -> FixationEvents with its post slices whole
        self._post = None                    # (fixation, end of its post-saccadic window, {eye: reach})
        self._skipping = -1                  # real time: the fixation whose packets were superseded
        self.scored = -1

    def run_from(self, fixation: int) -> None:
        while self.scored < self.fixations - 1:
            t_ns, message = self.next_message()
            if isinstance(message, SaccadeMarker):
                accepted = self.address_filter.on_marker(message)
                if accepted:
                    self.guard.on_announced(message.fixation)
                if accepted and message.kind == "plan" and self._post is not None:
                    k = self._post[0]
                    if k == self._skipping:
                        self.drop("skipped_late", f"fixation {k}: a newer one was announced (its packets superseded)")
                    else:
                        self.drop("incomplete_fixation", f"fixation {k}: post-saccadic packets missing "
                                                         "(dropped in the inbox)")
                    self._post = None
                if accepted and message.kind == "offset":
                    self._post = (message.fixation, message.t_us + self.post_window_us, dict.fromkeys(EYES, -1))
            elif isinstance(message, EventPacket):
                self._on_packet(t_ns, message)
            else:
                self._on_command(message)
            self._score_ready()

    def _superseded(self) -> bool:
        """Real time: the fixation the address filter fills is two older than the newest plan
        heard, so a newer one will be scored instead and its packets are dropped undecoded (a
        consumer behind its stream catches up by a fixation at a time). One older is not enough:
        the next plan follows a fixation's last packets at once."""
        if self.clock == "realtime" and self.inbox.newest_plan >= self.address_filter.fixation + 2:
            self._skipping = self.address_filter.fixation
            return True
        return False

    def _on_packet(self, t_ns: int, packet: EventPacket) -> None:
        t0 = time.perf_counter()
        self.address_filter.on_events(packet)
        if self._post is not None and packet.eye in EYES:
            k, end_us, reach = self._post
            reach[packet.eye] = max(reach[packet.eye], packet.t_end_us)
            if min(reach.values()) >= end_us:
                self.ready[k] = self.address_filter.fixation_events()
                self._post = None
                while len(self.ready) > READY_FIXATIONS:  # real time, a stalled controller: the oldest go
                    old = min(self.ready)
                    self.ready.pop(old)
                    self.commands.pop(old, None)
                    self.drop("skipped_late", f"fixation {old}: {READY_FIXATIONS} newer ones wait for commands")
                self.stamp(k, "post_received_ns", t_ns)
                self.stamp(k, "filter_s", time.perf_counter() - t0)

    def _on_command(self, command: TorsionCommand) -> None:
        checked = self.guard.check(command)
        if isinstance(checked, Rejection):
            self.drop(checked.reason, checked.detail)
        else:
            self.commands.setdefault(command.fixation, {})[command.iteration] = command

    def _score_ready(self) -> None:
        complete = sorted(k for k in self.ready if len(self.commands.get(k, ())) == self.n)
        if not complete:
            return
        if self.clock == "realtime":  # catch up: the newest, the ones before it are skipped
            for k in complete[:-1] + [k for k in self.ready if k < complete[-1] and k not in complete]:
                self.drop("skipped_late", f"fixation {k}: a newer one is ready")
                self.ready.pop(k, None)
                self.commands.pop(k, None)
            complete = complete[-1:]
        for k in complete:
            self._score(k, self.ready.pop(k), self.commands.pop(k))

    def _score(self, k: int, buffers, commands: dict) -> None:
        ordered = [commands[k * self.n + i] for i in range(self.n)]
        before = {**self.encoder.seconds, **self.scoring.seconds}
        for reward in self.scoring.score(buffers, ordered):
            self.publish(reward)
        self.stamp(k, "rewards_published_ns")
        spent = {s: v - before[s] for s, v in {**self.encoder.seconds, **self.scoring.seconds}.items()}
        self.stamp(k, "encode_s", spent["windows"] + spent["encode"])
        self.stamp(k, "gassom_s", spent["gassom"])
        self.scored = k
        self.guard.on_scored(k)
        for older in [j for j in self.commands if j < k]:  # of fixations never complete: not needed
            self.commands.pop(older)
        self.completed[k] += 1
        self.reached(k + 1)

    def stats(self) -> dict:
        return {**super().stats(), "address_filter": self.address_filter.counts()}

    def stage_state(self) -> dict:
        return {**self.encoder.state_dict(), "address_filter": self.address_filter.state_dict(),
                "command_guard": {"last_seq": self.guard.last_seq}}

    def load_stage_state(self, state: dict) -> None:
        self.encoder.load_state_dict(state)
        self.address_filter.load_state_dict(state["address_filter"])
        # The guard goes back to the boundary, so that the fixations after it, sent again with
        # the same ids, are not refused as stale; its newest command number never goes back
        # (the checkpoint's, or this process's if newer): a controller that rewinds numbers
        # on, a restarted one from its later start time, so only replays are refused.
        self.guard.rewind(int(state["fixation"]), int(state["command_guard"]["last_seq"]))
        self.commands.clear()
        self.ready.clear()
        self._post = None
        self.scored = int(state["fixation"]) - 1


class ControllerNode(Node):
    """The two torsion policies and their natural-gradient learner: torsion commands on the
    post-saccadic joints, an update on their rewards."""
    name = "controller"
    subscribes = (KEYS["joints"], KEYS["reward"])
    accepts = (Joints, Reward)
    peers = ("sensor", "encoder")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        torch.set_num_threads(1)  # two 3-input MLPs: a thread pool would only add latency
        self.controller = build_controller(self.config)
        # numbered from the start time (us): a restarted controller's commands are newer
        self.numbering = CommandNumbering(self.controller_identity, time.time_ns() // 1000)
        self.history = TrainingHistory(self.config)
        self.pre_joints: dict[int, Joints] = {}
        self.waiting: deque = deque()        # post-saccadic Joints not yet commanded
        self.rewards: dict[int, dict] = {}   # fixation -> {iteration: Reward} so far
        self.learned = -1
        self.wall_seconds = 0.0
        self.stage_seconds = {"sample": 0.0, "policy": 0.0}

    def picture_stage(self):
        from .pictures import HeadPose
        return HeadPose(self.config.offset_deg, self.config.baseline_mm / 1000, latched=False)

    def run_from(self, fixation: int) -> None:
        started = time.perf_counter()
        try:
            while self.learned < self.fixations - 1:
                _, message = self.next_message()
                if isinstance(message, Joints):
                    self._on_joints(message)
                else:
                    self._on_reward(message)
                # lock-step: command k + 1 only after learning k, as the embedded loop does
                while self.waiting and (self.clock == "realtime" or not self.controller.pending):
                    self._command(self.waiting.popleft())
        finally:
            self.wall_seconds += time.perf_counter() - started

    def _on_joints(self, joints: Joints) -> None:
        if not np.all(np.isfinite(joints.as_array())):
            self.drop("non_finite", f"joints of fixation {joints.fixation}: {joints.as_array()}")
        elif joints.phase == "pre":
            self.pre_joints[joints.fixation] = joints
            self.draw(joints)
        elif joints.phase != "post" or joints.fixation not in self.pre_joints:
            self.drop("bad_joints", f"{joints.phase!r} joints of fixation {joints.fixation} "
                                    "without the pre-saccadic ones")
        else:
            self.waiting.append(joints)
            self.draw(joints)

    def _command(self, joints: Joints) -> None:
        t0 = time.perf_counter()
        for command in self.controller.commands(self.pre_joints.pop(joints.fixation), joints):
            self.publish(self.numbering.number(command))
            self.draw(command)
        self.rewards[joints.fixation] = {}
        self.stage_seconds["sample"] += time.perf_counter() - t0

    def _on_reward(self, reward: Reward) -> None:
        k = reward.iteration // self.n
        if not math.isfinite(reward.reward):
            self.drop("non_finite", f"reward of iteration {reward.iteration}: {reward.reward}")
        elif k not in self.controller.pending:
            self.drop("unknown_iteration", f"reward for iteration {reward.iteration}: no samples pending")
        else:
            rewards = self.rewards[k]
            rewards[reward.iteration] = reward
            if len(rewards) == self.n:
                self.stamp(k, "rewards_received_ns")
                self._learn(k, list(self.rewards.pop(k).values()))

    def _learn(self, k: int, rewards: list) -> None:
        t0 = time.perf_counter()
        samples = self.controller.learn(rewards)
        self.history.record_fixation(samples.state_post, [r.reward for r in sorted(rewards, key=lambda r: r.iteration)],
                                     self.controller.actors)
        dt = time.perf_counter() - t0
        self.stage_seconds["policy"] += dt
        self.stamp(k, "updated_ns")
        self.stamp(k, "policy_s", dt)
        self.learned = k
        for older in self.controller.forget(before=k):  # real time: their rewards were skipped
            self.drop("unrewarded", f"fixation {older}: the encoder skipped it")
            self.rewards.pop(older, None)
        self.completed[k] += 1
        self.reached(k + 1)

    def state_dict(self) -> dict:
        """As the embedded trainer's, less the stages this node does not run."""
        return {"format": "aec-events-controller/1", "config": self.config.to_dict(),
                **self.controller.state_dict(), **self.history.state_dict(),
                "stage_seconds": dict(self.stage_seconds), "wall_seconds": self.wall_seconds}

    def stage_state(self) -> dict:
        state = self.state_dict()
        del state["format"], state["config"]  # the checkpoint's own
        return state

    def load_stage_state(self, state: dict) -> None:
        self.controller.load_state_dict(state)
        self.controller.pending.clear()
        self.restart_pictures()
        self.history.load_state_dict(state)
        self.stage_seconds.update(state["stage_seconds"])
        self.wall_seconds = float(state["wall_seconds"])
        self.pre_joints.clear()
        self.waiting.clear()
        self.rewards.clear()
        self.learned = int(state["fixation"]) - 1


NODE_CLASSES = {"sensor": SensorNode, "encoder": EncoderNode, "controller": ControllerNode}


def run_node(name: str, config: TrainConfig, *, listen=(), connect=(), clock: str = "lockstep",
             wait_s: float = 60.0, out_dir: Path | None = None, stats_path: Path | None = None,
             ros_domain: int | None = None, secure=None, images: bool = False,
             restartable: bool = False, resume: bool = False, epoch: int = 0) -> dict:
    """Open the session (``secure``: a ``security.SecureConfig``, for TLS and access control),
    run the node to the end of the run, write its outputs; its stats. ``ros_domain``: appear as
    the ROS 2 node /aec/<name> on that domain (rmw_zenoh's format); ``images``: publish its
    pictures too; ``restartable``: take part in restarts (docs/processes.md), checkpoints in
    ``out_dir``; ``resume``: this is a restart, from the newest of them, in epoch ``epoch``."""
    checkpoints = None
    if restartable or resume:
        if out_dir is None:
            raise ConfigError(f"{name}: a restartable node keeps its checkpoints under --out")
        if ros_domain is not None:
            raise ConfigError(f"{name}: {ROS_REFUSED}")
        checkpoints = NodeCheckpoints(out_dir / CHECKPOINT_DIR, name)
    session = connect_session(name, listen, connect, wait_s, secure)
    ros = None if ros_domain is None else RosNode(session, ros_domain, name)
    identity = secure.controller_identity if secure is not None else CONTROLLER_IDENTITY
    node = NODE_CLASSES[name](config, session, clock=clock, wait_s=wait_s, ros=ros,
                              controller_identity=identity, images=images, checkpoints=checkpoints, epoch=epoch)
    try:
        if resume:
            node.resume()
        elif checkpoints is not None and checkpoints.clear():
            node.log(f"removed its checkpoints of an earlier run in {checkpoints.folder}")
        node.log(f"up ({clock}), waiting for {', '.join(node.peers)}")
        node.run()
        node.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            _write_outputs(node, out_dir)
        dropped = ", ".join(f"{k} {v}" for k, v in sorted(node.dropped.items())) or "none"
        node.log(f"done: {node.fixations} fixations; dropped: {dropped}")
        return node.stats()
    finally:
        if stats_path is not None:
            node.write_stats(stats_path)
        node.close()
        if ros is not None:
            ros.close()
        session.close()


def _write_outputs(node: Node, out_dir: Path) -> None:
    from .checkpoint import write_checkpoint
    from .policy_file import save_policy
    if isinstance(node, ControllerNode):
        save_policy(node, out_dir / "policy.pt")
    elif isinstance(node, EncoderNode):
        write_checkpoint(out_dir / "encoder.pt", {"format": "aec-events-encoder/1",
                                                  "config": node.config.to_dict(), **node.encoder.state_dict()})
