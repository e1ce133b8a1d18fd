"""What a set of scenes gives the learner to see (docs/scenes.md).

Per texture, a few fixations of the training schedule with that texture alone: the
post-saccadic events of the 110 px foveal window per eye and fixation, and the share of its
10 px cells that saw none. A scene whose fixations give fewer than ``SPARSE_EVENTS_PER_EYE``
events barely tells Listing's law from none in the reward (measured over both scene sets,
docs/scenes.md), so ``train --textures`` warns about it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .config import TrainConfig
from .geometry import PRINCIPAL_POINT

SPARSE_EVENTS_PER_EYE = 5_000
WINDOW_PX, CELL_PX = 110, 10


@dataclass(frozen=True)
class SceneCheck:
    name: str
    events_per_eye: float   # post-saccadic events in the foveal window, per eye and fixation
    empty_cells: float      # share of the window's 10 px cells without an event
    fixations: int

    @property
    def sparse(self) -> bool:
        return self.events_per_eye < SPARSE_EVENTS_PER_EYE


def foveal_counts(events: np.ndarray, principal_point=PRINCIPAL_POINT) -> tuple[int, float]:
    """(events inside the foveal window, share of its cells without one) of one eye's events."""
    x = events["x"].astype(np.int64) - int(principal_point[0] - WINDOW_PX / 2)
    y = events["y"].astype(np.int64) - int(principal_point[1] - WINDOW_PX / 2)
    inside = (x >= 0) & (x < WINDOW_PX) & (y >= 0) & (y < WINDOW_PX)
    cells = np.zeros((WINDOW_PX // CELL_PX,) * 2, bool)
    cells[y[inside] // CELL_PX, x[inside] // CELL_PX] = True
    return int(inside.sum()), float(1.0 - cells.mean())


def check_scenes(config: TrainConfig, fixations: int = 4, progress=None) -> list[SceneCheck]:
    """A SceneCheck of each texture of ``config.textures`` (default: the default photographs),
    each seen alone through the run's head and event camera for ``fixations`` saccades."""
    from emulator import load_named_textures
    from .build import build_address_filter, build_eyes, build_source
    config = dataclasses.replace(config, input="events", recording=None)
    checks = []
    for name, texture in load_named_textures(config.textures):
        _, eyes = build_eyes(config, textures=[texture])
        source = build_source(config, eyes, build_address_filter(config), worker="thread")
        counts = []
        try:
            for _ in range(fixations):
                events = source.next().events
                counts += [foveal_counts(events.post_left), foveal_counts(events.post_right)]
        finally:
            source.close()
        n, empty = np.mean(counts, axis=0)
        checks.append(SceneCheck(name, float(n), float(empty), fixations))
        if progress:
            progress(checks[-1])
    return checks


def format_checks(checks: list[SceneCheck]) -> str:
    rows = ["| scene | events per eye and fixation | empty cells | |", "|---|---|---|---|"]
    rows += [f"| {c.name} | {c.events_per_eye:,.0f} | {c.empty_cells:.2f} | "
             f"{'too sparse' if c.sparse else ''} |" for c in checks]
    return "\n".join(rows)
