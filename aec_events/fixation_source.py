"""The fixation source: what the eyes deliver for each fixation, ahead of the learner.

The schedule's next saccade and, for events, the sensor's messages for it, routed through the
address filter when the filter runs in the same process (embedded) or handed over as messages
(the sensor node). An emulated head and a recording (``recording.RecordedSensor``, which is its
own schedule) are both sources of this kind.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time

import cv2

from .messages import SaccadeMarker

SENSOR_WORKERS = ("thread", "process")  # where the sensor runs ahead of the learner (events)


def _produce_in_process(stages, items, stop) -> None:
    """A fixation source's loop in a process of its own: items (and the stage times they took)
    go to ``items`` until ``stop`` is set."""
    cv2.setNumThreads(1)
    schedule, sensor, address_filter, keep_messages = stages
    seconds: dict = {}
    source = FixationSource(schedule, sensor, address_filter, 0, seconds, keep_messages)
    source._queue, source._stop = items, stop      # its hand-over, across processes
    try:
        while not stop.is_set():
            fixation, *rest = source._produce()
            scene, textures = fixation.scene, schedule.textures
            if 0 <= scene.texture_index < len(textures) and textures[scene.texture_index] is scene.texture:
                # the learner holds the same textures: 2 MB a fixation less to pickle
                fixation = dataclasses.replace(fixation, scene=dataclasses.replace(scene, texture=None))
            item = (fixation, *rest)
            handed, _ = (item, dict(seconds)), seconds.clear()
            source._hand_over(handed)
    except BaseException as exc:  # raised in the learner's process
        items.put(exc)


class FixationSource:
    """The schedule and, for events, the sensor and address filter: what the eyes deliver for
    each fixation. None of it depends on the policies (torsion is applied downstream, by
    rendering or by address remap), so for events a thread or a process (``worker``) can run it
    ahead of the learner on the second core; items come out in the same order either way, so
    results do not change.
    ``state_dict`` is the state after the last item taken, which is what a checkpoint needs."""

    def __init__(self, schedule: Schedule, sensor=None, address_filter=None, prefetch: int = 0,
                 stage_seconds: dict | None = None, keep_messages: bool = False, worker: str = "thread"):
        if worker not in SENSOR_WORKERS:
            raise ValueError(f"worker must be one of {', '.join(SENSOR_WORKERS)}, got {worker!r}")
        self.worker = worker
        self.schedule, self.sensor, self.address_filter = schedule, sensor, address_filter
        self.keep_messages = keep_messages
        self.messages = None  # of the last item, with keep_messages (to record them)
        self.prefetch = prefetch if sensor is not None else 0
        self.stage_seconds = stage_seconds if stage_seconds is not None else {}
        self._state = self._snapshot()
        self._queue = None
        self._runner = None
        self._stop = threading.Event()

    def _produce(self):
        timer = time.perf_counter()
        fixation = self.schedule.next_fixation()
        out = messages = None
        if self.sensor is not None:
            out = messages = self.sensor.fixation_stream(fixation)
            now = time.perf_counter()
            self.stage_seconds["sensor"] = self.stage_seconds.get("sensor", 0.0) + now - timer
            if self.address_filter is not None:
                offset = max(i for i, m in enumerate(out) if isinstance(m, SaccadeMarker) and m.kind == "offset")
                for message in out[:offset]:
                    self.address_filter.handle(message)
                post = time.perf_counter()  # what follows the offset is on the latency path
                for message in out[offset:]:
                    self.address_filter.handle(message)
                out = self.address_filter.fixation_events()
                end = time.perf_counter()
                self.stage_seconds["filter"] = self.stage_seconds.get("filter", 0.0) + end - now
                self.stage_seconds["filter_post"] = self.stage_seconds.get("filter_post", 0.0) + end - post
        return fixation, out, self._snapshot(), messages if self.keep_messages else None

    def _snapshot(self) -> dict:
        state = {"schedule": self.schedule.state_dict()}
        if self.sensor is not None:
            state["sensor"] = self.sensor.state_dict()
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

    def next(self):
        """(fixation, FixationEvents with a filter, the sensor's messages without, None for frames)."""
        if self.prefetch <= 0:
            fixation, buffers, self._state, self.messages = self._produce()
            return fixation, buffers
        if self._runner is None:
            self._start_worker()
        item = self._queue.get()
        if isinstance(item, BaseException):
            raise item
        if self.worker == "process":  # the stage times come with each item, the texture does not
            (fixation, *rest), seconds = item
            if fixation.scene.texture is None:
                texture = self.schedule.textures[fixation.scene.texture_index]
                fixation = dataclasses.replace(fixation, scene=dataclasses.replace(fixation.scene, texture=texture))
            item = (fixation, *rest)
            for stage, value in seconds.items():
                self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + value
        fixation, buffers, self._state, self.messages = item
        return fixation, buffers

    def _start_worker(self) -> None:
        if self.worker == "process":
            # a process of its own: no interpreter lock shared with the learner. It starts
            # from a copy of this source's stages, which stay where the last item taken left
            # them (close() rewinds them there), so the items are the same as a thread's.
            import multiprocessing
            context = multiprocessing.get_context("spawn")
            self._queue = context.Queue(maxsize=self.prefetch)
            self._stop = context.Event()
            stages = (self.schedule, self.sensor, self.address_filter, self.keep_messages)
            self._runner = context.Process(target=_produce_in_process, name="fixation-source",
                                           args=(stages, self._queue, self._stop), daemon=True)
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
        self.schedule.load_state_dict(state["schedule"])
        if self.sensor is not None:
            self.sensor.load_state_dict(state["sensor"])
        if self.address_filter is not None:
            self.address_filter.load_state_dict(state["filter"])
        self._state = state
