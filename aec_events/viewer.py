"""``aec-events view``: a run as a person looks at it, in Rerun's viewer (docs/viewing.md).

``RunView`` takes the run's messages, from a recording or live from zenoh, and returns what to
draw (``Drawn``): both eyes' events as images (``pictures.EventFrames``), each fixation's
address-filter windows as the encoder counts them, the torsion commands with Listing's law L2
beside them, and the rewards. ``PolicyFiles`` watches a run folder's checkpoint or policy file
and draws the learned policies against Listing's law (``plots.plot_policies``) and their RMSE
over training each time it changes. ``RerunSink`` logs what is drawn to a Rerun recording
stream, which Rerun's web viewer shows in a browser (served by the SDK itself on this machine,
nothing from the internet) or which is saved as an ``.rrd`` file.
"""

from __future__ import annotations

import queue
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .address_filter import AddressFilter
from .geometry import listing_l2
from .messages import EYES, PICTURES, EventImage, EventPacket, Joints, Reward, SaccadeMarker, TorsionCommand
from .pictures import EventFrames

WEB_PORT, GRPC_PORT = 9090, 9876    # Rerun's own defaults
WINDOW_PHASES = ("pre", "post")
POLL_S = 2.0                        # how often a run folder's files are looked at


@dataclass(frozen=True)
class Drawn:
    """One thing to draw at entity ``path``: an image (H x W x 3 or H x W uint8), a PNG's bytes,
    or a scalar, at sensor time ``t_us`` and/or training ``iteration``; with neither it is
    static: the newest replaces the one before, whatever the time shown."""
    path: str
    t_us: int | None = None
    iteration: int | None = None
    image: np.ndarray | None = None
    png: bytes | None = None
    value: float | None = None


def window_image(counts: np.ndarray) -> np.ndarray:
    """A count window as a grey image: 0 black, the window's largest count white."""
    top = float(counts.max()) if counts.size else 0.0
    return np.zeros(counts.shape, np.uint8) if top <= 0 else np.round(255 * counts / top).astype(np.uint8)


class RunView:
    """A run's messages -> what to draw. Pictures in the stream (nodes with ``--images``, a
    recording's) are left out: the view draws its own from the events. ``offset_deg``: the
    run's camera offset, which L2's cyclovergence target includes."""

    def __init__(self, offset_deg: float = 0.0, address_filter: AddressFilter | None = None):
        self.offset_deg = float(offset_deg)
        self.frames = EventFrames()
        self.filter = address_filter or AddressFilter()
        self.gaze: Joints | None = None          # the latest commanded gaze
        self.first_command: TorsionCommand | None = None  # of the fixation in the filter
        self.in_fixation = False

    def take(self, message) -> list[Drawn]:
        if isinstance(message, PICTURES):
            return []
        if isinstance(message, EventPacket):
            self.filter.on_events(message)
            return self._events(self.frames.take(message))
        if isinstance(message, SaccadeMarker):
            out = self._windows() if message.kind == "plan" else []  # before the filter starts anew
            if self.filter.on_marker(message) and message.kind == "plan":
                self.in_fixation = True
            return out
        if isinstance(message, Joints):
            self.gaze = message
            return []
        if isinstance(message, TorsionCommand):
            if self.first_command is None or self.first_command.fixation != message.fixation:
                self.first_command = message
            return self._torsion(message)
        if isinstance(message, Reward):
            return [Drawn("reward", t_us=message.t_us, iteration=message.iteration, value=message.reward)]
        return []

    def flush(self) -> list[Drawn]:
        """What the end of the stream completes: the last images and windows."""
        return self._events(self.frames.flush()) + self._windows()

    @staticmethod
    def _events(pictures) -> list[Drawn]:
        return [Drawn(f"eyes/{image.eye}/events", t_us=image.t_us, image=image.rgb)
                for image in pictures if isinstance(image, EventImage)]

    def _torsion(self, command: TorsionCommand) -> list[Drawn]:
        drawn = [("torsion/cycloversion", command.cycloversion), ("torsion/cyclovergence", command.cyclovergence)]
        if self.gaze is not None:  # what Listing's law asks at the commanded gaze
            cs, cg = listing_l2(self.gaze.version, self.gaze.tilt, self.gaze.vergence, self.offset_deg)
            drawn += [("torsion/cycloversion_l2", float(cs)), ("torsion/cyclovergence_l2", float(cg))]
        return [Drawn(path, t_us=command.t_us, iteration=command.iteration, value=value) for path, value in drawn]

    def _windows(self) -> list[Drawn]:
        """The finished fixation's four windows [L pre, L post, R pre, R post], counted as the
        encoder counts them for its first torsion command (zero torsion without one)."""
        from .event_windows import fixation_windows
        if not self.in_fixation:
            return []
        fixation = self.filter.fixation_events()
        command = self.first_command if self.first_command is not None and \
            self.first_command.fixation == fixation.fixation else TorsionCommand(0, 0, 0.0, 0.0)
        windows = fixation_windows(fixation, [command])[:, 0]
        t_us = int(max([fixation.post_start_us] + [int(e["t"][-1]) for e in (fixation.post_left, fixation.post_right)
                                                    if len(e)]))
        self.in_fixation = False
        return [Drawn(f"windows/{eye}/{phase}", t_us=t_us, image=window_image(windows[2 * i + j]))
                for i, eye in enumerate(EYES) for j, phase in enumerate(WINDOW_PHASES)]


class PolicyFiles:
    """A run folder's learned policies, drawn each time its ``checkpoint.pt`` (``train``) or
    ``policy.pt`` (the end of ``train`` or ``up``) changes: ``policies.png`` as ``train``
    draws it (``plots.plot_policies``: the policies against Listing's law, their RMSE to L2 over
    training so far, the vergence visited), the newest replacing the one before."""

    NAMES = ("checkpoint.pt", "policy.pt")

    def __init__(self, folder):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(f"{self.folder}: no such run folder")
        self.seen: dict[str, float] = {}

    def poll(self) -> list[Drawn]:
        for name in self.NAMES:
            path = self.folder / name
            try:
                stamp = path.stat().st_mtime
            except OSError:
                continue
            if self.seen.get(name) != stamp:
                self.seen[name] = stamp
                return self._draw(path)
        return []

    def _draw(self, path: Path) -> list[Drawn]:
        import tempfile
        from .checkpoint import CheckpointError
        from .plots import plot_policies
        from .policy_file import load_policy
        try:
            policy = load_policy(path)
        except (CheckpointError, OSError, EOFError, RuntimeError):  # being written: the next poll
            self.seen.pop(path.name, None)
            return []
        with tempfile.TemporaryDirectory() as folder:
            plot_policies(policy, Path(folder) / "policies.png")
            return [Drawn("policies", png=(Path(folder) / "policies.png").read_bytes())]


def blueprint():
    """The layout: the two eyes' events on top; the windows, torsion, reward and policies
    below."""
    import rerun.blueprint as rrb
    windows = [rrb.Spatial2DView(origin=f"windows/{eye}/{phase}", name=f"{eye} {phase}")
               for eye in EYES for phase in WINDOW_PHASES]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*[rrb.Spatial2DView(origin=f"eyes/{eye}", name=f"{eye} eye events") for eye in EYES]),
            rrb.Horizontal(rrb.Grid(*windows, name="address filter windows"),
                           rrb.TimeSeriesView(origin="torsion", name="torsion (deg)"),
                           rrb.TimeSeriesView(origin="reward", name="reward"),
                           rrb.Spatial2DView(origin="policies", name="policies")),
            row_shares=[3, 2]),
        rrb.TimePanel(timeline="sensor"), collapse_panels=True)


def import_rerun():
    try:
        import rerun
    except ImportError:
        raise RuntimeError("aec-events view needs the Rerun SDK: pip install 'aec-events[view]' "
                           "(rerun-sdk)") from None
    return rerun


class RerunSink:
    """Logs what is drawn to a Rerun recording stream: images and PNGs at their entity paths,
    scalars as time series, on the ``sensor`` (seconds of the sensor clock) and ``iteration``
    timelines."""

    def __init__(self, stream):
        self.stream = stream
        self.logged = 0

    def log(self, drawn: list[Drawn]) -> None:
        rr = import_rerun()
        for item in drawn:
            self.stream.reset_time()
            if item.t_us is not None:
                self.stream.set_time("sensor", duration=item.t_us * 1e-6)
            if item.iteration is not None:
                self.stream.set_time("iteration", sequence=item.iteration)
            static = item.t_us is None and item.iteration is None
            if item.image is not None:
                self.stream.log(item.path, rr.Image(item.image), static=static)
            elif item.png is not None:
                self.stream.log(item.path, rr.EncodedImage(contents=item.png, media_type="image/png"), static=static)
            else:
                self.stream.log(item.path, rr.Scalars(item.value), static=static)
            self.logged += 1


def open_stream(save: Path | None, web_port: int, grpc_port: int, log=print):
    """A Rerun recording stream: saved to an ``.rrd`` file, or served over gRPC with the web
    viewer on ``web_port`` (its URL logged)."""
    import urllib.parse
    rr = import_rerun()
    stream = rr.RecordingStream("aec-events")
    if save is not None:
        stream.save(str(save), default_blueprint=blueprint())
        return stream
    uri = stream.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint())
    rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
    log(f"viewer at http://127.0.0.1:{web_port}/?url={urllib.parse.quote(uri, safe='')}")
    return stream


def view_recording(path, sink: RerunSink, run: PolicyFiles | None = None) -> dict:
    """Draw a whole recording (and a run folder's policies)."""
    from .recording import RecordingReader
    with RecordingReader(path) as reader:
        config = reader.info.get("config") or {}
        view = RunView(float(config.get("offset_deg") or 0.0))
        for _, message, _ in reader.messages():
            sink.log(view.take(message))
    sink.log(view.flush() + (run.poll() if run is not None else []))
    return {"logged": sink.logged}


def view_live(session, sink: RerunSink, offset_deg: float = 0.0, run: PolicyFiles | None = None,
              duration_s: float | None = None, idle_s: float | None = None, ros_domain: int | None = None) -> dict:
    """Draw what comes on ``aec/**`` (with ``ros_domain``, on rmw_zenoh's keys of its topics) until
    Ctrl-C, ``duration_s``, or ``idle_s`` without a sample after the first (and a run folder's
    policies, looked at every ``POLL_S``)."""
    from .codec import MessageDecoder
    from .ros_zenoh import RosNode
    from .transport import ALIVE, declare_subscriber, sample_message
    inbox: queue.Queue = queue.Queue()
    decoder = MessageDecoder()  # one EVT 3.0 decoder per key, in zenoh's callback thread
    ros = None if ros_domain is None else RosNode(session, ros_domain, "view")
    subscriber = declare_subscriber(session, "aec/**", lambda sample: inbox.put(sample_message(sample, decoder)[0]),
                                    ros)
    token = session.liveliness().declare_token(f"{ALIVE}/view")  # after the subscriber, as the recorder's
    view = RunView(offset_deg)
    start = last = time.monotonic()
    heard, polled = False, 0.0
    try:
        while duration_s is None or time.monotonic() - start < duration_s:
            try:
                message = inbox.get(timeout=0.1)
                heard, last = True, time.monotonic()
                if message is not None:
                    sink.log(view.take(message))
            except queue.Empty:
                if idle_s is not None and heard and time.monotonic() - last >= idle_s:
                    break
            if run is not None and time.monotonic() - polled >= POLL_S:
                sink.log(run.poll())
                polled = time.monotonic()
    except KeyboardInterrupt:
        pass
    finally:
        token.undeclare()
        subscriber.undeclare()
        if ros is not None:
            ros.close()
    sink.log(view.flush())
    return {"logged": sink.logged}


def view_live_files(sink: RerunSink, run: PolicyFiles, duration_s: float | None = None) -> dict:
    """Draw a run folder's policies as they change (a ``train`` run, which has no zenoh), until
    Ctrl-C or ``duration_s``."""
    start = time.monotonic()
    try:
        while duration_s is None or time.monotonic() - start < duration_s:
            sink.log(run.poll())
            time.sleep(POLL_S)
    except KeyboardInterrupt:
        pass
    return {"logged": sink.logged}


def serve_forever(log=print) -> None:
    """Keep the viewer served until Ctrl-C (the SDK's servers live as long as this process)."""
    log("serving; Ctrl-C to stop")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def log_line(line: str) -> None:
    print(f"aec-events view: {line}", file=sys.stderr, flush=True)
