"""Re-calibration: the camera offset or the baseline changes during a run (--offset-change,
--baseline-change); the emulated head changes at the right fixation wherever it runs, runs stay
reproducible and resumable, and the evaluation targets the offset in force."""

import dataclasses
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from aec_events.build import build_address_filter, build_eyes, build_source
from aec_events.cli import build_parser, config_from_args, main
from aec_events.config import ConfigError, TrainConfig, change_start, config_at, in_force_since
from aec_events.embedded import EmbeddedTrainer
from aec_events.geometry import helmholtz_from_rotation
from aec_events.messages import SaccadeMarker
from aec_events.metrics import evaluate, iterations_to_recover, rmse_history
from aec_events.policy_file import load_policy, policy_state, save_policy, tail_average
from emulator import Gaze, project

ROOT = Path(__file__).resolve().parents[1]
# fixation k starts at iteration 10 k: a change at 25 takes effect with fixation 3 (iteration 30)
CHANGE = dict(offset_change=[25, 10.0], baseline_change=[25, 80.0])


def small(**kw):
    base = dict(iterations=50, n_subspaces=16, threads=1, seed=5, snapshots=10, checkpoint_every=20)
    return TrainConfig(**{**base, **kw})


def test_a_change_is_parsed_from_iter_value_and_stored_as_a_pair(tmp_path):
    train = next(a for a in build_parser()._actions if a.dest == "command").choices["train"]
    args = train.parse_args(["--offset-change", "50000:10", "--baseline-change", "60000:72.5"])
    config = config_from_args(args)
    assert config.offset_change == [50000, 10.0] and config.baseline_change == [60000, 72.5]
    stored = json.loads(json.dumps(config.to_dict()))   # as config.json holds it
    assert stored["offset_change"] == [50000, 10.0] and stored["baseline_change"] == [60000, 72.5]
    assert TrainConfig.from_dict(stored) == config
    assert json.loads(json.dumps(TrainConfig().to_dict()))["offset_change"] is None
    assert TrainConfig(offset_change=(5, -3)).offset_change == [5, -3.0]   # a pair from Python


@pytest.mark.parametrize("kw, words", [
    ({"offset_change": "10"}, ["offset_change", "ITER:DEG", "'10'"]),
    ({"offset_change": "ten:5"}, ["offset_change", "ITER:DEG"]),
    ({"offset_change": "2.5:5"}, ["offset_change", "ITER:DEG"]),
    ({"offset_change": "-10:5"}, ["offset_change", "iteration must be >= 0", "-10"]),
    ({"offset_change": "10:nan"}, ["offset_change", "finite"]),
    ({"offset_change": [10]}, ["offset_change", "pair"]),
    ({"baseline_change": "10:0"}, ["baseline_change", "> 0 mm"]),
    ({"baseline_change": "10:-68"}, ["baseline_change", "> 0 mm"]),
    ({"baseline_change": "10:inf"}, ["baseline_change", "finite"]),
    ({"baseline_change": "10:68:1"}, ["baseline_change", "ITER:MM"]),
    ({"baseline_mm": 0.0}, ["baseline_mm", "> 0 mm"]),
    ({"offset_change": "10:5", "recording": "r.mcap"}, ["offset_change", "recording"]),
])
def test_a_bad_change_is_one_clear_error(kw, words):
    with pytest.raises(ConfigError) as exc:
        TrainConfig(**kw)
    assert all(word in str(exc.value) for word in words), str(exc.value)


def test_the_cli_names_a_malformed_change(tmp_path, capsys):
    assert main(["train", "--offset-change", "50000", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("aec-events train: error: offset_change:") and "ITER:DEG" in err
    assert not (tmp_path / "o").exists()


def test_config_at_applies_a_change_from_the_first_fixation_that_starts_at_or_after_it():
    config = small(offset_deg=2.0, offset_change=[25, 10.0], baseline_change=[40, 80.0])
    assert change_start(config, "offset_change") == 30 and change_start(config, "baseline_change") == 40
    assert (config_at(config, 29).offset_deg, config_at(config, 30).offset_deg) == (2.0, 10.0)
    assert (config_at(config, 39).baseline_mm, config_at(config, 40).baseline_mm) == (68.0, 80.0)
    assert config_at(config, 29) == config and config_at(config, 1000).offset_change == [25, 10.0]
    assert [in_force_since(config, i) for i in (0, 29, 30, 39, 40, 99)] == [0, 0, 30, 30, 40, 40]
    assert change_start(small(offset_change=[30, 1.0]), "offset_change") == 30   # on a fixation's start


def plan_target_px(delivery) -> np.ndarray:
    """The plan marker's target pixel in the right eye: where the sensor's geometry puts it."""
    plan = next(m for m in delivery.messages if isinstance(m, SaccadeMarker) and m.kind == "plan")
    return np.array(plan.target_right_px)


def test_the_event_camera_changes_geometry_at_the_fixation_in_its_worker_process():
    config = small(**CHANGE)
    _, eyes = build_eyes(config)
    ahead = build_source(config, eyes, worker="process")        # renders in a process of its own
    try:
        worker = [ahead.next() for _ in range(5)]
    finally:
        ahead.close()
    _, eyes = build_eyes(config)
    here = build_source(dataclasses.replace(config, prefetch_fixations=0), eyes)
    for k, delivery in enumerate(worker):
        fixation = delivery.fixation
        old = project(fixation.target_m, *fixation.pre_actual.as_array())[1]
        new = project(fixation.target_m, *fixation.pre_actual.as_array(), offset_deg=10.0, baseline_m=0.080)[1]
        assert np.allclose(plan_target_px(delivery), new if k >= 3 else old, atol=1e-6), k
        assert np.abs(new - old).max() > 1.0, k   # the two geometries put it apart
        assert np.allclose(plan_target_px(here.next()), plan_target_px(delivery))   # inline: the same
        # the head the inline source renders with: the right camera rolled by the offset in force
        (R_l, c_l), (R_r, c_r) = eyes.schedule.head.poses(Gaze(5.0, 3.0, 6.0), 0.0, 0.0)
        assert np.isclose(helmholtz_from_rotation(R_r)[2], 10.0 if k >= 3 else 0.0)
        assert np.isclose(helmholtz_from_rotation(R_l)[2], 0.0)
        assert np.allclose(c_r - c_l, [0.080 if k >= 3 else 0.068, 0.0, 0.0])


def test_the_events_themselves_turn_by_the_new_offset():
    from aec_events.alignment import residual_offset_deg
    config = small(offset_change=[25, 10.0], prefetch_fixations=0)
    _, eyes = build_eyes(config)
    source = build_source(config, eyes, build_address_filter(config))
    residual = [residual_offset_deg(source.next().events, 0.0, 0.0) for _ in range(5)]
    # the right window turned by -o matches the left best: 0 before the change, -10 after
    assert np.all(np.abs(residual[:3]) <= 1.5) and np.all(np.abs(np.array(residual[3:]) + 10.0) <= 1.5), residual


def test_frames_render_with_the_geometry_in_force():
    config = small(input="frames", **CHANGE)
    head, eyes = build_eyes(config)
    torsions, baselines = [], []
    for _ in range(5):
        delivery = eyes.deliver()
        (R_l, c_l), (R_r, c_r) = head.poses(delivery.fixation.post_actual, 0.0, 0.0)  # what frames render with
        torsions.append(helmholtz_from_rotation(R_r)[2])
        baselines.append(float(np.linalg.norm(c_r - c_l)))
    assert np.allclose(torsions, [0, 0, 0, 10, 10], atol=1e-9)
    assert np.allclose(baselines, [0.068] * 3 + [0.080] * 2)


@pytest.fixture(scope="module")
def frames_run(tmp_path_factory):
    """A frames run of 60 iterations, offset 0 -> 10 deg and baseline 68 -> 80 mm at 30, its
    checkpoint-time log lines."""
    out = tmp_path_factory.mktemp("changed")
    trainer = EmbeddedTrainer(small(input="frames", iterations=60, **CHANGE))
    lines = []
    trainer.train(out_dir=out, progress=False, log=lines.append)
    save_policy(trainer, out / "policy.pt")
    return trainer, out, lines


def test_same_seed_same_result_with_and_without_the_worker():
    runs = {}
    for name, kw in (("none", dict(prefetch_fixations=0)), ("thread", dict(sensor_worker="thread")),
                     ("process", dict(sensor_worker="process")), ("unchanged", dict(prefetch_fixations=0))):
        changes = {} if name == "unchanged" else CHANGE
        trainer = EmbeddedTrainer(small(iterations=40, **changes, **kw))
        trainer.train(progress=False)
        runs[name] = trainer
    for name in ("thread", "process"):
        assert np.array_equal(runs[name].fixation_rewards, runs["none"].fixation_rewards), name
        for policy in runs[name].actors:
            assert torch.equal(runs[name].actors[policy].average, runs["none"].actors[policy].average)
    # the same run up to the change, another one from its fixation on
    unchanged, changed = runs["unchanged"].fixation_rewards, runs["none"].fixation_rewards
    assert np.array_equal(unchanged[:3], changed[:3]) and unchanged[3] != changed[3]


@pytest.mark.parametrize("stop", [20, 40])   # before the change, after it
def test_a_resumed_run_applies_the_change_as_an_unbroken_one(tmp_path, frames_run, stop):
    whole, _, _ = frames_run
    first = EmbeddedTrainer(small(input="frames", iterations=stop, **CHANGE))
    first.train(out_dir=tmp_path, progress=False)
    resumed = EmbeddedTrainer.resume(tmp_path / "checkpoint.pt", iterations=60)
    resumed.run_fixation()
    assert resumed.head.offset_deg == (10.0 if stop >= 30 else 0.0)   # fixation 2 or 4
    resumed.train(progress=False)
    assert resumed.head.offset_deg == 10.0 and resumed.head.baseline_m == 0.080
    assert np.allclose(resumed.fixation_rewards, whole.fixation_rewards)
    for name in whole.actors:
        assert torch.allclose(resumed.actors[name].average, whole.actors[name].average, atol=1e-6)


def test_the_evaluations_target_the_offset_in_force(frames_run):
    trainer, out, lines = frames_run
    # checkpoints at 20 (offset 0) and 40, 60 (offset 10): a nearly untrained cyclovergence
    # misses L2 by about the offset it must cancel
    cg = {int(line.split()[1]): float(line.split("'cg_rmse': '")[1].split("'")[0]) for line in lines}
    assert sorted(cg) == [20, 40, 60] and cg[20] < 4.0 and cg[40] > 8.0 and cg[60] > 8.0, lines
    policy = load_policy(out / "policy.pt")
    assert policy.offset_deg == 10.0 and policy.iteration == 60
    result = evaluate(policy, n=12)
    assert result["offset_deg"] == 10.0 and result["config"]["offset_change"] == [25, 10.0]
    assert result["cyclovergence"]["zero_torsion_rmse_deg"] > 9.5   # L2 at o = 10, not o = 0
    assert load_policy(out / "checkpoint.pt").offset_deg == 10.0
    hist = rmse_history(policy)
    before = [r for it, r in zip(hist["iteration"], hist["cyclovergence"]) if it < 30]
    after = [r for it, r in zip(hist["iteration"], hist["cyclovergence"]) if it >= 30]
    assert before and after and max(before) < 4.0 and min(after) > 8.0
    from aec_events.plots import policies_figure
    figure = policies_figure(policy, n=9)
    assert "offset +10 deg (from +0 at 30)" in figure._suptitle.get_text()
    assert "offset change at 30" in [t.get_text() for t in figure.axes[2].get_legend().get_texts()]
    import matplotlib.pyplot as plt
    plt.close(figure)
    # the evaluated policy averages the snapshots of the configuration in force only
    state = policy_state(trainer)
    snapshots = state["snapshots"]
    for name in ("cycloversion", "cyclovergence"):
        assert torch.equal(state["policies"][name], tail_average(snapshots, name, None, since=30))
        assert not torch.equal(state["policies"][name], tail_average(snapshots, name, None))


def test_iterations_to_recover_counts_from_the_change_to_staying_within():
    hist = {"iteration": [10, 20, 30, 40, 50, 60, 70],
            "cycloversion": [0.9, 0.4, 0.3, 0.3, 0.2, 0.2, 0.2],
            "cyclovergence": [0.9, 0.4, 9.0, 0.4, 0.7, 0.45, 0.3]}
    assert iterations_to_recover(hist, 0) == 60            # within at 20 and 40, out again after
    assert iterations_to_recover(hist, 30) == 30           # back within, to the end, from 60
    assert iterations_to_recover(hist, 30, threshold_deg=1.0) == 10
    assert iterations_to_recover(hist, 30, threshold_deg=0.1) is None
    assert iterations_to_recover(hist, 80) is None         # no snapshot after the start


def test_the_recalibration_script_measures_both_runs_and_plots(tmp_path, frames_run):
    _, changed, _ = frames_run
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    # at the new offset, and (to see it named) the old baseline
    trainer = EmbeddedTrainer(small(input="frames", iterations=30, offset_deg=10.0))
    trainer.train(progress=False)
    save_policy(trainer, fresh / "policy.pt")
    script = ROOT / "scripts" / "recalibration.py"
    run = subprocess.run([sys.executable, str(script), str(changed), str(fresh), "--json", "--threshold", "50",
                          "--plot", str(tmp_path / "recal.png")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["change_iteration"] == 30
    assert result["mismatch"] == ["baseline_mm 80 after the change, 68 in the fresh run"]
    assert "warning: the runs differ: baseline_mm" in run.stderr
    assert result["before"] == {"offset_deg": 0.0, "baseline_mm": 68.0}
    assert result["after"] == {"offset_deg": 10.0, "baseline_mm": 80.0}
    history = rmse_history(load_policy(changed / "policy.pt"))
    assert result["history"]["changed"] == history
    # within 50 deg all along: from the change's own snapshot on, and from the fresh run's first
    assert result["recovery_iterations"] == 0 and result["fresh_iterations"] == 10
    assert (tmp_path / "recal.png").stat().st_size > 10_000
    # a "changed" run with no change is an error
    spec = importlib.util.spec_from_file_location("recalibration", script)
    recalibration = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recalibration)
    with pytest.raises(ValueError, match="no offset_change nor baseline_change"):
        recalibration.measure(fresh, changed)


def test_the_distributed_sensor_node_applies_the_change_as_the_embedded_runner(tmp_path):
    # the nodes learn what the embedded runner learns with the change (the same seed without
    # it learns otherwise: test_same_seed_same_result_with_and_without_the_worker)
    from helpers import free_endpoint
    out = tmp_path / "up"
    changes = dict(offset_change=[5, 10.0], baseline_change=[5, 80.0])
    argv = ["--iterations", "20", "--subspaces", "16", "--threads", "1", "--seed", "5",
            "--offset-change", "5:10", "--baseline-change", "5:80"]
    assert main(["up", *argv, "--out", str(out), "--listen", free_endpoint(), "--wait-s", "60"]) == 0
    assert json.loads((out / "config.json").read_text())["offset_change"] == [5, 10.0]
    distributed = load_policy(out / "policy.pt")
    assert distributed.offset_deg == 10.0
    embedded = EmbeddedTrainer(TrainConfig(iterations=20, n_subspaces=16, threads=1, seed=5, **changes))
    embedded.train(progress=False)
    expected = policy_state(embedded)["policies"]
    shipped = torch.load(out / "policy.pt", weights_only=True)["policies"]
    for name in ("cycloversion", "cyclovergence"):
        assert torch.allclose(shipped[name], expected[name], atol=1e-6), name
