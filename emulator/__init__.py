"""Emulator of an iCub-like head looking at textured planes (DESIGN §2, §5).

Scene, head kinematics, renderer, saliency-driven saccade schedule, DVS pixel model. Public API:
``project`` and ``DVS``.
"""

from .dvs import DVS
from .head import Gaze, Head, eye_poses
from .renderer import project, render, render_fixation_windows, render_window
from .scene import Scene, TextureError, load_textures, make_scene
from .schedule import Fixation, Schedule

__all__ = ["DVS", "Gaze", "Head", "eye_poses", "project", "render", "render_fixation_windows", "render_window", "Scene",
           "TextureError", "load_textures", "make_scene", "Fixation", "Schedule"]
