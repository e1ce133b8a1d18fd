"""Shipped policies: loaded by name, each at the defaults of its kind, its results.json entry
what a fresh evaluation gives, whether its bars are met as recorded; ship_results names,
refuses and records."""

import importlib.util
import json
import re
import shlex
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from aec_events import evaluate, load_policy, pretrained
from aec_events.checkpoint import CheckpointError, write_checkpoint
from aec_events.cli import build_parser, config_from_args, main
from aec_events.config import TrainConfig
from aec_events.policy import TorsionNet, parameters_vector
from aec_events.policy_file import POLICY_FORMAT
from aec_events.pretrained import (EXECUTION_FIELDS, bars_met, departures_from_defaults,
                                   name_for, resolved_config, shipped_names)

ROOT = Path(__file__).resolve().parents[1]
# the shipped set: the canonical seeds, the second scene set, the recorded run and the
# event-driven and firmware encoders' canonical runs (each evaluation here takes ~2 s)
MAX_SHIPPED = 28
# keys of a results.json entry that evaluate() does not write
SHIP_KEYS = ("command", "commit", "alignment", "bars_met")


def write_policy(path: Path, seed: int = 0, **config) -> dict:
    """A policy file with random nets (no training): what a run's policy.pt holds."""
    cfg = TrainConfig(**config).to_dict()
    g = torch.Generator().manual_seed(seed)
    nets = {n: parameters_vector(TorsionNet(generator=g)) for n in ("cycloversion", "cyclovergence")}
    write_checkpoint(path, {"format": POLICY_FORMAT, "config": cfg, "policies": nets,
                            "actor_params": {n: {"anchor_primary": False} for n in nets}})
    return cfg


def command_config(command: str) -> dict:
    """The run configuration that a results.json command trains."""
    argv = shlex.split(command)
    assert argv[:2] == ["aec-events", "train"], command
    return config_from_args(build_parser().parse_args(argv[1:])).to_dict()


def without_execution(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in EXECUTION_FIELDS}


def assert_same_evaluation(entry: dict, fresh: dict) -> None:
    """An entry equals a fresh evaluation up to float32 rounding of the nets on another CPU."""
    assert set(entry) - set(SHIP_KEYS) == set(fresh)
    # the entry holds the full configuration, a superset of the evaluation's
    assert {k: entry["config"][k] for k in fresh["config"]} == fresh["config"]
    recorded, now = flat({k: v for k, v in entry.items() if k in fresh and k != "config"}), flat(fresh)
    assert set(recorded) == set(now) - {k for k in now if k.startswith("config.")}
    for key, value in recorded.items():
        if value is None or now[key] is None:  # e.g. no snapshot from which RMSE stays <= 0.5
            assert value is now[key], key
        else:
            assert value == pytest.approx(now[key], rel=1e-6, abs=1e-9), key


def flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def test_a_shipped_name_loads_a_path_that_exists_wins_and_an_unknown_name_lists_the_shipped(
        tmp_path, monkeypatch, capsys):
    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    monkeypatch.setattr(pretrained, "PRETRAINED_DIR", shipped)
    write_policy(shipped / "events-o+15-seed0.pt", offset_deg=15.0)
    (shipped / "results.json").write_text(json.dumps({"events-o+15-seed0": {"offset_deg": 15.0}}))
    assert shipped_names() == ["events-o+15-seed0"]
    assert pretrained.results() == {"events-o+15-seed0": {"offset_deg": 15.0}}
    assert pretrained.pretrained_path("events-o+15-seed0") == shipped / "events-o+15-seed0.pt"

    by_name = load_policy("events-o+15-seed0")
    by_path = load_policy(shipped / "events-o+15-seed0.pt")
    P, T, V = np.meshgrid(np.linspace(-20, 20, 5), np.linspace(-20, 20, 5), [3.0, 9.0], indexing="ij")
    assert by_name.offset_deg == 15.0
    assert np.array_equal(by_name.cyclovergence(P, T, V), by_path.cyclovergence(P, T, V))

    monkeypatch.chdir(tmp_path)   # a file of that name here is what the user means
    write_policy(tmp_path / "events-o+15-seed0", offset_deg=-15.0)
    assert load_policy("events-o+15-seed0").offset_deg == -15.0
    (tmp_path / "events-o+15-seed0").unlink()

    with pytest.raises(CheckpointError, match=r"events-o\+0-seed0: no such file, nor the name of a "
                       r"shipped policy \(shipped: events-o\+15-seed0\)"):
        load_policy("events-o+0-seed0")
    with pytest.raises(FileNotFoundError, match=r"shipped: events-o\+15-seed0"):
        pretrained.pretrained_path("frames-offset+15")

    assert main(["eval", "events-o+15-seed0", "--grid", "5"]) == 0   # the CLI takes names too
    assert "offset=15.0 deg" in capsys.readouterr().out
    assert main(["eval", "events-o+0-seed0"]) == 2
    assert "shipped: events-o+15-seed0" in capsys.readouterr().err


def test_names_say_what_a_policy_is_and_only_results_changing_departures_refuse_it():
    events = TrainConfig(input="events", iterations=100_000, offset_deg=15.0, seed=0, threads=1,
                         sensor_worker="thread", prefetch_fixations=0, checkpoint_every=100).to_dict()
    frames = TrainConfig(input="frames", offset_deg=-15.0, seed=3).to_dict()
    recorded = TrainConfig(recording="runs/rec_o10.mcap", recording_window_s=[0, 60], offset_deg=10.0,
                           gassom_from="runs/sim/checkpoint.pt", learn="cyclovergence").to_dict()
    assert [name_for(c) for c in (events, frames, recorded)] == \
        ["events-o+15-seed0", "frames-o-15-seed3", "recorded-o+10-seed0"]
    assert name_for(TrainConfig(offset_deg=0.0).to_dict()) == "events-o+0-seed0"
    assert [departures_from_defaults(c) for c in (events, frames, recorded)] == [[], [], []]

    assert departures_from_defaults({**frames, "n_subspaces": 100}) == ["n_subspaces: 100, default 900"]
    assert departures_from_defaults({**frames, "learn": "cyclovergence"}) == \
        ["learn: 'cyclovergence', default 'both'"]   # only a recorded run may learn one policy
    assert departures_from_defaults({**events, "gassom": {"sigma_n": 0.3}}) == \
        ["gassom: {'sigma_n': 0.3}, default {}"]
    # a field a run predates counts as that run ran it: an old file counted at the nearest pixel
    old = {k: v for k, v in frames.items() if k != "event_interpolation"}
    assert departures_from_defaults(old) == \
        ["event_interpolation: 'nearest' (absent: as runs before the field), default 'smooth'"]
    assert departures_from_defaults({k: v for k, v in frames.items() if k != "encoder"}) == []
    assert "anneal" in departures_from_defaults({**frames, "anneal": True})[0]   # not a field


def test_a_project_scene_set_is_a_setting_named_in_the_policy_and_a_users_folder_refuses_it():
    second = TrainConfig(textures="scenes/second", offset_deg=15.0, seed=1).to_dict()
    assert name_for(second) == "events-second-o+15-seed1"
    assert name_for({**second, "input": "frames", "textures": "scenes/second/"}) == "frames-second-o+15-seed1"
    assert departures_from_defaults(second) == []
    for folder in ("/home/me/photos", "scenes/second/../../etc", "my_scenes"):
        assert departures_from_defaults({**second, "textures": folder}) == \
            [f"textures {folder!r} is not one of the project's scene sets (scenes/NAME)"]
        with pytest.raises(ValueError, match="scene sets"):
            name_for({**second, "textures": folder})


def test_bars_are_those_of_the_kind():
    good = {"cycloversion": {"rmse_deg": 0.3, "fit": {"f": -0.5}},
            "cyclovergence": {"rmse_deg": 0.3, "fit": {"f": 0.5}}}
    assert bars_met("events-o+15-seed0", good)
    for policy, field, value in (("cycloversion", "rmse_deg", 0.51), ("cyclovergence", "rmse_deg", 0.51),
                                 ("cycloversion", "f", -0.39), ("cycloversion", "f", -0.61),
                                 ("cyclovergence", "f", 0.39), ("cyclovergence", "f", 0.61)):
        bad = json.loads(json.dumps(good))
        (bad[policy]["fit"] if field == "f" else bad[policy])[field] = value
        assert not bars_met("frames-o+0-seed0", bad), (policy, field, value)
    held = {"cycloversion": {"rmse_deg": 1.19, "fit": {"f": 0.0}},
            "cyclovergence": {"rmse_deg": 0.9, "fit": {"f": 0.3}},
            "alignment": {"before_median_deg": -9.8, "after_median_deg": -0.5}}
    assert bars_met("recorded-o+10-seed0", held)
    for key, value in (("cyclovergence", {"rmse_deg": 1.01, "fit": {"f": 0.3}}),
                       ("alignment", {"before_median_deg": -9.8, "after_median_deg": -1.1}),
                       ("alignment", None)):
        assert not bars_met("recorded-o+10-seed0", {**held, key: value}), (key, value)


def test_ship_results_names_refuses_and_records_the_full_config_and_command(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("ship_results", ROOT / "scripts" / "ship_results.py")
    ship = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ship)
    shipped = tmp_path / "repo" / "aec_events" / "pretrained"
    shipped.mkdir(parents=True)
    monkeypatch.setattr(ship, "ROOT", tmp_path / "repo")
    monkeypatch.setattr(ship, "PRETRAINED_DIR", shipped)
    shutil.copyfile(ROOT / "README.md", tmp_path / "repo" / "README.md")
    (tmp_path / "repo" / "docs").mkdir()
    shutil.copyfile(ROOT / "docs" / "results.md", tmp_path / "repo" / "docs" / "results.md")
    (tmp_path / "good").mkdir()
    (tmp_path / "tuned").mkdir()
    config = write_policy(tmp_path / "good" / "policy.pt", input="frames", offset_deg=-15.0,
                          iterations=30, threads=1)
    write_policy(tmp_path / "tuned" / "policy.pt", input="frames", n_subspaces=100)

    assert ship.main([str(tmp_path / "good"), str(tmp_path / "tuned")]) == 2   # nothing shipped
    assert list(shipped.iterdir()) == [] and [p.name for p in (tmp_path / "repo" / "docs").iterdir()] == ["results.md"]

    assert ship.main([str(tmp_path / "good"), "--commit", "0123abc"]) == 0
    assert sorted(p.name for p in shipped.iterdir()) == ["frames-o-15-seed0.pt", "results.json"]
    assert (tmp_path / "repo" / "docs" / "frames-o-15-seed0.png").stat().st_size > 10_000
    entry = json.loads((shipped / "results.json").read_text())["frames-o-15-seed0"]
    assert entry["config"] == json.loads(json.dumps(config)) and entry["commit"] == "0123abc"
    assert entry["command"].endswith("--out runs/frames-o-15-seed0")
    assert without_execution(command_config(entry["command"])) == without_execution(entry["config"])
    assert_same_evaluation(entry, evaluate(load_policy(shipped / "frames-o-15-seed0.pt")))
    assert entry["bars_met"] is False   # 30 iterations: shipped all the same, and said so
    assert "| missed |" in ship.results_table({"frames-o-15-seed0": entry})
    assert "| frames-o-15 | 1 of 1 |" in ship.seeds_table({"frames-o-15-seed0": entry})
    # the tables are those of what is shipped (one by one in docs/results.md, over seeds in the
    # README), the rest of each file as it was, the paper's rows included
    for file, table in (("docs/results.md", ship.results_table), ("README.md", ship.seeds_table)):
        text = (tmp_path / "repo" / file).read_text()
        assert table({"frames-o-15-seed0": entry}) in text, file
        assert "| paper (frames, iCub simulator" in text, file
        assert "| `events-o+15-seed0` |" not in text and "| events-o+15 |" not in text, file
        assert text.count("\n") == (ROOT / file).read_text().count("\n") - \
            (len(table(pretrained.results()).split("\n")) - 3), file


def test_every_shipped_policy_is_at_the_defaults_and_evaluates_as_recorded_bars_included():
    """Every file in aec_events/pretrained (none is a pass only while results.json lists none
    either): at the defaults of its kind, named for its setting, its results.json entry a
    fresh evaluation on the paper's 100^3 grid (about 10 s a policy), its command training
    the same configuration, whether its bars are met as recorded (``bars_met``)."""
    names = shipped_names()
    listed = pretrained.results()
    assert len(names) <= MAX_SHIPPED
    assert sorted(listed) == names, "results.json and the shipped files must name the same policies"
    for name in names:
        policy = load_policy(name)
        entry = listed[name]
        assert name_for(policy.config) == name
        assert departures_from_defaults(policy.config) == [], name
        assert entry["config"] == json.loads(json.dumps(resolved_config(policy.config))), name
        assert set(entry["config"]) == set(TrainConfig().to_dict()), name
        assert without_execution(command_config(entry["command"])) == without_execution(entry["config"]), name
        assert re.fullmatch(r"[0-9a-f]{7,40}", entry["commit"]), name
        fresh = evaluate(policy)
        assert_same_evaluation(entry, fresh)
        assert entry["bars_met"] == bars_met(name, {**fresh, "alignment": entry.get("alignment")}), (
            name, fresh["cycloversion"]["rmse_deg"], fresh["cyclovergence"]["rmse_deg"], entry.get("alignment"))
        assert (ROOT / "docs" / f"{name}.png").is_file(), name


def test_the_package_reaches_its_shipped_policies_and_its_docstring_examples_are_real():
    # after a plain `import aec_events`, in a fresh interpreter (here, this module imported it)
    fresh = subprocess.run([sys.executable, "-c", "import aec_events; "
                            "print(aec_events.pretrained.PRETRAINED_DIR, aec_events.pretrained.shipped_names())"],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert fresh.returncode == 0, fresh.stderr[-2000:]
    assert fresh.stdout.split()[0] == str(ROOT / "aec_events" / "pretrained")
    assert pretrained.PRETRAINED_DIR == ROOT / "aec_events" / "pretrained"
    # every shipped-name example in a docstring of the package is a name of today's scheme
    examples = set()
    for path in (ROOT / "aec_events").rglob("*.py"):
        examples |= set(re.findall(r"``((?:events|frames|recorded)-[\w+.-]*)``", path.read_text()))
    assert examples
    assert all(re.fullmatch(r"(events|frames|recorded)-o[+-]\d+(\.\d+)?-seed\d+", e) for e in examples), examples
    shipped = set(shipped_names())
    assert not shipped or examples <= shipped, examples - shipped   # once policies ship, real ones


def test_the_wheel_holds_the_message_definitions_and_the_shipped_policies_without_a_warning(tmp_path):
    source = tmp_path / "src"   # a copy: building writes build/ and *.egg-info beside the sources
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for package in ("aec_events", "emulator", "firmware_model"):
        shutil.copytree(ROOT / package, source / package, ignore=shutil.ignore_patterns("__pycache__"))
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                            "--no-index", "-w", str(tmp_path / "wheel"), str(source)],
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr[-2000:]
    assert "warning" not in (built.stdout + built.stderr).lower(), built.stdout[-3000:]
    with zipfile.ZipFile(next((tmp_path / "wheel").glob("*.whl"))) as wheel:
        names = set(wheel.namelist())
    assert {f"aec_events/msg/{p.name}" for p in (ROOT / "aec_events" / "msg").glob("*.msg")} <= names
    assert len(list((ROOT / "aec_events" / "msg").glob("*.msg"))) >= 5
    shipped = {f"aec_events/pretrained/{p.name}" for p in (ROOT / "aec_events" / "pretrained").glob("*.pt")}
    assert shipped | {"aec_events/pretrained/results.json", "firmware_model/README.md"} <= names
