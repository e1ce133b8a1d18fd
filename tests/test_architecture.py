"""The import graph shows the architecture: stages never import a runner or the recording
module, and the runners only wire stages (they build no message: every message they pass on or
record comes from a stage)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ["aec_events/" + m for m in ("address_filter", "command_guard", "controller", "encoder", "event_windows",
                                      "fixation_source", "gassom", "input_vectors", "learner",
                                      "policy", "geometry", "messages", "events")]
STAGES += [f"emulator/{p.stem}" for p in (ROOT / "emulator").glob("*.py") if p.stem != "__init__"]
RUNNERS_AND_IO = {"embedded", "nodes", "launch", "cli", "bench", "recording", "record_replay", "transport"}
MESSAGES = {"EventPacket", "SaccadeMarker", "Joints", "TorsionCommand", "Reward"}


def imported_modules(path: Path) -> set[str]:
    """The last part of every module a file imports, at any depth of the file."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.module:
                names.add(node.module.rsplit(".", 1)[-1])
            names.update(alias.name for alias in node.names)  # from . import recording
        elif isinstance(node, ast.Import):
            names.update(alias.name.rsplit(".", 1)[-1] for alias in node.names)
    return names


@pytest.mark.parametrize("stage", STAGES)
def test_a_stage_imports_no_runner_nor_the_recording_module(stage):
    assert not imported_modules(ROOT / f"{stage}.py") & RUNNERS_AND_IO


@pytest.mark.parametrize("runner", ["aec_events/embedded.py", "aec_events/nodes.py"])
def test_a_runner_builds_no_message(runner):
    calls = {node.func.id for node in ast.walk(ast.parse((ROOT / runner).read_text()))
             if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)}
    assert not calls & MESSAGES


def test_the_checks_see_imports_and_calls():
    # the two checks above would pass on a file they cannot read: they must see these
    assert {"recording", "build"} <= imported_modules(ROOT / "aec_events/embedded.py")
    tree = ast.parse((ROOT / "emulator/sensor.py").read_text())
    assert "EventPacket" in {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
