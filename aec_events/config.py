"""Run configuration: one dataclass, validated, stored with every checkpoint and policy.

Every field carries its help text in its metadata, and the fields that are options of a run
(``aec-events train``, ``up``, ``record``) their flag and choices too: the command line is
derived from these fields (``cli.add_run_options``), so a default or a choice changes in one
place. Validation runs when a config is made (``__post_init__``), from Python as from the
command line: an unknown override key, a value of the wrong type or an invalid value is one
``ConfigError`` naming the field and the key. Each choice list is the one of the module that
implements the choice.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import sys
import types
import typing
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from emulator.dvs import DVS
from emulator.schedule import SACCADE_FIELDS, SCENE_ORDERS, TEXTURE_ORIENTATIONS, VERGENCE_SAMPLINGS
from emulator.sensor import SensorConfig

from .controller import EXPLORED, LEARNED, POLICIES
from .event_encoder import ENCODERS, STREAMING_ENCODERS, EventEncoderParams
from .event_windows import INTERPOLATIONS
from .fixation_source import SENSOR_WORKERS
from .gassom import GassomParams
from .learner import ESTIMATORS, ActorParams

INPUTS = ("events", "frames")
# the keyword overrides of emulator.DVS a run may set (the size, origin and seed are the sensor's)
DVS_KEYS = tuple(name for name in inspect.signature(DVS).parameters
                 if name not in ("width", "height", "origin", "seed"))
# GassomParams fields the run sets itself: not overrides
GASSOM_SET_BY_RUN = {"n_subspaces": "the run's n_subspaces, --subspaces",
                     "dim": "the input vectors' dimension, fixed by the encoding"}
# fields that files of earlier versions hold and this one dropped: ignored on reading
RETIRED_KEYS: frozenset[str] = frozenset()
# fields every version's to_dict wrote (and a config written by hand seldom holds): a file
# with them is a run's own, whose missing fields are options it predates
WRITTEN_KEYS = frozenset({"iterations_per_fixation", "saccades_per_scene", "snapshots"})


class ConfigError(ValueError):
    pass


def option(default, help: str, *, cli: bool = True, flag: str | None = None, choices=None,
           metavar: str | None = None, cli_default=...):
    """A field of the run configuration with its help text. ``cli``: it is an option of a run
    (flag ``--name-with-dashes`` unless ``flag``); ``cli_default``: the parser's default where
    it is not the field's (None: not given, resolved by the command)."""
    metadata = {"help": help, "cli": cli, "flag": flag, "choices": choices, "metavar": metavar}
    if cli_default is not ...:
        metadata["cli_default"] = cli_default
    if default is dict or default is list:
        return field(default_factory=default, metadata=metadata)
    return field(default=default, metadata=metadata)


def _keys(cls, exclude=()) -> list[str]:
    return [f.name for f in fields(cls) if f.name not in exclude]


@dataclass
class TrainConfig:
    input: str = option("events", "what the eyes deliver: address events, or intensity frames "
                        "(the paper)", choices=INPUTS)
    iterations: int = option(20_000, "training iterations (torsion samples; each fixation has "
                             "iterations_per_fixation of them)")
    offset_deg: float = option(0.0, "the right camera's orientation offset o (deg; default 0, "
                               "or a recording's own)", flag="--offset", cli_default=None)
    motor_noise_deg: float = option(0.0, "motor noise sd (deg): the eyes go to the commanded "
                                    "version, tilt and vergence plus N(0, sd) each, drawn at every "
                                    "saccade; the policies see the command", flag="--motor-noise")
    baseline_mm: float = option(68.0, "the head's interocular baseline (mm; the iCub's)", metavar="MM")
    # re-calibration: a pair [iteration, value], or its "ITER:VALUE" text (the command line's),
    # which validate() parses; in force from the first fixation that starts at or after ITER
    offset_change: list | str | None = option(None, "re-calibration: the right camera knocked to "
                                              "offset DEG from the first fixation that starts at or "
                                              "after iteration ITER (docs/conventions.md)",
                                              metavar="ITER:DEG")
    baseline_change: list | str | None = option(None, "re-calibration: the interocular baseline MM "
                                                "from the first fixation that starts at or after "
                                                "iteration ITER", metavar="ITER:MM")
    seed: int = option(0, "run seed: each stage draws from a child of it")
    world_seed: int | None = option(None, "seed of the world the learner sees (the scenes and "
                                    "their schedule, the head's motor noise, the event camera); "
                                    "default the run seed, whose world it then draws: a run "
                                    "with --seed S --world-seed W learns as seed S from what "
                                    "seed W sees", metavar="SEED")
    # the paper's protocol (the evaluation and the shipped results assume it): not an option
    iterations_per_fixation: int = option(10, "torsion samples a fixation, all scored on its "
                                          "events (>= 2: the fixation baseline)", cli=False)
    saccades_per_scene: int = option(10, "saccades before a new scene (texture, depth)", cli=False)
    n_subspaces: int = option(900, "GASSOM subspaces per scale (a square: the map's side squared)",
                              flag="--subspaces")
    vergence_sampling: str = option("uniform", "depth: plane depth U(0.3, 1.5) m (paper); "
                                    "uniform: vergence straight ahead U(3, 15) deg, the "
                                    "evaluation grid's range", choices=VERGENCE_SAMPLINGS)
    explore_pre: str = option("cycloversion", "the policies whose pre-saccadic torsion is sampled "
                              "and credited too; the others render the pre-saccadic windows at "
                              "their mean", choices=tuple(EXPLORED))
    textures: str | None = option(None, "folder of texture images (default: the photographs "
                                  "scikit-image bundles)", metavar="FOLDER")
    texture_orientation: str = option(
        "random", "random: each scene's texture turned by a uniform angle, so that no edge "
        "orientation is favoured; aligned: each photograph upright in the head frame (upright "
        "photographs carry many vertical edges, and the learned cyclovergence then overshoots "
        "L2 at high vergence: f about +0.75 instead of +0.5)", choices=TEXTURE_ORIENTATIONS)
    saccade_field: str = option(
        "sensor", "where saccade targets may lie in the pre-saccadic image: sensor: anywhere a "
        "full window fits (saccades reach farther in pan than in tilt); disc: also within the "
        "largest circle about the centre that holds one, alike in every direction",
        choices=SACCADE_FIELDS)
    scene_order: str = option(
        "drawn", "drawn: each scene drawn anew; reflected: every other scene the point "
        "reflection of the one before through the straight-ahead line (its texture turned by 180 "
        "deg, its saccades reflected), so that no side of the gaze space is favoured by chance",
        choices=SCENE_ORDERS)
    # plot resolution and runner internals: set from Python, not options
    snapshots: int = option(119, "snapshots of the averaged policies over training (plots)",
                            cli=False)
    checkpoint_every: int = option(5_000, "iterations between checkpoints (checkpoint.pt)",
                                   metavar="ITERATIONS")
    threads: int = option(2, "cores a stage's compute may use (torch's and OpenCV's pools)")
    prefetch_fixations: int = option(2, "events: fixations the sensor may run ahead of the "
                                     "learner (0: none)", cli=False)
    sensor_worker: str = option("process", "events: the sensor runs ahead of the learner in a "
                                "thread or in a process of its own (no interpreter lock "
                                "shared; the same results)", choices=SENSOR_WORKERS)
    inbox_mb: float = option(64.0, "up and the nodes: MB of event packets (their CDR bytes) a node "
                             "holds waiting for its thread; beyond, packets are dropped and counted "
                             "(docs/reliability.md)", metavar="MB")
    gassom: dict = option(dict, f"GASSOM parameter overrides (gassom.GassomParams: "
                          f"{', '.join(_keys(GassomParams, GASSOM_SET_BY_RUN))})")
    actor: dict = option(dict, f"actor parameter overrides (learner.ActorParams: "
                         f"{', '.join(_keys(ActorParams))}; estimator one of "
                         f"{', '.join(ESTIMATORS)}); prefix {' or '.join(p + '.' for p in POLICIES)} "
                         f"for one policy only")
    sensor: dict = option(dict, f"event camera overrides (emulator.sensor.SensorConfig: "
                          f"{', '.join(_keys(SensorConfig))})")
    event_interpolation: str = option("smooth", "how a torsion-remapped event address is counted: "
                                      "at the nearest pixel, shared among the four around it, or "
                                      "smoothed (Gaussian 1 px) and warped cubically",
                                      choices=INTERPOLATIONS)
    encoder: str = option("dense", "how the events are encoded: dense, their count windows coded "
                          "by the frame path's GASSOM; event, event-driven GASSOM blocks that "
                          "integrate the events and fire (docs/event-encoder.md); firmware, the "
                          "event encoder in integers as a chip runs it (docs/firmware.md)",
                          choices=ENCODERS)
    event_encoder: dict = option(dict, f"event encoder overrides (event_encoder.EventEncoderParams: "
                                 f"{', '.join(_keys(EventEncoderParams))})")
    learn: str = option("both", "the policies that learn; another is held at zero torsion",
                        choices=tuple(LEARNED))
    gassom_from: str | None = option(None, "start from the GASSOMs of this checkpoint (e.g. "
                                     "trained in simulation)", metavar="CHECKPOINT")
    recording: str | None = option(None, "events, markers and joints from this MCAP recording "
                                   "instead of the emulator (it loops if shorter than the run)",
                                   flag="--from-recording", metavar="MCAP")
    recording_window_s: list | None = option(None, "[start, end] s after the recording's first "
                                             "message (None: all; replay's --start-s, --end-s)",
                                             cli=False)

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Types, choices, ranges and every override; the event camera's config resolved."""
        hints = typing.get_type_hints(type(self))
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, os.PathLike):  # a folder or file given as a Path
                value = os.fspath(value)
            if not _is_a(value, hints[f.name]):
                raise ConfigError(f"{f.name}: value {value!r} should be {_type_name(hints[f.name])}")
            if hints[f.name] is float:
                value = float(value)
            setattr(self, f.name, value)
            choices = f.metadata.get("choices")
            if choices and value not in choices:
                raise ConfigError(f"{f.name}: unknown {f.name.replace('_', ' ')} {value!r}: "
                                  f"choose one of {', '.join(choices)}")
        if self.encoder in STREAMING_ENCODERS and self.input != "events":
            raise ConfigError(f"encoder: the {self.encoder} encoder takes events: it cannot encode input 'frames'")
        if self.encoder in STREAMING_ENCODERS and self.sensor_config.post_slices != 1:
            raise ConfigError(f"encoder: the {self.encoder} encoder scores every sample on all post-saccadic "
                              "events (paired): sensor post_slices must be 1")
        if self.recording and self.input != "events":
            raise ConfigError("recording: a recording holds events: it cannot feed input 'frames'")
        for name in ("offset_deg", "motor_noise_deg"):
            if not np.isfinite(getattr(self, name)):
                raise ConfigError(f"{name} must be finite, got {getattr(self, name)}")
        if not np.isfinite(self.baseline_mm) or self.baseline_mm <= 0:
            raise ConfigError(f"baseline_mm: the baseline must be a finite length > 0 mm, got {self.baseline_mm}")
        for name in CHANGES:
            setattr(self, name, parse_change(name, getattr(self, name)))
            if getattr(self, name) is not None and self.recording:
                raise ConfigError(f"{name}: a recording's head is the one it was recorded with: "
                                  "it cannot change")
        if self.motor_noise_deg < 0:
            raise ConfigError(f"motor_noise_deg: motor noise must be >= 0 deg, got {self.motor_noise_deg}")
        if self.iterations < 0:
            raise ConfigError(f"iterations must be >= 0, got {self.iterations}")
        if self.iterations_per_fixation < 2:
            raise ConfigError("iterations_per_fixation must be >= 2 (the fixation baseline)")
        for name in ("saccades_per_scene", "threads", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not np.isfinite(self.inbox_mb) or not 0 < self.inbox_mb <= 1 << 20:
            raise ConfigError(f"inbox_mb: the inbox holds a finite number of MB in (0, {1 << 20}], got {self.inbox_mb}")
        if self.prefetch_fixations < 0:
            raise ConfigError(f"prefetch_fixations must be >= 0, got {self.prefetch_fixations}")
        if self.recording_window_s is not None and (
                len(self.recording_window_s) != 2
                or not all(t is None or _is_a(t, float) for t in self.recording_window_s)):
            raise ConfigError(f"recording_window_s must be [start, end] (s, or None), "
                              f"got {self.recording_window_s!r}")
        check_gassom_overrides(self.gassom, self.n_subspaces)
        check_actor_overrides(self.actor)
        check_overrides("event_encoder", self.event_encoder, EventEncoderParams)
        try:   # each override passed alone; then together
            EventEncoderParams(**self.event_encoder)
        except ValueError as exc:
            raise ConfigError(f"event_encoder: {exc}") from None
        if self.encoder == "firmware":
            from firmware_model.blocks import BlockTables, FirmwareError
            try:
                BlockTables.of(EventEncoderParams(**self.event_encoder))
            except FirmwareError as e:
                raise ConfigError(f"event_encoder: {e}") from None
        self.sensor_config  # resolves and checks the sensor overrides

    @property
    def sensor_config(self) -> SensorConfig:
        """The run's event camera, resolved once from ``sensor`` (again only if it changed)."""
        key = (json.dumps(self.sensor, sort_keys=True, default=str), self.iterations_per_fixation)
        if getattr(self, "_sensor_key", None) != key:
            self._sensor_config = resolve_sensor_config(self.sensor, self.iterations_per_fixation)
            self._sensor_key = key
        return self._sensor_config

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """A config of a file (config.json, a checkpoint's, a recording's). Missing keys take
        their defaults (a file of an earlier version: the ones that version used, below); a key
        this version does not know is an error, so that a typo is not silently a default."""
        if not isinstance(d, dict):
            raise ConfigError(f"config: expected an object of field: value, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = {k for k in d if not isinstance(k, str) or k not in known | RETIRED_KEYS}
        if unknown:
            raise ConfigError(f"config: unknown key(s) {', '.join(sorted(map(repr, unknown)))}; "
                              f"known: {', '.join(f.name for f in fields(cls))}")
        d = {k: v for k, v in d.items() if k in known}
        if WRITTEN_KEYS <= set(d):  # written by to_dict, before these options: what it ran
            d.setdefault("event_interpolation", "nearest")  # counted at the nearest pixel
            d.setdefault("texture_orientation", "aligned")  # textures upright
            d.setdefault("encoder", "dense")                 # count windows, dense GASSOM
        if isinstance(d.get("explore_pre"), bool):  # files of 0.1.0 development runs
            d["explore_pre"] = "both" if d["explore_pre"] else "none"
        return cls(**d)


# the re-calibrations: change field -> (the field it changes, what ITER:VALUE's value is)
CHANGES = {"offset_change": ("offset_deg", "DEG"), "baseline_change": ("baseline_mm", "MM")}


def parse_change(name: str, value) -> list | None:
    """A change field's value as [iteration, value] (None: no change), from a pair or from
    "ITER:VALUE"; a malformed one, a negative or fractional iteration, a value that is not
    finite or a baseline <= 0 is a ConfigError naming the field."""
    if value is None:
        return None
    unit = CHANGES[name][1]
    example = f"expected ITER:{unit}, e.g. 50000:{10 if unit == 'DEG' else 70}"
    if isinstance(value, str):
        iteration, sep, amount = value.partition(":")
        try:
            if not sep:
                raise ValueError
            pair = [int(iteration), float(amount)]
        except ValueError:
            raise ConfigError(f"{name}: {example}, got {value!r}") from None
    elif isinstance(value, (list, tuple)) and len(value) == 2 and not isinstance(value[0], bool) \
            and isinstance(value[0], int) and _is_a(value[1], float):
        pair = [int(value[0]), float(value[1])]
    else:
        raise ConfigError(f"{name}: {example} or a pair [iteration, value], got {value!r}")
    if pair[0] < 0:
        raise ConfigError(f"{name}: the iteration must be >= 0, got {pair[0]}")
    if not np.isfinite(pair[1]):
        raise ConfigError(f"{name}: the value must be finite, got {pair[1]}")
    if unit == "MM" and pair[1] <= 0:
        raise ConfigError(f"{name}: the baseline must be > 0 mm, got {pair[1]:g}")
    return pair


def change_start(config: TrainConfig, name: str) -> int | None:
    """The iteration at which change ``name`` takes effect: the start of the first fixation
    that starts at or after its ITER (fixation k starts at k * iterations_per_fixation)."""
    change = getattr(config, name)
    if change is None:
        return None
    n = config.iterations_per_fixation
    return -(-change[0] // n) * n


def change_starts(config: TrainConfig) -> dict[str, int]:
    """Where each of the run's changes takes effect (``change_start``), by change field."""
    return {name: change_start(config, name) for name in CHANGES if getattr(config, name) is not None}


def config_at(config: TrainConfig, iteration: int) -> TrainConfig:
    """The configuration in force at ``iteration`` (for the fixation that starts there, or a
    policy trained that far): the run's, with every change whose start is at or before it
    applied. The one answer to "which offset, which baseline" for the emulated head, the
    evaluations during and after training, and the re-calibration measurement."""
    changed = {CHANGES[name][0]: getattr(config, name)[1]
               for name, start in change_starts(config).items() if iteration >= start}
    return dataclasses.replace(config, **changed) if changed else config


def in_force_since(config: TrainConfig, iteration: int) -> int:
    """The iteration since which the configuration in force at ``iteration`` holds: the start of
    the latest change at or before it, 0 if none."""
    return max((start for start in change_starts(config).values() if start <= iteration), default=0)


def _options(hint) -> tuple:
    return typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)


def _is_a(value, hint) -> bool:
    """Whether ``value`` is of the field type ``hint``: an int is a float too, a bool is no number."""
    for t in _options(hint):
        if t is type(None) and value is None:
            return True
        if t is bool and isinstance(value, bool):
            return True
        if isinstance(value, bool):
            continue
        if t is float and isinstance(value, int) and abs(value) > sys.float_info.max:
            continue  # an int no float holds
        if (t is float and isinstance(value, (int, float))) or (t is int and isinstance(value, int)):
            return True
        if t is list and isinstance(value, (list, tuple)):
            return True
        if t in (str, dict) and isinstance(value, t):
            return True
    return False


def _type_name(hint) -> str:
    names = ["None" if t is type(None) else t.__name__ for t in _options(hint)]
    first = names[0]
    return f"{'an' if first[0] in 'aeiou' else 'a'} {' or '.join(names)}"


def check_overrides(what: str, overrides, cls, exclude: dict | None = None,
                    prefixes: tuple = ()) -> None:
    """Keyword overrides of the dataclass ``cls``: unknown keys, values of the wrong type and
    invalid values are one ConfigError naming ``what`` and the key. A key may carry one of
    ``prefixes`` (``prefix.key``); ``exclude``: keys the run sets itself, with the reason."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"{what}: overrides are a dict of parameter: value, got {overrides!r}")
    exclude = exclude or {}
    known = _keys(cls, exclude)
    names = {}
    for key in overrides:
        prefix, _, name = key.rpartition(".")
        if prefix and prefix not in prefixes:
            raise ConfigError(f"{what} {key}: unknown prefix {prefix!r}"
                              + (f"; one of {', '.join(prefixes)}" if prefixes else ""))
        if name in exclude:
            raise ConfigError(f"{what} {key}: not an override ({exclude[name]})")
        names[key] = name
    unknown = sorted({name for name in names.values() if name not in known})
    if unknown:
        raise ConfigError(f"{what}: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(known)}")
    hints = typing.get_type_hints(cls)
    for key, value in overrides.items():
        name = names[key]
        if not _is_a(value, hints[name]):
            raise ConfigError(f"{what} {key}: value {value!r} should be {_type_name(hints[name])}")
        try:
            cls(**{name: value})
        except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: an int beyond a float
            raise ConfigError(f"{what} {key}: {exc}") from None


def check_gassom_overrides(gassom, n_subspaces: int) -> None:
    check_overrides("gassom", gassom, GassomParams, exclude=GASSOM_SET_BY_RUN)
    try:
        GassomParams(n_subspaces=n_subspaces, **gassom)
    except ValueError as exc:  # the run's n_subspaces: each override passed alone
        raise ConfigError(str(exc)) from None


def check_actor_overrides(actor) -> None:
    """Shared keys, and ``policy.key`` for one policy only."""
    check_overrides("actor", actor, ActorParams, prefixes=POLICIES)


def check_dvs_overrides(dvs, what: str = "sensor.dvs") -> None:
    """Keyword overrides of emulator.DVS: known keys, numbers, values the DVS accepts."""
    if not isinstance(dvs, dict):
        raise ConfigError(f"{what}: overrides are a dict of parameter: value, got {dvs!r}")
    unknown = sorted(set(dvs) - set(DVS_KEYS))
    if unknown:
        raise ConfigError(f"{what}: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(DVS_KEYS)}")
    for key, value in dvs.items():
        if not _is_a(value, float):
            raise ConfigError(f"{what} {key}: value {value!r} should be a number")
        try:
            DVS(width=1, height=1, **{key: value})
        except (ValueError, OverflowError) as exc:
            raise ConfigError(f"{what} {key}: {exc}") from None


def resolve_sensor_config(sensor, iterations_per_fixation: int) -> SensorConfig:
    """The SensorConfig of a run's ``sensor`` overrides, each checked; its post-saccadic slices
    are 1 (every torsion sample scored on one slice) or one per sample."""
    check_overrides("sensor", {k: v for k, v in sensor.items() if k != "dvs"}
                    if isinstance(sensor, dict) else sensor, SensorConfig)
    check_dvs_overrides(sensor.get("dvs", {}))
    try:
        resolved = SensorConfig(**sensor)
    except ValueError as exc:
        raise ConfigError(f"sensor: {exc}") from None
    if resolved.post_slices not in (1, iterations_per_fixation):
        raise ConfigError(f"sensor post_slices: must be 1 (paired) or the iterations per fixation "
                          f"({iterations_per_fixation}), got {resolved.post_slices}")
    return resolved
