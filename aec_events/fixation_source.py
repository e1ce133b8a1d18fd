"""The fixation source: what the eyes deliver for each fixation, ahead of the learner.

Two kinds of eyes deliver fixations through one interface (``Eyes``): the emulated head
(``EmulatedHead``: the schedule's saccades and, for events, the event camera's messages) and a
recording (``recording.RecordedSensor``). ``FixationSource`` takes their deliveries one by one,
routes the events through the address filter when the filter runs in the same process (the
embedded runner) and, for events, runs all of it ahead of the learner in a thread or a process.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import threading
import time
from typing import Protocol

import cv2

from .address_filter import AddressFilter, FixationEvents
from .messages import Joints, SaccadeMarker

SENSOR_WORKERS = ("thread", "process")  # where the sensor runs ahead of the learner (events)


@dataclasses.dataclass(frozen=True)
class FixationDelivery:
    """One saccade and the fixation after it, as the eyes deliver it: the schedule's fixation
    (scene, target, gazes), the efference copy before and after the saccade, the sensor's
    messages in time order (None for frames) and, where the address filter ran in the source,
    the events it routed into the four buffers."""
    fixation: object
    joints_pre: Joints
    joints_post: Joints
    messages: list | None = None
    events: FixationEvents | None = None


class Eyes(Protocol):
    """What delivers fixations, one per call, with its state for checkpoints."""

    def deliver(self) -> FixationDelivery: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


def joints_of(messages) -> tuple[Joints, Joints]:
    """The pre- and post-saccadic ``Joints`` of one saccade's messages."""
    joints = {m.phase: m for m in messages if isinstance(m, Joints)}
    return joints["pre"], joints["post"]


class EmulatedHead:
    """The emulated head as eyes: the schedule's saccades and, with an event ``sensor``, the
    event camera's messages for each; without one (frames) the efference copy alone, at t = 0
    (rendered frames carry no sensor clock)."""

    def __init__(self, schedule, sensor=None):
        self.schedule, self.sensor = schedule, sensor

    @property
    def textures(self) -> list:
        return self.schedule.textures

    def deliver(self) -> FixationDelivery:
        fixation = self.schedule.next_fixation()
        if self.sensor is None:
            k = self.schedule.saccade_index - 1
            return FixationDelivery(fixation, Joints(0, *map(float, fixation.pre_commanded.as_array()), k, "pre"),
                                    Joints(0, *map(float, fixation.post_commanded.as_array()), k, "post"))
        messages = self.sensor.fixation_stream(fixation)
        return FixationDelivery(fixation, *joints_of(messages), messages)

    def state_dict(self) -> dict:
        state = {"schedule": self.schedule.state_dict()}
        if self.sensor is not None:
            state["sensor"] = self.sensor.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.schedule.load_state_dict(state["schedule"])
        if self.sensor is not None:
            self.sensor.load_state_dict(state["sensor"])


class SensorWorkerError(RuntimeError):
    """The process running the eyes ahead of the learner is gone."""


class _UntilParentGone:
    """A stop event that is also set once the process that started this one is gone: a learner
    killed (SIGKILL, SIGTERM) cannot set it, and its worker must not outlive it."""

    def __init__(self, stop):
        self.stop, self.parent = stop, os.getppid()

    def is_set(self) -> bool:
        return self.stop.is_set() or os.getppid() != self.parent


def _produce_in_process(eyes, address_filter, keep_messages, items, stop) -> None:
    """A fixation source's loop in a process of its own: deliveries (and the stage times they
    took) go to ``items`` until ``stop`` is set. One core: OpenCV's pool and numpy's BLAS would
    each take every core, and spin on a busy one."""
    from threadpoolctl import threadpool_limits
    cv2.setNumThreads(1)
    threadpool_limits(1, user_api="blas")
    stop = _UntilParentGone(stop)
    seconds: dict = {}
    source = FixationSource(eyes, address_filter, 0, seconds, keep_messages)
    source._queue, source._stop = items, stop      # its hand-over, across processes
    textures = eyes.textures
    try:
        while not stop.is_set():
            delivery, state = source._produce()
            scene = delivery.fixation.scene
            if 0 <= scene.texture_index < len(textures) and textures[scene.texture_index] is scene.texture:
                # the learner holds the same textures: 2 MB a fixation less to pickle
                fixation = dataclasses.replace(delivery.fixation, scene=dataclasses.replace(scene, texture=None))
                delivery = dataclasses.replace(delivery, fixation=fixation)
            handed, _ = ((delivery, state), dict(seconds)), seconds.clear()
            source._hand_over(handed)
    except BaseException as exc:  # raised in the learner's process
        items.put(exc)


class FixationSource:
    """The eyes and, where it runs here, the address filter: what the eyes deliver for each
    fixation. None of it depends on the policies (torsion is applied downstream, by rendering
    or by address remap), so a thread or a process (``worker``) can run it ``prefetch``
    fixations ahead of the learner on the second core; deliveries come out in the same order
    either way, so results do not change. ``keep_messages``: deliveries keep the sensor's
    messages even when the address filter consumed them (to record them).
    ``state_dict`` is the state after the last delivery taken, which is what a checkpoint needs."""

    def __init__(self, eyes: Eyes, address_filter: AddressFilter | None = None, prefetch: int = 0,
                 stage_seconds: dict | None = None, keep_messages: bool = False, worker: str = "thread"):
        if worker not in SENSOR_WORKERS:
            raise ValueError(f"worker must be one of {', '.join(SENSOR_WORKERS)}, got {worker!r}")
        self.worker = worker
        self.eyes, self.address_filter = eyes, address_filter
        self.keep_messages = keep_messages
        self.prefetch = prefetch
        self.stage_seconds = stage_seconds if stage_seconds is not None else {}
        self._state = self._snapshot()
        self._queue = None
        self._runner = None
        self._stop = threading.Event()

    def _add_seconds(self, stage: str, seconds: float) -> None:
        self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + seconds

    def _produce(self) -> tuple[FixationDelivery, dict]:
        timer = time.perf_counter()
        delivery = self.eyes.deliver()
        now = time.perf_counter()
        if delivery.messages is not None:
            self._add_seconds("sensor", now - timer)
        if self.address_filter is not None and delivery.messages is not None:
            messages = delivery.messages
            offset = max(i for i, m in enumerate(messages) if isinstance(m, SaccadeMarker) and m.kind == "offset")
            for message in messages[:offset]:
                self.address_filter.handle(message)
            post = time.perf_counter()  # what follows the offset is on the latency path
            for message in messages[offset:]:
                self.address_filter.handle(message)
            delivery = dataclasses.replace(delivery, events=self.address_filter.fixation_events(),
                                           messages=messages if self.keep_messages else None)
            end = time.perf_counter()
            self._add_seconds("filter", end - now)
            self._add_seconds("filter_post", end - post)
        return delivery, self._snapshot()

    def _snapshot(self) -> dict:
        state = self.eyes.state_dict()
        if self.address_filter is not None:
            state["filter"] = self.address_filter.state_dict()
        return state

    def _worker(self):
        try:
            while not self._stop.is_set():
                self._hand_over(self._produce())
        except BaseException as exc:  # handed to the consumer, raised there
            self._hand_over(exc)

    def _hand_over(self, item) -> None:
        """Queue an item, giving up when the source is being closed (no consumer left)."""
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def next(self) -> FixationDelivery:
        """The next fixation's delivery."""
        if self.prefetch <= 0:
            delivery, self._state = self._produce()
            return delivery
        if self._runner is None:
            self._start_worker()
        item = self._take()
        if isinstance(item, BaseException):
            raise item
        if self.worker == "process":  # the stage times come with each item, the texture does not
            item, seconds = item
            delivery = item[0]
            scene = delivery.fixation.scene
            if scene.texture is None:
                scene = dataclasses.replace(scene, texture=self.eyes.textures[scene.texture_index])
                item = (dataclasses.replace(delivery, fixation=dataclasses.replace(delivery.fixation, scene=scene)),
                        item[1])
            for stage, value in seconds.items():
                self._add_seconds(stage, value)
        delivery, self._state = item
        return delivery

    def _take(self):
        """The worker's next item; a worker process that died without one (killed, out of
        memory, failed to start) is an error naming its exit code, not a wait for ever."""
        if self.worker != "process":
            return self._queue.get()
        while True:
            try:
                return self._queue.get(timeout=1.0)
            except queue.Empty:
                if not self._runner.is_alive():
                    code = self._runner.exitcode
                    self._runner = None
                    raise SensorWorkerError(f"the sensor process died (exit code {code}) before "
                                            "delivering the next fixation") from None

    def _start_worker(self) -> None:
        if self.worker == "process":
            # a process of its own: no interpreter lock shared with the learner. It starts
            # from a copy of this source's stages, which stay where the last item taken left
            # them (close() rewinds them there), so the items are the same as a thread's.
            import multiprocessing
            context = multiprocessing.get_context("spawn")
            self._queue = context.Queue(maxsize=self.prefetch)
            self._stop = context.Event()
            self._runner = context.Process(target=_produce_in_process, name="fixation-source",
                                           args=(self.eyes, self.address_filter, self.keep_messages,
                                                 self._queue, self._stop), daemon=True)
            self._runner.start()
            return
        self._queue = queue.Queue(maxsize=self.prefetch)
        self._stop.clear()
        self._runner = threading.Thread(target=self._worker, name="fixation-source", daemon=True)
        self._runner.start()

    def close(self) -> None:
        """Stop the worker; items it made ahead are dropped and the state rewinds to the last
        item taken, so training can go on (or resume) exactly where it was."""
        if self._runner is not None:
            self._stop.set()
            if self.worker == "process":
                while self._runner.is_alive():  # a blocked put lets go once the queue drains
                    try:
                        self._queue.get(timeout=0.05)
                    except queue.Empty:
                        pass
                self._queue.close()
                self._stop = threading.Event()
            self._runner.join()
            self._runner = None
            self.load_state_dict(self._state)

    def state_dict(self) -> dict:
        return self._state

    def load_state_dict(self, state: dict) -> None:
        self.eyes.load_state_dict(state)
        if self.address_filter is not None:
            self.address_filter.load_state_dict(state["filter"])
        self._state = state
