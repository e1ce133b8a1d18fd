"""Policies of the runs reported in the README, loadable with ``aec_events.load_policy``."""

from pathlib import Path

PRETRAINED_DIR = Path(__file__).parent


def pretrained_path(name: str) -> Path:
    """Path of a shipped policy by run name (e.g. ``frames-offset+15``)."""
    path = PRETRAINED_DIR / f"{name}.pt"
    if not path.is_file():
        names = sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))
        raise FileNotFoundError(f"no pretrained policy {name!r}; shipped: {', '.join(names) or 'none'}")
    return path
