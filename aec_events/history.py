"""What a training run keeps besides its stages, for every runner: iterations done, the gaze
states visited, the mean reward of each fixation, and the snapshots of the averaged policies
that evaluation's tail average is taken over (docs/evaluation.md)."""

from __future__ import annotations

import numpy as np
import torch

from .config import TrainConfig
from .controller import POLICIES


class TrainingHistory:
    def __init__(self, config: TrainConfig):
        self.config = config
        self.iteration = 0
        self.visited_states: list[np.ndarray] = []
        self.fixation_rewards: list[float] = []
        self.snapshots = {"iteration": [], **{name: [] for name in POLICIES}}
        self.snapshot_every: float | None = None

    def record_fixation(self, state_post, rewards, actors: dict) -> int:
        """Count one learned fixation; take the snapshots now due. The number taken."""
        self.iteration += len(rewards)
        self.visited_states.append(np.asarray(state_post))
        self.fixation_rewards.append(float(np.mean(rewards)))
        taken = 0
        while self.snapshot_due():
            self.snapshots["iteration"].append(self.iteration)
            for name in POLICIES:
                self.snapshots[name].append(actors[name].average.clone())
            taken += 1
        return taken

    def snapshot_due(self) -> bool:
        cfg = self.config
        if cfg.snapshots <= 0 or cfg.iterations <= 0:
            return False
        if self.snapshot_every is None:  # fixed at the first call, kept across resumes, so a
            # run resumed with more iterations keeps the spacing and goes on taking snapshots
            self.snapshot_every = max(cfg.iterations / cfg.snapshots, cfg.iterations_per_fixation)
        done = len(self.snapshots["iteration"])
        return self.iteration >= self.snapshot_every * (done + 1) - 1e-9

    def state_dict(self) -> dict:
        return {
            "iteration": self.iteration,
            "visited_states": torch.tensor(np.array(self.visited_states).reshape(-1, 3)),
            "fixation_rewards": torch.tensor(self.fixation_rewards, dtype=torch.float64),
            "snapshots": {"iteration": list(self.snapshots["iteration"]),
                          **{n: (torch.stack(self.snapshots[n]) if self.snapshots[n] else torch.zeros(0))
                             for n in POLICIES}},
            "snapshot_every": self.snapshot_every,
        }

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        self.visited_states = list(state["visited_states"].numpy())
        self.fixation_rewards = state["fixation_rewards"].tolist()
        snaps = state["snapshots"]
        self.snapshots = {"iteration": list(snaps["iteration"]), **{n: list(snaps[n]) for n in POLICIES}}
        self.snapshot_every = state.get("snapshot_every")
