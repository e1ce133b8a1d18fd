"""The diagnostic scripts of docs/diagnostics.md run and say what their docstrings promise."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
SHIPPED_SEED1 = Path(__file__).resolve().parents[1] / "aec_events" / "pretrained" / "events-o+0-seed1.pt"


def script(name: str, *args) -> str:
    run = subprocess.run([sys.executable, str(SCRIPTS / name), *map(str, args)], capture_output=True,
                         text=True, timeout=300, cwd=SCRIPTS)
    assert run.returncode == 0, run.stdout + run.stderr
    return run.stdout


def test_fit_history_prints_every_kth_snapshot_of_both_policies():
    out = script("fit_history.py", "events-o+0-seed0", 40).splitlines()
    heads = [i for i, line in enumerate(out) if line.endswith("a b c d e f")]
    assert [out[i].split(":")[0] for i in heads] == ["cycloversion", "cyclovergence"]
    rows = [line.split() for line in out if not line.endswith("a b c d e f")]
    assert len(rows) == 2 * 3                       # snapshots 0, 40, 80 of the shipped 119
    values = np.array([[float(v) for v in row] for row in rows])
    assert values[:3, 0].tolist() == values[3:, 0].tolist() and np.all(np.diff(values[:3, 0]) > 0)
    assert np.all(np.isfinite(values)) and np.all(values[:, 1] >= 0)
    assert values[2, 1] < values[0, 1]              # the cycloversion learned between its first and 80th


def test_synthetic_learner_scene_optimum_noise_changes_the_run_and_zero_keeps_it():
    plain = script("synthetic_learner.py", "fixations=40", "seed=1")
    assert script("synthetic_learner.py", "fixations=40", "seed=1", "xi_cs=0", "xi_cg=0") == plain
    noisy = script("synthetic_learner.py", "fixations=40", "seed=1", "xi_cs=2.4")
    assert noisy != plain
    assert any(line.startswith("evaluated (last-quarter average): Cs RMSE") for line in noisy.splitlines())
    assert script("synthetic_learner.py", "fixations=40", "seed=1", "samples=10") == plain   # the default
    pairs = script("synthetic_learner.py", "fixations=40", "seed=1", "pairs=1")
    assert pairs != plain
    # the minimal rotation's torsion asked of each saccade, and a run's own gazes, each change it
    assert script("synthetic_learner.py", "fixations=40", "seed=1", "pairs=1", "area=1") != pairs
    assert script("synthetic_learner.py", "fixations=40", "seed=1", "pairs=1", f"states={SHIPPED_SEED1}") != pairs


def test_saccade_geometry_meets_the_half_angle_rule_and_a_runs_compromise_is_reported():
    sys.path.insert(0, str(SCRIPTS))
    import saccade_geometry as g
    # from the primary position a saccade is a minimal rotation already: Listing's law (Eq. 1 is
    # the law to second order, so a hundredth of a degree at 15 and -10 deg)
    assert abs(g.minimal_rotation_torsion((0.0, 0.0), (15.0, -10.0))) < 0.02
    # between tertiary gazes: -(p0 t1 - t0 p1)/2 to second order
    exact = g.minimal_rotation_torsion((20.0, 0.0), (0.0, 20.0))
    assert abs(exact - float(g.second_order_torsion(np.array([20.0, 0.0]), np.array([0.0, 20.0])))) < 0.1
    assert abs(exact + 3.56) < 0.01
    out = script("saccade_geometry.py", "compromise", SHIPPED_SEED1)
    # the training's saccades reach farther in pan than in tilt: a compromise short of f -0.5
    assert "autocorrelation pan +0.26 tilt +0.51" in out and "compromise over all:" in out and "f -0.38" in out


def test_saccade_geometry_directions_and_balance_sum_fixations_to_their_top_and_run_on_a_checkpoint(tmp_path):
    sys.path.insert(0, str(SCRIPTS))
    import saccade_geometry as g
    # rewards -(c1 - c0 - 0.2 (q1 - q0))^2: each fixation wants f 0.2 above Listing's -0.5
    gazes = np.random.default_rng(0).uniform(-25.0, 25.0, (200, 4))
    q0, q1 = (np.degrees(np.radians(gazes[:, i]) * np.radians(gazes[:, i + 1])) for i in (0, 2))
    shift = 0.2 * (q1 - q0)
    ones = np.ones(len(gazes))
    coef = np.stack([-ones, -ones, 2 * ones, 2 * shift, -2 * shift], 1)
    assert abs(g.summed_top(coef, gazes) + 0.3) < 1e-9
    assert abs(g.summed_top(coef * 7.0, gazes) + 0.3) < 1e-9         # the reward's scale does not move it
    trainer = EmbeddedTrainer(TrainConfig(input="frames", iterations=40, n_subspaces=16, threads=1, seed=2,
                                          snapshots=4))
    trainer.train(out_dir=tmp_path, progress=False)
    out = script("saccade_geometry.py", "directions", tmp_path / "checkpoint.pt", 3)
    assert "3 fixations" in out and "the rewards' top: f" in out and "(equal if it depends on the change alone)" in out
    assert sum(" saccades (" in line for line in out.splitlines()) == 3
    assert sum(line.strip().startswith("amplitude ") for line in out.splitlines()) == 4
    # half the fixations want f -0.3, half -0.7: a weighting that counts only one half balances
    # at its f, the reward's own weights in between
    half = np.arange(len(gazes)) < 100
    coef2 = coef.copy()
    coef2[~half, 3:5] *= -1
    w = np.stack([q1, q0], 1)
    assert abs(g.balance(coef2, gazes, w * half[:, None]) + 0.3) < 1e-9
    assert abs(g.balance(coef2, gazes, w * ~half[:, None]) + 0.7) < 1e-9
    assert -0.7 < g.summed_top(coef2, gazes) < -0.3
    out = script("saccade_geometry.py", "balance", tmp_path / "checkpoint.pt", 3)
    assert "3 fixations" in out
    assert [line.split()[1] for line in out.splitlines()[1:]] == ["reward", "learner,", "learner,"]


def test_probe_terms_scores_a_term_in_both_directions(tmp_path):
    trainer = EmbeddedTrainer(TrainConfig(input="frames", iterations=40, n_subspaces=16, threads=1, seed=2,
                                          snapshots=4))
    trainer.train(out_dir=tmp_path, progress=False)
    out = script("probe_terms.py", tmp_path / "checkpoint.pt", "cs", "b", "-0.2,0,0.2", 3).splitlines()
    assert out[0] == "term cs b deltas [-0.2, 0.0, 0.2]"
    mean = [float(v) for v in out[1].split("x1e3 ")[1].strip("[]").split(",")]
    assert mean[1] == 0.0 and mean[0] != 0.0 and mean[2] != 0.0   # paired: the delta 0 is the reference
    bad = subprocess.run([sys.executable, str(SCRIPTS / "probe_terms.py"), str(tmp_path / "checkpoint.pt"),
                          "cs", "g", "-1,0,1"], capture_output=True, text=True, timeout=120, cwd=SCRIPTS)
    assert bad.returncode != 0 and "usage" in bad.stderr


def test_tail_fractions_last_quarter_is_what_evaluation_gives():
    from aec_events.metrics import evaluate
    from aec_events.policy_file import load_policy
    out = script("tail_fractions.py", "frames-o+15-seed0", "--grid", 11).splitlines()
    rows = {line.split()[0]: line.split()[1:] for line in out[2:]}
    result = evaluate(load_policy("frames-o+15-seed0"), n=11)
    for name in ("cycloversion", "cyclovergence"):
        cells = rows[name]                       # RMSE / f for a quarter, a half, three quarters
        assert len(cells) == 9 and cells[1::3] == ["/"] * 3
        assert float(cells[0]) == round(result[name]["rmse_deg"], 3)
        assert float(cells[2]) == round(result[name]["fit"]["f"], 2)
