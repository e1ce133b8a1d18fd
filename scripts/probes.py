"""What the probe scripts share: a checkpoint's stages with its code frozen, and the reward of
chosen torsions on a fixation, made by the same functions training uses."""

import copy
import json
import sys

import numpy as np

from aec_events.embedded import EmbeddedTrainer
from aec_events.encoder import FrozenEncoder
from aec_events.event_windows import fixation_windows
from aec_events.messages import TorsionCommand
from emulator import load_named_textures, render_fixation_windows


def frozen_run(checkpoint):
    """(the run resumed from ``checkpoint``, an encoder with its code frozen)."""
    run = EmbeddedTrainer.resume(checkpoint)
    run.source.worker = "thread"  # these scripts run at module level: no process to spawn from them
    return run, FrozenEncoder.of(run.encoder.state_dict())


def commands(post, pre=None) -> list:
    """Torsion commands of (Cs, Cg) pairs (deg) at the new gaze and, optionally, the pre-saccadic one
    (default: the same as ``post``)."""
    pre = post if pre is None else pre
    return [TorsionCommand(0, i, float(cs), float(cg), float(pcs), float(pcg))
            for i, ((cs, cg), (pcs, pcg)) in enumerate(zip(post, pre))]


def rewards(run, encoder, delivery, torsion_commands, interpolation=None, post_slice_us=None,
            firings: list | None = None) -> np.ndarray:
    """The reward of each command on one delivered fixation, under the frozen code: rendered with
    its torsion (frames) or the fixation's events remapped by it (events); a run of an
    event-driven encoder (``--encoder event|firmware``) is scored by a copy of it (scoring it
    learns), its firings and all, and ``encoder`` is not used; then ``firings``, if given, gets
    the fixation's firings per sample appended."""
    if delivery.events is not None and run.config.encoder != "dense":
        scoring = copy.deepcopy(run.event_scoring)
        scored = np.array([r.reward for r in scoring.score(delivery.events, torsion_commands)])
        if firings is not None:
            firings.append(len(scoring.encoder.last_firings.unit) / len(torsion_commands))
        return scored
    if delivery.events is None:
        windows = render_fixation_windows(run.head, delivery.fixation, torsion_commands)
    else:
        windows = fixation_windows(delivery.events, torsion_commands, post_slice_us=post_slice_us,
                                   interpolation=interpolation or run.config.event_interpolation)
    return np.array([r.reward for r in encoder.score(windows, torsion_commands, 0)])


def policy_torsion(run, state) -> tuple[float, float]:
    """The policies' mean (Cs, Cg) at a commanded gaze (P, T, V)."""
    return run.actors["cycloversion"].mean(state), run.actors["cyclovergence"].mean(state)


def per_scene(checkpoint, folder, probe, describe, json_path=None) -> dict:
    """``probe(run, frozen)`` on each image of ``folder`` (default: the default photographs) made
    the only texture of the checkpoint's run, resumed afresh for each; ``describe(name, result)``
    prints a line as each ends; the results by scene, written to ``json_path`` if given."""
    results = {}
    for name, texture in load_named_textures(folder):
        run, frozen = frozen_run(checkpoint)
        run.source.eyes.schedule.textures = [texture]
        results[name] = probe(run, frozen)
        run.source.close()
        print(describe(name, results[name]), file=sys.stderr, flush=True)
    if json_path:
        json_path.write_text(json.dumps(results, indent=1) + "\n")
    return results
