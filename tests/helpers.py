"""Helpers that several test modules share (conftest.py puts this folder on the path)."""

import re
import time

import numpy as np

from emulator.scene import Scene


def free_endpoint() -> str:
    """A zenoh endpoint on a free loopback port."""
    from aec_events.transport import loopback_endpoint
    return loopback_endpoint()


def wait_for(condition, timeout=5.0) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout`` seconds pass (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.02)
    return False


def node_pids(lines) -> dict:
    """Each node's newest pid, from `up`'s log lines."""
    return {name: int(pid) for name, pid in re.findall(r"(\w+) (?:re)?started, pid (\d+)", "\n".join(lines))}


def dot_scene(depth=0.8, size=401, dot=(230.0, 160.0)):
    """A dark texture with one bright Gaussian dot; returns the scene and the dot's 3-D point."""
    v, u = np.mgrid[:size, :size]
    tex = np.exp(-((u - dot[0]) ** 2 + (v - dot[1]) ** 2) / (2 * 1.5 ** 2)).astype(np.float32)
    texel = depth / 114.5 * 0.5
    scene = Scene(tex, depth, texel, origin_u=size / 2, origin_v=size / 2)
    point = np.array([texel * (dot[0] - size / 2), texel * (dot[1] - size / 2), depth])
    return scene, point


def centroid(image):
    """The brightness centroid (x, y) of an image's bright part."""
    image = np.where(image > 0.2 * image.max(), image, 0)
    v, u = np.mgrid[:image.shape[0], :image.shape[1]]
    return np.array([(u * image).sum(), (v * image).sum()]) / image.sum()
