"""Write the second scene set (scenes/second/): images the project's default set does not hold
and no default was tuned on, of several kinds, plus procedural textures of controlled statistics.

    python scripts/make_scene_set.py [OUT_DIR] [--seed S]

Kinds: photographs and scientific images that scikit-image and matplotlib ship but the default
set leaves out (textured, sparse, text-like), dark versions of two of them (most pixels near
black, detail in the shadows, one bright region), and procedural textures drawn from ``--seed``:
1/f and 1/f^2 noise, sums of gratings at random angles, sparse dots. Same seed, same files.
"""
import argparse
import json
from pathlib import Path

import cv2
import numpy as np

SIDE = 512

# name -> (where it comes from, kind, licence)
PHOTOGRAPHS = {
    "grace_hopper": ("matplotlib sample_data/grace_hopper.jpg", "textured", "public domain (US Navy photograph)"),
    "clock_motion": ("skimage.data.clock", "textured", "public domain (Stefan van der Walt)"),
    "retina": ("skimage.data.retina", "sparse", "CC0 1.0 (Mikael Häggström, Wikimedia Commons)"),
    "cell": ("skimage.data.cell", "sparse", "CC0 1.0 (scikit-image)"),
    "horse": ("skimage.data.horse", "sparse", "CC0 1.0 (Andreas Preuss, openclipart)"),
    "text": ("skimage.data.text", "text-like", "public domain (Wikipedia, File:Corner.png)"),
}
DARK = {"dark_clock": "clock_motion", "dark_grace_hopper": "grace_hopper"}


def photograph(name: str) -> np.ndarray:
    import matplotlib
    import skimage.data
    source = PHOTOGRAPHS[name][0]
    if source.startswith("matplotlib"):
        path = Path(matplotlib.get_data_path()) / "sample_data" / source.split("/", 1)[1]
        return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    image = np.asarray(getattr(skimage.data, source.rsplit(".", 1)[1])())
    if image.dtype == bool:
        return image.astype(np.uint8) * 255
    if image.ndim == 3:
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY)
    image = image.astype(np.float64)
    return np.round(255 * (image - image.min()) / max(np.ptp(image), 1e-9)).astype(np.uint8)


def darkened(image: np.ndarray) -> np.ndarray:
    """Most of the image at 0-10% of full scale (a gamma of 3 pushes the mid-tones into the
    shadows), a bright disc in one corner so that a per-image normalization keeps it dark."""
    x = (image.astype(np.float64) / 255.0) ** 3 * 0.1
    h, w = x.shape
    yy, xx = np.mgrid[:h, :w]
    x[(yy - h * 0.12) ** 2 + (xx - w * 0.12) ** 2 < (min(h, w) * 0.06) ** 2] = 1.0
    return np.round(255 * x).astype(np.uint8)


def power_law_noise(rng, exponent: float) -> np.ndarray:
    """Gaussian noise whose amplitude spectrum falls as 1/f^exponent (natural images: about 1)."""
    fy, fx = np.meshgrid(np.fft.fftfreq(SIDE), np.fft.fftfreq(SIDE), indexing="ij")
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    spectrum = (rng.standard_normal((SIDE, SIDE)) + 1j * rng.standard_normal((SIDE, SIDE))) / f ** exponent
    spectrum[0, 0] = 0.0
    return np.real(np.fft.ifft2(spectrum))


def gratings(rng, count: int = 6) -> np.ndarray:
    """A sum of sinusoidal gratings at uniform random angles and periods of 6-40 texels."""
    yy, xx = np.mgrid[:SIDE, :SIDE].astype(np.float64)
    angles, periods = rng.uniform(0, np.pi, count), rng.uniform(6, 40, count)
    phases = rng.uniform(0, 2 * np.pi, count)
    return sum(np.sin(2 * np.pi * (xx * np.cos(a) + yy * np.sin(a)) / p + ph)
               for a, p, ph in zip(angles, periods, phases))


def sparse_dots(rng, density: float = 0.002, radius: int = 2) -> np.ndarray:
    """White dots of ``radius`` texels on black covering about density x pi r^2 of the plane."""
    image = np.zeros((SIDE, SIDE), np.uint8)
    n = int(density * SIDE * SIDE)
    for x, y in rng.integers(0, SIDE, (n, 2)):
        cv2.circle(image, (int(x), int(y)), radius, 255, -1)
    return image


def to_uint8(x: np.ndarray) -> np.ndarray:
    return np.round(255 * (x - x.min()) / max(np.ptp(x), 1e-9)).astype(np.uint8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="scenes/second", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    images, manifest = {}, {}
    for name, (source, kind, licence) in PHOTOGRAPHS.items():
        images[name] = photograph(name)
        manifest[name] = {"kind": kind, "source": source, "licence": licence}
    for name, of in DARK.items():
        images[name] = darkened(images[of])
        manifest[name] = {"kind": "dark", "source": f"{of}, darkened", "licence": manifest[of]["licence"]}
    procedural = {
        "noise_1_over_f": (to_uint8(power_law_noise(rng, 1.0)), "textured", "1/f amplitude spectrum"),
        "noise_1_over_f2": (to_uint8(power_law_noise(rng, 2.0)), "textured", "1/f^2 amplitude spectrum"),
        "gratings": (to_uint8(gratings(rng)), "textured", "6 gratings, random angles, periods 6-40 texels"),
        "dots": (sparse_dots(rng), "sparse", "dots of radius 2 texels, 0.002 per texel"),
    }
    for name, (image, kind, what) in procedural.items():
        images[name] = image
        manifest[name] = {"kind": kind, "source": f"procedural, seed {args.seed}: {what}",
                          "licence": "Apache-2.0 (made by this script)"}
    args.out.mkdir(parents=True, exist_ok=True)
    for name, image in images.items():
        scale = SIDE / max(image.shape)
        if scale < 1:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(args.out / f"{name}.png"), image)
    (args.out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"wrote {len(images)} images to {args.out}")


if __name__ == "__main__":
    main()
