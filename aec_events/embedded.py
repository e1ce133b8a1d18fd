"""The embedded runner: every stage in one process, called directly (DESIGN §2).

One fixation is one step of the loop, read top to bottom: the schedule saccades to a salient
target; ``iterations_per_fixation`` torsion samples are drawn at the pre-saccadic gaze and at the
new gaze; the four windows of each sample are made:
- ``input="frames"`` (the paper's setting): rendered with the sample's torsion, the pre-saccadic
  ones at the target in each eye, the post-saccadic ones at the fovea;
- ``input="events"`` (default): the event camera (emulator.sensor) emits the saccade's markers
  and events, the address filter routes them into pre and post buffers, and the event encoding
  remaps their addresses by each sample's torsion into count windows;
the GASSOM of each scale encodes and learns from the fixation; the reward (Eq. 7) of every
sample, less the mean of the others, drives both natural-gradient actors.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from emulator import render_window
from emulator.renderer import project_to_eye

from .checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from .config import ConfigError, TrainConfig
from .controller import POLICIES, eye_torsions
from .input_vectors import WINDOW_PX
from .event_windows import event_windows
from .geometry import PRINCIPAL_POINT
from .history import TrainingHistory
from .messages import Joints, Reward, TorsionCommand
from .fixation_source import FixationSource
from .build import (build_address_filter, build_controller, build_encoder,
                     build_sensor_side, post_slice_us, use_threads)

# "sensor" and "filter" run in the fixation source's thread for events; "wait" is the learner
# waiting for it
STAGES = ("wait", "schedule", "render", "sensor", "filter", "encode", "gassom", "policy")


class EmbeddedTrainer:
    """``record``: an MCAP file the run's messages go to (sensor, torsion, rewards), as the
    distributed nodes would have sent them."""

    def __init__(self, config: TrainConfig, record: Path | None = None):
        self.config = config
        use_threads(config.threads)
        self.head, self.schedule, self.sensor = build_sensor_side(config)
        self.encoder = build_encoder(config)
        self.controller = build_controller(config)
        self.address_filter = build_address_filter(config) if self.sensor is not None else None
        self.post_slice_us = post_slice_us(config)
        self.stage_seconds = dict.fromkeys(STAGES, 0.0)
        self.recorder = None
        if record is not None:
            if config.input != "events":
                raise ConfigError("only the event path records (frames are rendered per torsion)")
            from .recording import RecordingWriter
            self.recorder = RecordingWriter(record, {"config": config.to_dict(), "seed": config.seed,
                                                     "source": "aec-events train (embedded)"})
        self.source = FixationSource(self.schedule, self.sensor, self.address_filter,
                                     config.prefetch_fixations, self.stage_seconds,
                                     keep_messages=self.recorder is not None,
                                     worker="thread" if config.recording else config.sensor_worker)
        self.history = TrainingHistory(config)
        self.wall_seconds = 0.0
        self.snapshots_taken = 0

    # --- one fixation -----------------------------------------------------------------------
    def run_fixation(self) -> np.ndarray:
        n = self.config.iterations_per_fixation
        timer = time.perf_counter()
        fixation, buffers = self.source.next()
        timer = self._lap("wait", timer)
        state_pre = fixation.pre_commanded.as_array()
        state_post = fixation.post_commanded.as_array()
        samples_pre, samples = self.controller.torsion_samples(state_pre, state_post, n)
        timer = self._lap("schedule", timer)

        if self.config.input == "frames":
            windows = self._render_windows(fixation, samples_pre, samples)
            timer = self._lap("render", timer)
        else:
            windows = event_windows(buffers, eye_torsions(samples_pre), eye_torsions(samples),
                                    post_slice_us=self.post_slice_us,
                                    interpolation=self.config.event_interpolation)
        x = self.encoder.vectors(windows)
        timer = self._lap("encode", timer)

        rewards = self.encoder.step(x)
        timer = self._lap("gassom", timer)

        self.controller.learn(state_pre, state_post, samples_pre, samples, rewards)
        self._lap("policy", timer)
        if self.recorder is not None:
            self._record(self.source.messages, samples_pre, samples, rewards)

        self.snapshots_taken = self.history.record_fixation(state_post, rewards, self.actors)
        return rewards

    def _record(self, messages, samples_pre, samples, rewards) -> None:
        """The fixation's messages in the order the nodes exchange them: the sensor's up to the
        post-saccadic joints, the torsion commands, the post-saccadic packets, the rewards."""
        n = len(rewards)
        k = self.iteration // n
        post = next(i for i, m in enumerate(messages) if isinstance(m, Joints) and m.phase == "post")
        t_post, t_end = messages[post].t_us, messages[-1].t_end_us
        (cs_pre, cg_pre), (cs, cg) = ([s[p][1] for p in POLICIES] for s in (samples_pre, samples))
        commands = [TorsionCommand(t_post, k * n + i, float(cs[i]), float(cg[i]), float(cs_pre[i]),
                                   float(cg_pre[i]), k) for i in range(n)]
        scored = [Reward(t_end, k * n + i, float(r), tuple(map(float, e)))
                  for i, (r, e) in enumerate(zip(rewards, self.encoder.scale_errors))]
        for message in (*messages[:post + 1], *commands, *messages[post + 1:], *scored):
            self.recorder.write(message)

    def _render_windows(self, fixation, samples_pre, samples) -> np.ndarray:
        """(4, n, 110, 110) rendered windows [L pre, L post, R pre, R post] of the samples."""
        n = self.config.iterations_per_fixation
        scene, target = fixation.scene, fixation.target_m
        windows = np.empty((4, n, WINDOW_PX, WINDOW_PX), np.float32)
        for i in range(n):  # one warp per sample, eye and phase: 40 small images, not a pixel loop
            (R_l, c_l), (R_r, c_r) = self.head.poses(
                fixation.pre_actual, samples_pre["cycloversion"][1][i], samples_pre["cyclovergence"][1][i])
            windows[0, i] = render_window(scene, R_l, c_l, project_to_eye(target, R_l, c_l), WINDOW_PX)
            windows[2, i] = render_window(scene, R_r, c_r, project_to_eye(target, R_r, c_r), WINDOW_PX)
            (R_l, c_l), (R_r, c_r) = self.head.poses(
                fixation.post_actual, samples["cycloversion"][1][i], samples["cyclovergence"][1][i])
            windows[1, i] = render_window(scene, R_l, c_l, PRINCIPAL_POINT, WINDOW_PX)
            windows[3, i] = render_window(scene, R_r, c_r, PRINCIPAL_POINT, WINDOW_PX)
        return windows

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
        """RMSE to L2 of the averaged policies on a coarse grid, for the progress line."""
        from .metrics import coarse_rmse
        learned = self.controller.learned
        nets = [self.actors[n].averaged_net() if n in learned else None for n in POLICIES]
        return coarse_rmse(*nets, self.config.offset_deg)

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

    @classmethod
    def resume(cls, path: Path, iterations: int | None = None) -> "EmbeddedTrainer":
        state = read_checkpoint(path)
        if state.get("format") != "aec-events-checkpoint/1":
            raise CheckpointError(f"{path}: not a resumable training checkpoint "
                                  f"(format {state.get('format')!r})")
        config = TrainConfig.from_dict(state["config"])
        if iterations is not None:
            config.iterations = iterations
        trainer = cls(config)
        trainer.load_state_dict(state)
        return trainer
