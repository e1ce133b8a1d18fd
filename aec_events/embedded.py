"""The embedded runner: every stage in one process, called directly; it only wires them.

One fixation is one step of the loop, read top to bottom: the fixation source delivers the next
saccade (for events the sensor and the address filter run ahead of the learner, by default in
a process of their own);
the controller turns its efference copy into ``iterations_per_fixation`` torsion commands; the
windows of each command are made (``input="frames"``, the paper's setting: rendered by the
emulator with the command's torsion; ``input="events"``: the fixation's events remapped by it
and counted), or with ``encoder="event"`` none: that encoder streams the fixation's events
itself; the encoder scores the windows (or the events) against the commands and learns (a
GASSOM per scale); the controller learns from the rewards (natural gradient with the fixation
baseline).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from emulator import render_fixation_windows

from .build import (build_address_filter, build_controller, build_encoder, build_event_scoring,
                    build_eyes, build_source, use_threads)
from .checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from .config import ConfigError, TrainConfig, config_at
from .controller import POLICIES
from .history import TrainingHistory

# "sensor" and "filter" run in the fixation source's worker for events; "wait" is the learner
# waiting for it; "encode" and "gassom" are the encoder's own
STAGES = ("wait", "sample", "render", "windows", "sensor", "filter", "encode", "gassom", "policy")


class EmbeddedTrainer:
    """``record``: an MCAP file the run's messages go to (sensor, torsion, rewards), in the
    order the distributed nodes exchange them."""

    def __init__(self, config: TrainConfig, record: Path | None = None):
        self.config = config
        use_threads(config.threads)
        self.head, eyes = build_eyes(config)
        self.encoder = build_encoder(config)
        self.controller = build_controller(config)
        address_filter = build_address_filter(config) if config.input == "events" else None
        self.event_scoring = build_event_scoring(config, self.encoder) if config.input == "events" else None
        self.stage_seconds = dict.fromkeys(STAGES, 0.0)
        self.recorder = None
        if record is not None:
            if config.input != "events":
                raise ConfigError("only the event path records (frames are rendered per torsion)")
            from .recording import RecordingWriter
            self.recorder = RecordingWriter(record, {"config": config.to_dict(), "seed": config.seed,
                                                     "source": "aec-events train (embedded)"})
        self.source = build_source(config, eyes, address_filter, self.stage_seconds,
                                   keep_messages=self.recorder is not None)
        self.history = TrainingHistory(config)
        self.wall_seconds = 0.0
        self.snapshots_taken = 0

    # --- one fixation -----------------------------------------------------------------------
    def run_fixation(self) -> list:
        """One fixation through every stage; its Rewards."""
        timer = time.perf_counter()
        delivery = self.source.next()
        timer = self._lap("wait", timer)
        commands = self.controller.commands(delivery.joints_pre, delivery.joints_post)
        timer = self._lap("sample", timer)
        before = self._scoring_seconds()
        if self.event_scoring is None:  # frames
            windows = render_fixation_windows(self.head, delivery.fixation, commands)
            self._lap("render", timer)
            rewards = self.encoder.score(windows, commands, delivery.joints_post.t_us)
        else:
            rewards = self.event_scoring.score(delivery.events, commands)
        for stage, seconds in self._scoring_seconds().items():
            self.stage_seconds[stage] += seconds - before[stage]
        timer = time.perf_counter()
        samples = self.controller.learn(rewards)
        self._lap("policy", timer)
        if self.recorder is not None:
            self._record(delivery.messages, commands, rewards)
        self.snapshots_taken = self.history.record_fixation(samples.state_post, [r.reward for r in rewards],
                                                            self.actors)
        return rewards

    def _scoring_seconds(self) -> dict:
        """The encoder's stage times and, for events, the time making count windows."""
        return {**self.encoder.seconds, **(self.event_scoring.seconds if self.event_scoring else {})}

    def _record(self, messages, commands, rewards) -> None:
        """The fixation's messages in the order the nodes exchange them: the sensor's up to the
        post-saccadic joints, the torsion commands, the post-saccadic packets, the rewards."""
        post = next(i for i, m in enumerate(messages) if getattr(m, "phase", None) == "post")
        for message in (*messages[:post + 1], *commands, *messages[post + 1:], *rewards):
            self.recorder.write(message)

    @property
    def actors(self) -> dict:
        return self.controller.actors

    @property
    def gassoms(self) -> dict:
        return self.encoder.gassoms

    def _lap(self, stage: str, since: float) -> float:
        now = time.perf_counter()
        self.stage_seconds[stage] += now - since
        return now

    @property
    def iteration(self) -> int:
        return self.history.iteration

    @property
    def fixation_rewards(self) -> list:
        return self.history.fixation_rewards

    @property
    def snapshots(self) -> dict:
        return self.history.snapshots

    # --- the loop ---------------------------------------------------------------------------
    def train(self, out_dir: Path | None = None, progress: bool = True, log=print) -> None:
        cfg = self.config
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=cfg.iterations, initial=self.iteration, unit="it", desc="train",
                       dynamic_ncols=True, mininterval=1.0)
        started = time.perf_counter()
        last_checkpoint = self.iteration
        try:
            while self.iteration < cfg.iterations:
                self.run_fixation()
                if bar is not None:
                    bar.update(cfg.iterations_per_fixation)
                    if self.snapshots_taken:
                        bar.set_postfix(reward=f"{np.mean(self.fixation_rewards[-100:]):.4f}",
                                        **self.quick_rmse(), refresh=False)
                if out_dir is not None and self.iteration - last_checkpoint >= cfg.checkpoint_every:
                    self.wall_seconds += time.perf_counter() - started
                    started = time.perf_counter()
                    self.save(out_dir / "checkpoint.pt")
                    last_checkpoint = self.iteration
                    if bar is None:
                        log(f"checkpoint {self.iteration} it: {self.quick_rmse()}")
        finally:
            self.source.close()
            if self.recorder is not None:
                self.recorder.close()
            if bar is not None:
                bar.close()
            self.wall_seconds += time.perf_counter() - started
        if out_dir is not None:
            self.save(out_dir / "checkpoint.pt")

    def quick_rmse(self) -> dict:
        """RMSE to L2 of the averaged policies on a coarse grid, for the progress line; the
        offset to cancel is the one in force now."""
        from .metrics import coarse_rmse
        learned = self.controller.learned
        nets = [self.actors[n].averaged_net() if n in learned else None for n in POLICIES]
        return coarse_rmse(*nets, config_at(self.config, self.iteration).offset_deg)

    # --- persistence ------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "format": "aec-events-checkpoint/1",
            "config": self.config.to_dict(),
            "source": self.source.state_dict(),
            **self.encoder.state_dict(),
            **self.controller.state_dict(),
            **self.history.state_dict(),
            "stage_seconds": dict(self.stage_seconds),
            "wall_seconds": self.wall_seconds,
        }

    def load_state_dict(self, state: dict) -> None:
        # checkpoints of frame runs from before the fixation source hold the schedule alone
        self.source.load_state_dict(state["source"] if "source" in state else {"schedule": state["schedule"]})
        self.encoder.load_state_dict(state)
        self.controller.load_state_dict(state)
        self.history.load_state_dict(state)
        self.stage_seconds.update(state["stage_seconds"])
        self.wall_seconds = float(state["wall_seconds"])

    def save(self, path: Path) -> None:
        write_checkpoint(path, self.state_dict())

    def restore(self, path: Path, state: dict) -> None:
        """``load_state_dict`` of the state of checkpoint file ``path``: a damaged one (a
        missing entry, a value of the wrong type or shape) is a CheckpointError naming it."""
        try:
            self.load_state_dict(state)
        except (KeyError, IndexError, AttributeError, TypeError, ValueError, RuntimeError, OverflowError) as exc:
            raise CheckpointError(f"{path}: damaged checkpoint ({type(exc).__name__}: "
                                  f"{str(exc)[:200]})") from None

    @classmethod
    def resume(cls, path: Path, iterations: int | None = None) -> "EmbeddedTrainer":
        state, config = read_resumable(path)
        if iterations is not None:  # replace() validates the new value
            config = dataclasses.replace(config, iterations=iterations)
        trainer = cls(config)
        trainer.restore(path, state)
        return trainer


def read_resumable(path: Path) -> tuple[dict, TrainConfig]:
    """The state and the config of a training checkpoint; a CheckpointError or ConfigError
    naming the file if it is none."""
    state = read_checkpoint(path)
    if state.get("format") != "aec-events-checkpoint/1":
        raise CheckpointError(f"{path}: not a resumable training checkpoint "
                              f"(format {state.get('format')!r})")
    if "config" not in state:
        raise CheckpointError(f"{path}: damaged checkpoint (no config)")
    try:
        return state, TrainConfig.from_dict(state["config"])
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
