"""Emulator of an iCub-like head with two event cameras looking at textured planes.

Exports: ``DVS`` (the pixel model: any linear-intensity video to address events), ``Gaze``,
``Head`` and ``eye_poses`` (head kinematics, motor noise, camera offset), ``project``,
``render``, ``render_window`` and ``render_fixation_windows`` (exact perspective images and a
frames fixation's windows), ``Scene``, ``make_scene``, ``load_textures`` and ``TextureError``
(textured fronto-parallel planes), ``Fixation`` and ``Schedule`` (the training schedule's
saliency-driven saccades). The event-camera head itself is ``emulator.sensor.EventSensor``.
"""

# The stages below use the events' layout and the geometry of aec_events, whose configuration
# in turn names the emulator's stages: import that package first, whichever a user imports first.
import aec_events  # noqa: F401

from .dvs import DVS
from .head import Gaze, Head, eye_poses
from .renderer import project, render, render_fixation_windows, render_window
from .scene import Scene, TextureError, load_named_textures, load_textures, make_scene
from .schedule import Fixation, Schedule

__all__ = ["DVS", "Gaze", "Head", "eye_poses", "project", "render", "render_fixation_windows", "render_window", "Scene",
           "TextureError", "load_named_textures", "load_textures", "make_scene", "Fixation", "Schedule"]
