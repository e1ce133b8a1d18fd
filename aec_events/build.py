"""Every stage built from one run configuration, for every runner.

Each stage gets its own child of the run seed's SeedSequence (head 0, schedule 1, encoder 2,
controller 3, sensor 4), so the embedded runner and the zenoh nodes, each building only the
stages it runs, draw the same numbers: same seed, same result, whatever the composition. The
world's stages (head, schedule, sensor) take the children of ``world_seed`` where a run sets
it, so that what a learner sees and what it draws itself can be varied apart.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from emulator import Head, Schedule, load_textures
from emulator.head import HeadChange
from emulator.sensor import EventSensor

from .address_filter import AddressFilter
from .config import ConfigError, TrainConfig, change_starts, config_at
from .controller import Controller
from .encoder import Encoder
from .event_windows import EventScoring
from .event_encoder import STREAMING_ENCODERS, EventEncoder, EventEncoderParams
from .fixation_source import EmulatedHead, FixationSource

SEED_CHILDREN = ("head", "schedule", "encoder", "controller", "sensor")
WORLD_STAGES = ("head", "schedule", "sensor")    # seeded by world_seed where a run sets it


def use_threads(threads: int) -> None:
    """Hold a stage's compute to ``threads`` cores: torch's pool, OpenCV's (the renderer and
    the count warps) and numpy's BLAS (the saliency's principal components), each of which
    otherwise takes every core and oversubscribes parallel runs (docs/speed.md: a BLAS
    spinning on a busy machine made a scene's saliency 8x slower)."""
    from threadpoolctl import threadpool_limits
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    threadpool_limits(threads, user_api="blas")


def stage_seed(config: TrainConfig, stage: str) -> np.random.SeedSequence:
    world = stage in WORLD_STAGES and config.world_seed is not None
    seed = config.world_seed if world else config.seed
    return np.random.SeedSequence(seed).spawn(len(SEED_CHILDREN))[SEED_CHILDREN.index(stage)]


def _int_seed(config: TrainConfig, stage: str) -> int:
    return int(stage_seed(config, stage).generate_state(1)[0])


def build_eyes(config: TrainConfig, textures: list | None = None):
    """(head, eyes): the emulated head (``EmulatedHead``: the schedule over ``textures``, default
    the config's, and, for events, the event camera), or for a recording (None, the recording
    as the eyes)."""
    if config.recording:
        from .recording import RecordedSensor
        start_s, end_s = config.recording_window_s or (None, None)
        return None, RecordedSensor(config.recording, loop=True, start_s=start_s, end_s=end_s)
    head = Head(config.motor_noise_deg, config.offset_deg, config.baseline_mm / 1000,
                rng=np.random.default_rng(stage_seed(config, "head")), changes=head_changes(config))
    textures = load_textures(config.textures) if textures is None else textures
    schedule = Schedule(textures, head, np.random.default_rng(stage_seed(config, "schedule")),
                        saccades_per_scene=config.saccades_per_scene, vergence_sampling=config.vergence_sampling,
                        texture_orientation=config.texture_orientation,
                        saccade_field=config.saccade_field, scene_order=config.scene_order)
    sensor = None
    if config.input == "events":
        sensor = EventSensor(head, config.sensor_config, seed=_int_seed(config, "sensor"))
    return head, EmulatedHead(schedule, sensor)


def head_changes(config: TrainConfig) -> tuple[HeadChange, ...]:
    """The run's re-calibrations as the head's changes: from the fixation each starts with,
    the geometry ``config_at`` gives there."""
    n = config.iterations_per_fixation
    starts = sorted(set(change_starts(config).values()))
    return tuple(HeadChange(start // n, (c := config_at(config, start)).offset_deg, c.baseline_mm / 1000)
                 for start in starts)


def build_source(config: TrainConfig, eyes, address_filter: AddressFilter | None = None,
                 stage_seconds: dict | None = None, keep_messages: bool = False,
                 worker: str | None = None) -> FixationSource:
    """The run's fixation source over ``eyes``: events run ahead of the learner in ``worker``
    (default: the run's sensor worker; a recording is read in a thread); frames are delivered
    on demand."""
    events = config.input == "events"
    worker = worker or ("thread" if config.recording else config.sensor_worker)
    return FixationSource(eyes, address_filter, config.prefetch_fixations if events else 0,
                          stage_seconds, keep_messages, worker)


def build_address_filter(config: TrainConfig) -> AddressFilter:
    """The address filter of the run: the firmware encoder's holds the chip's event rings."""
    sensor = config.sensor_config
    capacity = (1 << 17) * sensor.post_slices
    buffers = None
    if config.encoder == "firmware":
        from firmware_model.buffers import ring_buffers
        buffers = ring_buffers(capacity)
    return AddressFilter(sensor.window_px, sensor.margin_px, capacity=capacity, buffers=buffers)


def post_slice_us(config: TrainConfig) -> int | None:
    """The slice each sample is scored on when the samples are unpaired, else None (all on one)."""
    if config.input != "events":
        return None
    sensor = config.sensor_config
    return sensor.slice_us if sensor.post_slices > 1 else None


def post_window_us(config: TrainConfig) -> int:
    """How long after the saccade's offset the encoder looks (all post-saccadic slices)."""
    sensor = config.sensor_config
    return sensor.slice_us * sensor.post_slices


def build_encoder(config: TrainConfig) -> Encoder | EventEncoder:
    """The run's encoder (``config.encoder``): the dense count-window one, the event-driven one
    or the event-driven one in integers (the firmware model)."""
    if config.encoder == "firmware":
        from firmware_model.encoder import FirmwareEncoder
        encoder = FirmwareEncoder(config.n_subspaces, config.gassom, _int_seed(config, "encoder"),
                                  EventEncoderParams(**config.event_encoder))
    elif config.encoder == "event":
        encoder = EventEncoder(config.n_subspaces, config.gassom, _int_seed(config, "encoder"),
                               EventEncoderParams(**config.event_encoder))
    else:
        encoder = Encoder(config.n_subspaces, config.gassom, _int_seed(config, "encoder"))
    if config.gassom_from:  # e.g. the feature extractors of a simulated run (paper §4.2.3)
        from .checkpoint import read_checkpoint
        state = read_checkpoint(Path(config.gassom_from))
        if "gassoms" not in state:
            raise ConfigError(f"{config.gassom_from}: holds no GASSOMs (a training checkpoint "
                              "or an encoder.pt does)")
        sizes = {int(g["params"]["n_subspaces"]) for g in state["gassoms"].values()}
        if sizes != {config.n_subspaces}:
            raise ConfigError(f"{config.gassom_from}: its GASSOMs have {', '.join(map(str, sorted(sizes)))} "
                              f"subspaces, the run {config.n_subspaces} (--subspaces)")
        if config.gassom:  # the run's own parameters over the loaded code's (lr_end=0: a frozen code)
            state = {**state, "gassoms": {scale: {**g, "params": {**g["params"], **config.gassom}}
                                          for scale, g in state["gassoms"].items()}}
        encoder.load_state_dict(state)
    return encoder


def build_event_scoring(config: TrainConfig, encoder) -> EventScoring:
    """How the run's events are scored by ``encoder`` (the run's, ``build_encoder``)."""
    return EventScoring(encoder, post_window_us(config), streams=config.encoder in STREAMING_ENCODERS,
                        post_slice_us=post_slice_us(config), interpolation=config.event_interpolation)


def build_controller(config: TrainConfig) -> Controller:
    return Controller(config.actor, config.explore_pre, _int_seed(config, "controller"), config.learn,
                      config.iterations_per_fixation)
