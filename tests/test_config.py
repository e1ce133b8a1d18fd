"""The run configuration is the one source of the command line, its checks and its choices."""

import argparse
import ast
import dataclasses
import inspect
from pathlib import Path

import pytest

from aec_events import config as config_module
from aec_events.cli import build_parser, config_from_args, main
from aec_events.config import ConfigError, TrainConfig
from aec_events.launch import node_command

ROOT = Path(__file__).resolve().parents[1]
RUN_FLAGS = ["--input", "--iterations", "--offset", "--motor-noise", "--seed", "--subspaces",
             "--vergence-sampling", "--textures", "--texture-orientation", "--threads",
             "--sensor-worker", "--checkpoint-every", "--gassom", "--actor", "--sensor", "--dvs",
             "--explore-pre", "--event-interpolation", "--learn", "--gassom-from"]


def subparser(name: str) -> argparse.ArgumentParser:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def options(parser: argparse.ArgumentParser) -> dict:
    return {flag: action for action in parser._actions for flag in action.option_strings}


@pytest.mark.parametrize("command", ["train", "up", "record"])
def test_the_run_options_are_the_config_fields(command):
    parser = subparser(command)
    flags = options(parser)
    wanted = RUN_FLAGS + (["--from-recording"] if command != "record" else [])
    assert set(wanted) <= set(flags)
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    defaults = TrainConfig()
    derived = [a for a in parser._actions if a.dest in fields]
    assert len(derived) >= len(wanted) - 1  # every run option but --dvs is a field
    for action in derived:
        f = fields[action.dest]
        assert f.metadata["help"] in action.help
        assert action.choices == f.metadata["choices"]
        if isinstance(getattr(defaults, f.name), dict):
            assert action.default is None and action.nargs == "*"
        elif f.name == "offset_deg":  # not given: 0, or a recording's own
            assert action.default is None
        elif f.name == "iterations" and command == "train":  # not given: the default, or a resumed run's own
            assert action.default is None
        else:
            assert action.default == getattr(defaults, f.name)
    argv = {"train": ["train"], "up": ["up"], "record": ["record", "x.mcap"]}[command]
    assert config_from_args(parser.parse_args(argv[1:])) == TrainConfig()


def test_a_changed_field_default_changes_the_cli_default(monkeypatch):
    fields = TrainConfig.__dataclass_fields__
    monkeypatch.setattr(fields["threads"], "default", 7)
    monkeypatch.setattr(fields["texture_orientation"], "default", "aligned")
    args = subparser("train").parse_args([])
    assert args.threads == 7 and args.texture_orientation == "aligned"
    assert subparser("bench").parse_args([]).threads == 7


def test_the_texture_orientation_default_is_random_and_aligned_stays_an_option():
    assert TrainConfig().texture_orientation == "random"
    action = options(subparser("train"))["--texture-orientation"]
    assert action.default == "random" and "aligned" in action.choices
    assert "vertical edges" in action.help and "+0.75" in action.help


def test_library_defaults_are_the_run_defaults():
    from aec_events.event_windows import count_windows, event_windows
    from emulator import Schedule
    run = TrainConfig()
    schedule = inspect.signature(Schedule).parameters
    assert schedule["vergence_sampling"].default == run.vergence_sampling
    assert schedule["texture_orientation"].default == run.texture_orientation
    for function in (count_windows, event_windows):
        assert inspect.signature(function).parameters["interpolation"].default == run.event_interpolation


def test_the_choices_are_the_implementing_modules_lists():
    from aec_events.controller import EXPLORED, LEARNED
    from aec_events.event_windows import INTERPOLATIONS
    from aec_events.fixation_source import SENSOR_WORKERS
    from emulator.schedule import TEXTURE_ORIENTATIONS, VERGENCE_SAMPLINGS
    choices = {f.name: f.metadata["choices"] for f in dataclasses.fields(TrainConfig)}
    assert choices["event_interpolation"] is INTERPOLATIONS
    assert choices["vergence_sampling"] is VERGENCE_SAMPLINGS
    assert choices["texture_orientation"] is TEXTURE_ORIENTATIONS
    assert choices["sensor_worker"] is SENSOR_WORKERS
    assert choices["explore_pre"] == tuple(EXPLORED) and choices["learn"] == tuple(LEARNED)


def test_each_choice_list_is_written_once():
    from aec_events.config import INPUTS
    from aec_events.event_windows import INTERPOLATIONS
    from aec_events.fixation_source import SENSOR_WORKERS
    from aec_events.learner import ESTIMATORS
    from aec_events.transport import CLOCKS, MODES
    from emulator.schedule import TEXTURE_ORIENTATIONS, VERGENCE_SAMPLINGS
    from emulator.sensor import SACCADE_MODES
    lists = [INPUTS, INTERPOLATIONS, SENSOR_WORKERS, ESTIMATORS, CLOCKS, MODES, TEXTURE_ORIENTATIONS,
             VERGENCE_SAMPLINGS, SACCADE_MODES]
    written = []  # every literal tuple, list or set of two or more words in the code
    for path in [*ROOT.glob("aec_events/**/*.py"), *ROOT.glob("emulator/**/*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and len(node.elts) > 1 and all(
                    isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
                written.append((frozenset(e.value for e in node.elts), f"{path.name}:{node.lineno}"))
    for choices in lists:
        places = [where for words, where in written if words == frozenset(choices)]
        assert len(places) == 1, f"{choices} written at {', '.join(places)}"


@pytest.mark.parametrize("argv, python", [
    (["--actor", "bogus=1"], {"actor": {"bogus": 1}}),
    (["--actor", "lr_actor=fast"], {"actor": {"lr_actor": "fast"}}),
    (["--actor", "cyclovergance.lr_actor=5"], {"actor": {"cyclovergance.lr_actor": 5}}),
    (["--actor", "estimator=newton"], {"actor": {"estimator": "newton"}}),
    (["--gassom", "tau=-1"], {"gassom": {"tau": -1}}),
    (["--gassom", "n_subspaces=16"], {"gassom": {"n_subspaces": 16}}),
    (["--sensor", "saccade=jump"], {"sensor": {"saccade": "jump"}}),
    (["--sensor", "post_slices=3"], {"sensor": {"post_slices": 3}}),
    (["--sensor", "slice_us=0.5"], {"sensor": {"slice_us": 0.5}}),
    (["--dvs", "pos_threshold=-1"], {"sensor": {"dvs": {"pos_threshold": -1}}}),
    (["--dvs", "thershold=1"], {"sensor": {"dvs": {"thershold": 1}}}),
    (["--subspaces", "10"], {"n_subspaces": 10}),
])
def test_a_python_users_bad_override_is_the_clis_error(argv, python, tmp_path, capsys):
    with pytest.raises(ConfigError) as exc:
        TrainConfig(**python)
    message = str(exc.value)
    field = next(iter(python))
    key = next(iter(python[field])) if isinstance(python[field], dict) else field
    assert field in message and key.split(".")[0] in message
    assert main(["train", *argv, "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.strip() == f"aec-events train: error: {message}"
    assert not (tmp_path / "run").exists()


def test_a_wrong_type_or_value_of_a_field_is_one_clear_error():
    for kw, words in [({"iterations": "100"}, ["iterations", "an int"]),
                      ({"offset_deg": None}, ["offset_deg", "a float"]),
                      ({"vergence_sampling": "log"}, ["vergence sampling 'log'", "depth, uniform"]),
                      ({"threads": 0}, ["threads", ">= 1"]),
                      ({"actor": ["lr_actor"]}, ["actor", "dict"]),
                      ({"recording_window_s": [1.0]}, ["recording_window_s", "[start, end]"])]:
        with pytest.raises(ConfigError) as exc:
            TrainConfig(**kw)
        assert all(word in str(exc.value) for word in words), str(exc.value)
    assert TrainConfig(offset_deg=5).offset_deg == 5.0 and isinstance(TrainConfig(offset_deg=5).offset_deg, float)
    assert TrainConfig(textures=Path("/x")).to_dict()["textures"] == "/x"  # JSON-able


def test_from_dict_reads_old_files_and_rejects_unknown_keys(monkeypatch):
    config = TrainConfig(offset_deg=15.0, actor={"cyclovergence.lr_actor": 10.0}, sensor={"slice_us": 50_000})
    assert TrainConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ConfigError, match="unknown key.*iteratons"):
        TrainConfig.from_dict({"input": "events", "iteratons": 100})
    # a run's file from before the options: what it ran with
    written = {k: v for k, v in TrainConfig(input="frames").to_dict().items()
               if k not in ("event_interpolation", "texture_orientation")}
    old = TrainConfig.from_dict({**written, "explore_pre": True})
    assert (old.event_interpolation, old.texture_orientation, old.explore_pre) == ("nearest", "aligned", "both")
    # a config written by hand, or an importer's: the defaults for what it does not say
    assert TrainConfig.from_dict({"input": "frames", "offset_deg": 10.0}) == TrainConfig(input="frames", offset_deg=10.0)
    monkeypatch.setattr(config_module, "RETIRED_KEYS", frozenset({"switch_interval"}))
    assert TrainConfig.from_dict({"switch_interval": 0.001}) == TrainConfig()


def test_the_sensor_config_is_resolved_once_and_checked_with_the_run():
    config = TrainConfig(sensor={"slice_us": 50_000, "dvs": {"refractory_us": 50}})
    sensor = config.sensor_config
    assert sensor is config.sensor_config
    assert sensor.slice_us == 50_000 and sensor.dvs == {"refractory_us": 50} and sensor.roi
    assert TrainConfig(sensor={"post_slices": 10}).sensor_config.post_slices == 10
    config.sensor = {"slice_us": 20_000}  # changed after the fact: resolved again
    assert config.sensor_config.slice_us == 20_000
    with pytest.raises(ConfigError, match="post_slices"):
        dataclasses.replace(config, iterations_per_fixation=4, sensor={"post_slices": 10})


def test_every_node_command_takes_the_endpoint_options():
    parser = build_parser()
    for command, extra in [("sensor", []), ("encoder", []), ("controller", []), ("record", ["x.mcap"]),
                           ("replay", ["x.mcap"])]:
        args = parser.parse_args([command, *extra, "--connect", "tcp/127.0.0.1:9000",
                                  "--listen", "tcp/127.0.0.1:9001", "--wait-s", "5"])
        assert (args.connect, args.listen, args.wait_s) == (["tcp/127.0.0.1:9000"], ["tcp/127.0.0.1:9001"], 5.0)
        defaults = parser.parse_args([command, *extra])
        assert (defaults.connect, defaults.listen, defaults.wait_s) == (None, None, 60.0)
    up = parser.parse_args(["up", "--listen", "tcp/127.0.0.1:9002", "--wait-s", "7"])
    assert (up.listen, up.wait_s) == ("tcp/127.0.0.1:9002", 7.0)
    # up starts each node with these options: its command line parses back
    command = node_command("encoder", Path("run/config.json"), "tcp/127.0.0.1:9002", "realtime",
                           Path("run"), 7.0)
    args = parser.parse_args(command[command.index("encoder"):])
    assert (args.command, args.connect, args.wait_s, args.clock, args.config) == (
        "encoder", ["tcp/127.0.0.1:9002"], 7.0, "realtime", "run/config.json")


def test_no_help_text_points_at_internal_notes():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    texts = [parser.format_help()] + [p.format_help() for p in action.choices.values()]
    assert all("DESIGN" not in text for text in texts)
