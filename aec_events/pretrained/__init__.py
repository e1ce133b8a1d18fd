"""The canonical policies that ship with the package, loadable by name.

Each file is named by what it is, ``{kind}[-{scenes}]-o{offset:+g}-seed{seed}``: ``kind`` is the
input (``events`` or ``frames``), ``event-encoder`` or ``firmware`` for events coded by the
event-driven encoder or its fixed-point model (``--encoder``), or ``recorded`` for a policy
learned from a recording; ``scenes`` the project's scene set it learned from
(``--textures scenes/NAME``), absent for the default photographs; ``offset`` the camera
orientation offset o in degrees. For example::

    import aec_events
    policy = aec_events.load_policy("events-o+15-seed0")   # a shipped name, or a path
    aec_events.pretrained.results()["events-o+15-seed0"]   # its evaluation, config, command

Every shipped policy was trained at the defaults of its kind (``departures_from_defaults``
finds none), every seed of a setting whether or not it meets the bars of its kind;
``results.json`` holds its evaluation, whether it meets them (``bars_met``), its full
configuration, the command that trains it again and the commit of the code that did. ``scripts/ship_results.py`` writes both.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

PRETRAINED_DIR = Path(__file__).parent
RESULTS_FILE = "results.json"

# Fields that change how a run executes, not what it learns: any value is at the defaults.
EXECUTION_FIELDS = ("threads", "sensor_worker", "prefetch_fixations", "checkpoint_every")
# Fields that say which setting a policy is of: they are in its name or are its length.
SETTING_FIELDS = ("input", "iterations", "offset_deg", "seed", "textures")
# The scene sets a shipped policy may learn from: the default photographs (textures None) or a
# folder of the project's scenes/, so that its command trains it again from a clone.
SCENE_SET = re.compile(r"scenes/([A-Za-z0-9_-]+)")
# What a policy learned from a recording has besides: the recording, and which GASSOMs and
# policies it starts from and learns.
RECORDED_FIELDS = ("recording", "recording_window_s", "gassom_from", "learn")


def shipped_names() -> list[str]:
    """Names of the shipped policies, sorted."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))


def pretrained_path(name: str) -> Path:
    """Path of a shipped policy by name (e.g. ``events-o+15-seed0``)."""
    path = PRETRAINED_DIR / f"{name}.pt"
    if not path.is_file():
        raise FileNotFoundError(f"no shipped policy {name!r}; shipped: {', '.join(shipped_names()) or 'none'}")
    return path


def results() -> dict:
    """``results.json``: per shipped name, its evaluation (``aec_events.evaluate``) with the
    full run configuration (``config``), the command that trains it (``command``) and the
    commit of the code that trained it (``commit``)."""
    path = PRETRAINED_DIR / RESULTS_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


# the kinds a run's encoder makes of an events run (the dense encoder's is ``events``)
ENCODER_KINDS = {"event": "event-encoder", "firmware": "firmware"}
KINDS = ("events", "frames", "recorded", *ENCODER_KINDS.values())


def kind_of(config: dict) -> str:
    """``recorded`` for a run fed by a recording, the encoder's kind for an event-driven
    encoder (``ENCODER_KINDS``), else its input (``events``, ``frames``)."""
    if config.get("recording"):
        return "recorded"
    return ENCODER_KINDS.get(config.get("encoder", "dense"), str(config.get("input", "events")))


def scene_set(config: dict) -> str | None:
    """The name of the project's scene set a run learned from (``scenes/NAME``), None for the
    default photographs; a folder outside the project's scene sets is an error naming it."""
    textures = config.get("textures")
    if textures is None:
        return None
    match = SCENE_SET.fullmatch(str(textures).rstrip("/"))
    if match is None:
        raise ValueError(f"textures {textures!r} is not one of the project's scene sets (scenes/NAME)")
    return match.group(1)


def name_for(config: dict) -> str:
    """The shipped name of a run's policy: ``{kind}[-{scenes}]-o{offset:+g}-seed{seed}``."""
    scenes = scene_set(config)
    return (f"{kind_of(config)}{'-' + scenes if scenes else ''}"
            f"-o{float(config.get('offset_deg', 0.0)):+g}-seed{int(config.get('seed', 0))}")


def defaults_of(kind: str) -> dict:
    """The run configuration at the defaults of a kind (a recorded run is an events run)."""
    from ..config import TrainConfig
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}: {', '.join(KINDS)}")
    encoder = {k: e for e, k in ENCODER_KINDS.items()}.get(kind, "dense")
    return TrainConfig(input="frames" if kind == "frames" else "events", encoder=encoder).to_dict()


def departures_from_defaults(config: dict) -> list[str]:
    """Where a run's configuration differs from the defaults of its kind in a field that
    changes what it learns, or lacks a field, one line each; empty for a run that may ship.
    Free are the execution fields, the setting fields (the scenes only as one of the
    project's scene sets) and, for a recorded run, its recording fields."""
    kind = kind_of(config)
    defaults = defaults_of(kind)
    try:
        scene_set(config)
    except ValueError as exc:
        return [str(exc)]
    free = set(EXECUTION_FIELDS) | set(SETTING_FIELDS) | (set(RECORDED_FIELDS) if kind == "recorded" else set())
    try:  # what the run did: a field it predates as files of its time ran (TrainConfig.from_dict)
        resolved = resolved_config(config)
    except ValueError as exc:
        return [str(exc)]
    out = []
    for key in sorted(set(defaults) | set(resolved)):
        if key not in free and _normal(resolved[key]) != _normal(defaults[key]):
            absent = "" if key in config else " (absent: as runs before the field)"
            out.append(f"{key}: {resolved[key]!r}{absent}, default {defaults[key]!r}")
    return out


def resolved_config(config: dict) -> dict:
    """Every field of a run's configuration, those it predates as it ran them."""
    from ..config import TrainConfig
    return TrainConfig.from_dict(config).to_dict()


def _normal(value):
    """Compare as JSON does: a tuple is a list."""
    return json.loads(json.dumps(value))


def bars_met(name: str, result: dict) -> bool:
    """Whether an evaluation (``aec_events.evaluate``) meets the bars of its kind.

    A policy learned at the emulator's defaults, from events or frames, meets the paper's
    result: RMSE to Listing's law <= 0.5 deg for both policies and the quadratic fit's f in
    [-0.6, -0.4] for cycloversion and in [0.4, 0.6] for cyclovergence. A ``recorded-*`` policy
    learns cyclovergence alone (cycloversion held at zero) from a short recording, as the
    paper's real-robot experiment: its bars are the cancelled camera offset, a residual
    orientation offset between the eyes' events within 1 deg (median over the fixations of
    ``result["alignment"]``, from ``aec_events.alignment``), and a cyclovergence RMSE to L2
    <= 1.0 deg (it sees far fewer gaze states than a simulated run).
    """
    cs, cg = result["cycloversion"], result["cyclovergence"]
    if name.startswith("recorded-"):
        alignment = result.get("alignment")
        return cg["rmse_deg"] <= 1.0 and alignment is not None and abs(alignment["after_median_deg"]) <= 1.0
    return (cs["rmse_deg"] <= 0.5 and cg["rmse_deg"] <= 0.5
            and -0.6 <= cs["fit"]["f"] <= -0.4 and 0.4 <= cg["fit"]["f"] <= 0.6)
