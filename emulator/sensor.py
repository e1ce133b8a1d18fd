"""The event-camera head: one saccade and fixation of the schedule as a stream of messages.

For each fixation of the schedule the sensor emits, in time order (docs/conventions.md):
``Joints`` (pre-saccadic command), ``SaccadeMarker(plan)`` with the target's pixel in each eye,
one slice of fixational motion at the pre-saccadic gaze (``EventPacket`` per eye), ``onset``,
the saccade's events, ``offset``, ``Joints`` (post-saccadic command), and one slice of
fixational motion at the target. The cameras carry no torsion: torsion is applied downstream
as an address remap (paper's discussion); the right camera's orientation offset is physical.

Region of interest (``roi=True``, the training default): the DVS is emulated only on the pixels
the address filter can use (the target window during the pre-saccadic slice, the foveal window
from saccade onset on, each with a margin for the torsion remap). DVS pixels are independent,
so these are the events the full sensor would give at those addresses, apart from shot noise
elsewhere; ``roi=False`` emulates the whole 346 x 260 array (for transport and benchmarks).

An event storm (``storm_rate_hz`` > 0, ``emulator.storm``): a flickering light's events over
the whole array, whatever the region of interest, are added to every packet within the storm's
sensor-time interval; during a saccade the region of interest skips, the saccade's packet then
spans the saccade, so the storm has no gap.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from aec_events.geometry import PRINCIPAL_POINT, SENSOR_HEIGHT, SENSOR_WIDTH
from aec_events.messages import EventPacket, Joints, SaccadeMarker

from .dvs import DEFAULT_LOG_EPS, DVS
from .eye_movements import fixational_offsets_deg, saccade_path
from .head import Gaze, Head
from .renderer import project_to_eye, render
from .schedule import Fixation
from .storm import EventStorm, merge_sorted


SACCADE_MODES = ("emulate", "skip")  # SensorConfig.saccade


@dataclass
class SensorConfig:
    # one closed fixational circle: 2 px (1 deg) of radius at 63 deg/s, a microsaccade's
    # speed, and an event rate within the DAVIS346's readout (docs/departures.md)
    slice_us: int = 100_000
    subframes: int = 16             # rendered frames per slice
    fixational_radius_px: float = 2.0
    max_step_px: float = 1.0        # largest image motion between two saccade sub-frames
    roi: bool = True
    # "emulate": the region's pixels see the whole saccade; "skip" (the training default,
    # region of interest only): they start at the saccade's end, settled; the events the
    # filter would suppress are not made, which saves most of the sensor's time (docs/speed.md)
    saccade: str = "skip"
    # slices of fixational motion after the saccade: 1 (default) and the encoder scores every
    # torsion sample on it; n and sample i is scored on slice i (the unpaired alternative)
    post_slices: int = 1
    window_px: int = 110
    margin_px: int = 16             # around each window: room for the torsion remap
    dvs: dict = field(default_factory=dict)   # emulator.DVS keyword overrides (default: DAVIS346)
    # an event storm (emulator.storm): flicker events from both cameras together at this rate
    # over [storm_start_us, storm_start_us + storm_duration_us) of sensor time; 0: none
    storm_rate_hz: float = 0.0
    storm_start_us: int = 0
    storm_duration_us: int = 0

    def __post_init__(self):
        if self.saccade not in SACCADE_MODES:
            raise ValueError(f"saccade must be one of {', '.join(SACCADE_MODES)}, got {self.saccade!r}")
        for name in ("slice_us", "subframes", "post_slices", "window_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not np.isfinite(self.storm_rate_hz):
            raise ValueError(f"storm_rate_hz must be finite, got {self.storm_rate_hz}")
        if not self.max_step_px > 0:
            raise ValueError(f"max_step_px must be > 0, got {self.max_step_px}")
        for name in ("fixational_radius_px", "margin_px", "storm_rate_hz", "storm_start_us", "storm_duration_us"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def to_dict(self) -> dict:
        return asdict(self)


def roi_box(centre_px, size_px: int):
    """Integer (x0, y0, x1, y1) of a size_px square around centre_px, clipped to the sensor."""
    half = size_px / 2.0
    x0 = int(np.clip(np.floor(centre_px[0] - half + 0.5), 0, SENSOR_WIDTH - 1))
    y0 = int(np.clip(np.floor(centre_px[1] - half + 0.5), 0, SENSOR_HEIGHT - 1))
    x1 = int(np.clip(x0 + size_px, x0 + 1, SENSOR_WIDTH))
    y1 = int(np.clip(y0 + size_px, y0 + 1, SENSOR_HEIGHT))
    return x0, y0, x1, y1


class EventSensor:
    def __init__(self, head: Head, config: SensorConfig | None = None, seed: int = 0):
        self.head = head
        self.config = config or SensorConfig()
        self.rng = np.random.default_rng(seed)
        self.t_us = 0
        self.fixation_index = 0
        self._full = None  # persistent full-sensor DVS per eye (roi=False)
        self.log_eps = float(self.config.dvs.get("log_eps", DEFAULT_LOG_EPS))
        self.circle = fixational_offsets_deg(self.config.fixational_radius_px, self.config.subframes)
        cfg = self.config
        self.storm = (EventStorm(cfg.storm_rate_hz, cfg.storm_start_us, cfg.storm_duration_us, seed)
                      if cfg.storm_rate_hz > 0 else None)

    # --- rendering + DVS ----------------------------------------------------------------------
    def _new_dvs(self, box) -> DVS:
        x0, y0, x1, y1 = box
        return DVS(width=x1 - x0, height=y1 - y0, origin=(x0, y0),
                   seed=int(self.rng.integers(2 ** 63)), **self.config.dvs)

    def log_frames(self, scene, gazes, boxes) -> list[np.ndarray]:
        """Log-intensity images (n, h, w) per eye of each gaze row, each eye cut to its box:
        the log texture is warped, which spares a logarithm per pixel and frame (bilinear
        interpolation of log instead of linear intensity: a sub-texel difference)."""
        log_texture = scene.log_texture(self.log_eps)
        stacks = [np.empty((len(gazes), y1 - y0, x1 - x0), np.float32) for x0, y0, x1, y1 in boxes]
        for i, gaze in enumerate(gazes):
            for stack, (R, c), box in zip(stacks, self.head.poses(Gaze(*gaze), 0.0, 0.0), boxes):
                stack[i] = render(scene, R, c, origin_px=box[:2], size_px=(box[2] - box[0], box[3] - box[1]),
                                  texture=log_texture)
        return stacks

    def _run(self, scene, gazes, times_us, pair, scene_changed: bool = False, storm_from_us: int | None = None):
        """Emit the events of a path of gazes through ``pair`` [(dvs, box), (dvs, box)]; one
        packet per eye. Poses a DVS has already seen (times up to its last) are not re-emitted;
        after a scene change a persistent DVS restarts from the new image. With a storm, its
        events of each packet's span (from ``storm_from_us`` where given) are added."""
        dvs_previous = pair[0][0].t_previous
        t_start = int(times_us[0])
        if dvs_previous is not None and not scene_changed:
            fresh = times_us > dvs_previous
            gazes, times_us = gazes[fresh], times_us[fresh]
            t_start = min(t_start, dvs_previous)
        stacks = self.log_frames(scene, gazes, [box for _, box in pair])
        packets = []
        for name, (dvs, _), frames in zip(("left", "right"), pair, stacks):
            if scene_changed:
                dvs.reset_log(frames[0], int(times_us[0]))
            events = dvs.emit_log_many(frames[int(scene_changed):], times_us[int(scene_changed):])
            t_end, start = int(times_us[-1]), t_start
            storm_start = t_start if storm_from_us is None else min(t_start, int(storm_from_us))
            if self.storm is not None and self.storm.overlaps(storm_start, t_end):
                events, start = merge_sorted(events, self.storm.events(storm_start, t_end)), storm_start
            packets.append(EventPacket(name, start, t_end, events))
        return packets

    def dvs_pair(self, centres=None):
        """(dvs, box) per eye: fresh region-of-interest pixel arrays around ``centres``, or (with
        ``roi`` off) the persistent ones of the whole sensor."""
        if not self.config.roi:
            if self._full is None:
                box = (0, 0, SENSOR_WIDTH, SENSOR_HEIGHT)
                self._full = [(self._new_dvs(box), box) for _ in range(2)]
            return self._full
        size = self.config.window_px + 2 * self.config.margin_px
        boxes = [roi_box(centre, size) for centre in centres]
        return [(self._new_dvs(box), box) for box in boxes]

    def extent_px(self) -> float:
        """Distance of the farthest emulated pixel from the principal point (saccade sampling)."""
        if not self.config.roi:
            return float(np.hypot(*PRINCIPAL_POINT))
        return (self.config.window_px / 2 + self.config.margin_px) * np.sqrt(2)

    # --- one fixation -------------------------------------------------------------------------
    def fixation_stream(self, fixation: Fixation) -> list:
        """The messages of one saccade and the fixation after it, in time order."""
        cfg = self.config
        k = self.fixation_index
        self.fixation_index += 1
        scene = fixation.scene
        pre, post = fixation.pre_actual, fixation.post_actual
        messages = [Joints(self.t_us, *map(float, fixation.pre_commanded.as_array()), k, "pre")]
        (R_l, c_l), (R_r, c_r) = self.head.poses(pre, 0.0, 0.0)
        target_l = tuple(map(float, project_to_eye(fixation.target_m, R_l, c_l)))
        target_r = tuple(map(float, project_to_eye(fixation.target_m, R_r, c_r)))
        messages.append(SaccadeMarker("plan", self.t_us, k, target_l, target_r))

        offsets = np.c_[self.circle, np.zeros(len(self.circle))]
        pre_path, post_path = pre.as_array() + offsets, post.as_array() + offsets
        times = self._slice_times()
        messages += self._run(scene, pre_path, times, self.dvs_pair((target_l, target_r)),
                              scene_changed=fixation.scene_changed)
        self.t_us = int(times[-1])

        messages.append(SaccadeMarker("onset", self.t_us, k))
        # from the circle's end at the old gaze to its start at the new one
        gazes, times = saccade_path(Gaze(*pre_path[-1]), Gaze(*post_path[0]), cfg.max_step_px,
                                    self.extent_px())
        dvs_post = self.dvs_pair((PRINCIPAL_POINT, PRINCIPAL_POINT))
        if cfg.saccade == "emulate" or not cfg.roi:
            messages += self._run(scene, gazes, self.t_us + times, dvs_post)
        else:  # "skip": the foveal pixels start settled on the saccade's last image
            messages += self._run(scene, gazes[-1:], self.t_us + times[-1:], dvs_post, storm_from_us=self.t_us)
        self.t_us += int(times[-1])
        messages.append(SaccadeMarker("offset", self.t_us, k))
        messages.append(Joints(self.t_us, *map(float, fixation.post_commanded.as_array()), k, "post"))

        # the same pixels go on (the first pose is the saccade's end), one circle per slice
        slices = cfg.post_slices
        times = self._slice_times(slices)
        path = np.concatenate([post_path[:1]] + [post_path[1:]] * slices)
        messages += self._run(scene, path, times, dvs_post)
        self.t_us = int(times[-1])
        return messages

    def _slice_times(self, slices: int = 1) -> np.ndarray:
        cfg = self.config
        steps = np.linspace(0, slices * cfg.slice_us, slices * cfg.subframes + 1)
        return self.t_us + np.round(steps).astype(np.int64)

    def state_dict(self) -> dict:
        state = {"rng": self.rng.bit_generator.state, "t_us": self.t_us,
                 "fixation_index": self.fixation_index}
        if self.storm is not None:
            state["storm"] = self.storm.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.t_us = int(state["t_us"])
        self.fixation_index = int(state["fixation_index"])
        if self.storm is not None and "storm" in state:
            self.storm.load_state_dict(state["storm"])
