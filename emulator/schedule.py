"""The training schedule of the paper (§3.1; docs/conventions.md): scenes, saliency-driven saccades,
fixations.

A new scene (texture, depth) every ``saccades_per_scene`` saccades; each saccade goes to a
salient point of the plane whose gaze stays within +-``gaze_limit_deg`` and whose pre-saccadic
image lies far enough inside both sensors for a full window; vergence fixates the target with
the head's baseline. Each fixation starts by putting the head in its geometry
(``Head.at_fixation``), so a re-calibration takes effect at its fixation wherever the schedule
runs. The schedule owns its random stream and is serializable (``state_dict``) so training can
resume.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aec_events.geometry import (FOCAL_PX, PRINCIPAL_POINT, SENSOR_HEIGHT, SENSOR_WIDTH,
                                 depth_for_vergence, fixation_angles)

from .head import Gaze, Head
from .renderer import project, render
from .saliency import PATCH_PX, sample_target, self_information
from .scene import make_scene

DEPTH_RANGE_M = (0.3, 1.5)
SALIENCY_HALF_FOV_DEG = 30.0


@dataclass(frozen=True)
class Fixation:
    """One saccade and the fixation after it."""
    scene: object
    target_m: np.ndarray
    pre_commanded: Gaze
    pre_actual: Gaze
    post_commanded: Gaze
    post_actual: Gaze
    scene_changed: bool


# "aligned": each photograph upright in the head frame, its rows horizontal (the paper does not
# say); "random": turned by a uniform angle per scene, so no edge orientation is favoured
TEXTURE_ORIENTATIONS = ("aligned", "random")
# "depth": the plane's depth uniform over DEPTH_RANGE_M (the paper); "uniform": vergence straight
# ahead uniform over the evaluation grid's 3-15 deg
VERGENCE_SAMPLINGS = ("depth", "uniform")
# "sensor": any target whose pre-saccadic window lies inside both sensors, a 4:3 rectangle, so
# saccades reach farther in pan than in tilt; "disc": the target's pre-saccadic image also lies
# within the largest circle about the principal point that holds a full window, so saccades are
# alike in every direction (docs/experiments.md: the cycloversion's reward is the change over
# each saccade, and unequal pan and tilt statistics bias its compromise away from Listing's law)
SACCADE_FIELDS = ("sensor", "disc")
# "drawn": each scene drawn anew; "reflected": every other scene the point reflection of the one
# before through the straight-ahead line (its texture turned by 180 deg, its saccades' targets
# reflected where the gaze allows), so that the odd moments of the gaze cancel pair by pair
SCENE_ORDERS = ("drawn", "reflected")


class Schedule:
    def __init__(self, textures, head: Head, rng: np.random.Generator,
                 saccades_per_scene: int = 10, gaze_limit_deg: float = 25.0,
                 vergence_sampling: str = "uniform", window_px: int = 110,
                 texel_px: float = 1.0, texture_orientation: str = "random",
                 saccade_field: str = "sensor", scene_order: str = "drawn"):
        if vergence_sampling not in VERGENCE_SAMPLINGS:
            raise ValueError(f"vergence sampling must be one of {', '.join(VERGENCE_SAMPLINGS)}, "
                             f"got {vergence_sampling!r}")
        if texture_orientation not in TEXTURE_ORIENTATIONS:
            raise ValueError(f"texture orientation must be one of {', '.join(TEXTURE_ORIENTATIONS)}, "
                             f"got {texture_orientation!r}")
        if saccade_field not in SACCADE_FIELDS:
            raise ValueError(f"saccade field must be one of {', '.join(SACCADE_FIELDS)}, got {saccade_field!r}")
        if scene_order not in SCENE_ORDERS:
            raise ValueError(f"scene order must be one of {', '.join(SCENE_ORDERS)}, got {scene_order!r}")
        self.texture_orientation = texture_orientation
        self.saccade_field = saccade_field
        self.reflected_scenes = scene_order == "reflected"
        self._scene_targets: list[int] = []   # the targets of the scene the next one reflects
        self.reflection_misses = 0            # reflected targets out of reach: drawn instead
        self.textures = textures
        self.head = head
        self.rng = rng
        self.saccades_per_scene = saccades_per_scene
        self.gaze_limit_deg = gaze_limit_deg
        self.vergence_sampling = vergence_sampling
        self.window_margin_px = window_px / 2.0
        self.texel_px = texel_px
        self.saccade_index = 0
        self.scene_params = None
        self.gaze_actual = None  # actual gaze at the end of the last fixation
        self.gaze_commanded = Gaze(0.0, 0.0, 0.0)
        self._scene = None

    # --- scenes ---------------------------------------------------------------------------
    def _sample_depth(self) -> float:
        if self.vergence_sampling == "uniform":
            # vergence straight ahead uniform over the evaluation grid's 3-15 deg, so training
            # covers what evaluation measures (docs/departures.md)
            return float(depth_for_vergence(self.rng.uniform(3.0, 15.0), self.head.baseline_m))
        return float(self.rng.uniform(*DEPTH_RANGE_M))

    def _build_scene(self, params):
        index, depth, ou, ov, *angle = params  # no angle: a texture aligned with the head
        scene = make_scene(self.textures, int(index), depth, ou, ov, FOCAL_PX, self.texel_px, *angle)
        self._scene = scene
        # Candidate targets: patch centres of the 2x-downsampled view from the head centre.
        f = FOCAL_PX / 2
        half = int(np.ceil(f * np.tan(np.radians(SALIENCY_HALF_FOV_DEG)))) + PATCH_PX // 2
        size = 2 * half
        K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
        view = render(scene, np.eye(3), np.zeros(3), size_px=(size, size), K=K)
        self._saliency = self_information(view).ravel()
        n = size - PATCH_PX + 1
        centre = np.arange(n) + (PATCH_PX - 1) / 2 - (size - 1) / 2
        u, v = np.meshgrid(centre, centre)
        rays = np.stack([u / f, v / f, np.ones_like(u)], -1).reshape(-1, 3)
        self._candidates = rays * depth
        self._aimed_baseline_m = None
        self._aim()

    def _aim(self) -> None:
        """The gaze that fixates each candidate target with the head's baseline (again only if
        the baseline changed since)."""
        if self._aimed_baseline_m == self.head.baseline_m:
            return
        P, T, V = fixation_angles(self._candidates, self.head.baseline_m)
        self._candidate_gaze = np.stack([P, T, V], -1)
        self._in_range = (np.abs(P) <= self.gaze_limit_deg) & (np.abs(T) <= self.gaze_limit_deg)
        self._aimed_baseline_m = self.head.baseline_m

    def _reflecting(self) -> bool:
        return self.reflected_scenes and (self.saccade_index // self.saccades_per_scene) % 2 == 1

    def _new_scene(self):
        if self._reflecting():   # the same plane, its texture turned about the straight-ahead point
            index, depth, ou, ov, *angle = self.scene_params
            self.scene_params = (index, depth, ou, ov, ((angle[0] if angle else 0.0) + 180.0) % 360.0)
        else:
            self._scene_targets = []
            index = int(self.rng.integers(len(self.textures)))
            h, w = self.textures[index].shape
            self.scene_params = (index, self._sample_depth(), float(self.rng.uniform(0, w)),
                                 float(self.rng.uniform(0, h)))
            if self.texture_orientation == "random":  # drawn last: "aligned" keeps its stream
                self.scene_params += (float(self.rng.uniform(0.0, 360.0)),)
        self._build_scene(self.scene_params)
        # Keep the gaze direction of the last fixation, converged on the new plane.
        P, T = self.gaze_commanded.version, self.gaze_commanded.tilt
        direction = np.array([np.tan(np.radians(P)) / np.cos(np.radians(T)), -np.tan(np.radians(T)), 1.0])
        point = direction * self._scene.depth_m
        self.gaze_commanded = Gaze(*map(float, fixation_angles(point, self.head.baseline_m)))
        self.gaze_actual = self.head.actual(self.gaze_commanded)

    # --- saccades -------------------------------------------------------------------------
    def _valid_targets(self, gaze: Gaze) -> np.ndarray:
        uv_l, uv_r = project(self._candidates, gaze.version, gaze.tilt, gaze.vergence,
                             baseline_m=self.head.baseline_m)
        m = self.window_margin_px
        radius = (min(SENSOR_WIDTH, SENSOR_HEIGHT) - 1) / 2.0 - m
        inside = np.ones(len(self._candidates), bool)
        for uv in (uv_l, uv_r):
            with np.errstate(invalid="ignore"):
                inside &= ((uv[:, 0] >= m) & (uv[:, 0] <= SENSOR_WIDTH - 1 - m)
                           & (uv[:, 1] >= m) & (uv[:, 1] <= SENSOR_HEIGHT - 1 - m))
                if self.saccade_field == "disc":
                    inside &= np.hypot(uv[:, 0] - PRINCIPAL_POINT[0], uv[:, 1] - PRINCIPAL_POINT[1]) <= radius
        amplitude = np.hypot(self._candidate_gaze[:, 0] - gaze.version,
                             self._candidate_gaze[:, 1] - gaze.tilt)
        return self._in_range & inside & (amplitude >= 1.0)

    def next_fixation(self) -> Fixation:
        self.head.at_fixation(self.saccade_index)  # a re-calibration starts with its fixation
        scene_changed = self.saccade_index % self.saccades_per_scene == 0
        if scene_changed:
            self._new_scene()
        self._aim()
        pre_commanded, pre_actual = self.gaze_commanded, self.gaze_actual
        valid = self._valid_targets(pre_actual)
        k = None
        if self._reflecting():
            # the candidates lie on a grid symmetric about the straight-ahead line
            reflected = len(self._candidates) - 1 - self._scene_targets[self.saccade_index % self.saccades_per_scene]
            if valid[reflected]:
                k = reflected
            else:
                self.reflection_misses += 1
        if k is None:
            if not valid.any():  # cannot happen inside +-25 deg; fall back to the plane's centre
                valid = self._in_range.copy()
            k = sample_target(self._saliency, valid, self.rng)
        if self.reflected_scenes and not self._reflecting():
            self._scene_targets.append(int(k))
        post_commanded = Gaze(*map(float, self._candidate_gaze[k]))
        post_actual = self.head.actual(post_commanded)
        self.gaze_commanded, self.gaze_actual = post_commanded, post_actual
        self.saccade_index += 1
        return Fixation(self._scene, self._candidates[k].copy(), pre_commanded, pre_actual,
                        post_commanded, post_actual, scene_changed)

    # --- persistence ----------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "head_rng": self.head.rng.bit_generator.state,
                "saccade_index": self.saccade_index, "scene_params": self.scene_params,
                "scene_targets": list(self._scene_targets), "reflection_misses": self.reflection_misses,
                "gaze_commanded": self.gaze_commanded.as_array().tolist(),
                "gaze_actual": None if self.gaze_actual is None else self.gaze_actual.as_array().tolist()}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.head.rng.bit_generator.state = state["head_rng"]
        self.saccade_index = state["saccade_index"]
        self._scene_targets = list(state.get("scene_targets", []))   # none in older checkpoints
        self.reflection_misses = int(state.get("reflection_misses", 0))
        self.scene_params = state["scene_params"]
        self.gaze_commanded = Gaze(*state["gaze_commanded"])
        self.gaze_actual = None if state["gaze_actual"] is None else Gaze(*state["gaze_actual"])
        if self.scene_params is not None:
            self._build_scene(self.scene_params)
