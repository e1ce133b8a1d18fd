"""Scenes of the paper's protocol (§3.1; docs/conventions.md): a fronto-parallel textured plane at a depth.

Textures are natural photographs, by default those scikit-image bundles, or any folder of images.
The plane is unbounded (the texture repeats mirrored), so it covers both eyes' fields at every
gaze, as the paper's plane did. A texel subtends ``texel_px`` pixels of a camera looking straight
ahead, whatever the depth, so image statistics do not change with depth; disparity does.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

# Natural photographs bundled with scikit-image (no download); synthetic images are left out.
SKIMAGE_PHOTOGRAPHS = ("astronaut", "brick", "camera", "chelsea", "coffee", "coins", "grass",
                       "gravel", "hubble_deep_field", "immunohistochemistry", "moon", "rocket")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm")
MAX_TEXTURE_SIDE = 512


class TextureError(ValueError):
    pass


def _prepare(image: np.ndarray) -> np.ndarray:
    """Grey, float32 in [0, 1], at most MAX_TEXTURE_SIDE, slightly blurred against aliasing."""
    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image[..., :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    image = image.astype(np.float32)
    image = (image - image.min()) / max(float(np.ptp(image)), 1e-6)
    scale = MAX_TEXTURE_SIDE / max(image.shape)
    if scale < 1:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return cv2.GaussianBlur(image, (0, 0), 0.7)


def load_textures(folder: str | Path | None = None) -> list[np.ndarray]:
    """The scikit-image photographs, or every image in ``folder`` (clear error if there is none)."""
    return [texture for _, texture in load_named_textures(folder)]


def load_named_textures(folder: str | Path | None = None) -> list[tuple[str, np.ndarray]]:
    """(name, texture) of each texture ``load_textures`` gives: the photograph's name, or the
    file's stem. A file of the folder that does not read as an image is a TextureError naming it."""
    if folder is None:
        import skimage.data
        return [(name, _prepare(getattr(skimage.data, name)())) for name in SKIMAGE_PHOTOGRAPHS]
    folder = Path(folder)
    if not folder.is_dir():
        raise TextureError(f"texture folder {folder} does not exist")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    textures = []
    for path in files:
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise TextureError(f"{path}: not a readable image")
        textures.append((path.stem, _prepare(image)))
    if not textures:
        raise TextureError(f"texture folder {folder} holds no readable images "
                           f"({', '.join(IMAGE_SUFFIXES)})")
    return textures


@dataclass(frozen=True)
class Scene:
    """A plane z = depth_m in the head frame carrying ``texture``.

    Texture pixel (u, v) lies at head-frame (texel_m * (u - origin_u), texel_m * (v - origin_v),
    depth_m), turned by ``texture_angle_deg`` about the z axis; ``origin`` picks which part of the
    texture is straight ahead.
    """
    texture: np.ndarray
    depth_m: float
    texel_m: float
    origin_u: float
    origin_v: float
    texture_index: int = -1
    texture_angle_deg: float = 0.0  # the texture's rotation on the plane (about the z axis)

    def log_texture(self, eps: float) -> np.ndarray:
        """log(texture + eps), computed once per scene and eps (a DVS renders log intensity)."""
        cache = self.__dict__.setdefault("_log_textures", {})
        if eps not in cache:
            cache[eps] = np.log(self.texture.astype(np.float32) + np.float32(eps))
        return cache[eps]

    def plane_to_head(self) -> np.ndarray:
        """3x3 matrix from homogeneous texture pixels to head-frame points on the plane."""
        c, s_ = np.cos(np.radians(self.texture_angle_deg)), np.sin(np.radians(self.texture_angle_deg))
        rotation = self.texel_m * np.array([[c, -s_], [s_, c]])
        A = np.zeros((3, 3))
        A[:2, :2] = rotation
        A[:2, 2] = -rotation @ np.array([self.origin_u, self.origin_v])
        A[2, 2] = self.depth_m
        return A


def make_scene(textures, texture_index: int, depth_m: float, origin_u: float, origin_v: float,
               focal_px: float, texel_px: float = 1.0, texture_angle_deg: float = 0.0) -> Scene:
    return Scene(texture=textures[texture_index], depth_m=float(depth_m),
                 texel_m=float(depth_m) * texel_px / focal_px, origin_u=float(origin_u),
                 origin_v=float(origin_v), texture_index=int(texture_index),
                 texture_angle_deg=float(texture_angle_deg))
