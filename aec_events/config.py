"""Run configuration: one dataclass, validated, stored with every checkpoint and policy."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .fixation_source import SENSOR_WORKERS

INPUTS = ("events", "frames")
EVENT_INTERPOLATIONS = ("nearest", "bilinear", "smooth")  # event_encoding.count_windows
VERGENCE_SAMPLINGS = ("depth", "uniform")
TEXTURE_ORIENTATIONS = ("aligned", "random")  # as emulator.schedule
EXPLORE_PRE = ("none", "cycloversion", "both")
LEARN = ("both", "cycloversion", "cyclovergence")


class ConfigError(ValueError):
    pass


@dataclass
class TrainConfig:
    input: str = "events"
    iterations: int = 20_000
    offset_deg: float = 0.0
    motor_noise_deg: float = 0.0
    seed: int = 0
    iterations_per_fixation: int = 10
    saccades_per_scene: int = 10
    n_subspaces: int = 900
    vergence_sampling: str = "uniform"
    explore_pre: str = "cycloversion"  # which policies sample and credit the pre-saccadic torsion
    textures: str | None = None
    texture_orientation: str = "aligned"  # "random": each scene's texture turned by U(0, 360) deg
    snapshots: int = 119
    checkpoint_every: int = 5_000
    threads: int = 2
    prefetch_fixations: int = 2  # events: fixations the sensor may run ahead (0: none)
    # events: the emulated sensor runs ahead in a process of its own (or a thread: the GIL it
    # shares with the learner cost 10-15%); a recording is always read in a thread
    sensor_worker: str = "process"
    gassom: dict = field(default_factory=dict)  # overrides of GassomParams
    actor: dict = field(default_factory=dict)   # overrides of ActorParams
    sensor: dict = field(default_factory=dict)  # overrides of emulator.sensor.SensorConfig (events)
    event_interpolation: str = "smooth"  # how a remapped event address is counted (events)
    learn: str = "both"                   # the policies that learn; another is held at zero
    gassom_from: str | None = None        # start from the GASSOMs of this checkpoint
    recording: str | None = None          # events from this MCAP recording, not the emulator
    recording_window_s: list | None = None  # [start, end] s after its first message (None: all)

    def __post_init__(self):
        if self.input not in INPUTS:
            raise ConfigError(f"unknown input {self.input!r}: choose one of {', '.join(INPUTS)}")
        if self.vergence_sampling not in VERGENCE_SAMPLINGS:
            raise ConfigError(f"unknown vergence sampling {self.vergence_sampling!r}: "
                              f"choose one of {', '.join(VERGENCE_SAMPLINGS)}")
        if self.texture_orientation not in TEXTURE_ORIENTATIONS:
            raise ConfigError(f"unknown texture orientation {self.texture_orientation!r}: "
                              f"choose one of {', '.join(TEXTURE_ORIENTATIONS)}")
        if self.sensor_worker not in SENSOR_WORKERS:
            raise ConfigError(f"unknown sensor worker {self.sensor_worker!r}: "
                              f"choose one of {', '.join(SENSOR_WORKERS)}")
        if self.event_interpolation not in EVENT_INTERPOLATIONS:
            raise ConfigError(f"unknown event interpolation {self.event_interpolation!r}: "
                              f"choose one of {', '.join(EVENT_INTERPOLATIONS)}")
        if self.recording and self.input != "events":
            raise ConfigError("a recording holds events: it cannot feed --input frames")
        if self.learn not in LEARN:
            raise ConfigError(f"unknown learn {self.learn!r}: choose one of {', '.join(LEARN)}")
        if self.explore_pre not in EXPLORE_PRE:
            raise ConfigError(f"unknown explore_pre {self.explore_pre!r}: choose one of {', '.join(EXPLORE_PRE)}")
        for name in ("offset_deg", "motor_noise_deg"):
            if not np.isfinite(getattr(self, name)):
                raise ConfigError(f"{name} must be finite, got {getattr(self, name)}")
        if self.motor_noise_deg < 0:
            raise ConfigError(f"motor noise must be >= 0 deg, got {self.motor_noise_deg}")
        if self.iterations < 0:
            raise ConfigError(f"iterations must be >= 0, got {self.iterations}")
        if self.iterations_per_fixation < 2:
            raise ConfigError("iterations per fixation must be >= 2 (the fixation baseline)")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        if "input" in d:  # runs from before the option counted remapped events at the nearest pixel
            d.setdefault("event_interpolation", "nearest")
        if isinstance(d.get("explore_pre"), bool):  # files of 0.1.0 development runs
            d["explore_pre"] = "both" if d["explore_pre"] else "none"
        return cls(**d)
