"""Sweeps: a 2 x 2 grid of short frame runs on a local Ray instance with 2 workers, two of them
failing at run time (their texture folder is not there yet) and retried once it is, the
finished runs skipped untouched, the table against `aec-events eval`; Ctrl-C ends the sweep and
its Ray instance; without Ray: the spec's rules, the names, a run dir started, resumed to the
spec's length, skipped or refused."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import skimage.data

from aec_events.cli import main
from aec_events.config import ConfigError, TrainConfig
from aec_events.sweep import METRICS, Progress, Run, Spec, SweepError, plan, run_name, train_argv

ROOT = Path(__file__).resolve().parents[1]
FINAL = {"config.json", "checkpoint.pt", "policy.pt", "eval.json", "policies.png", "train.log"}


def texture_folder(path: Path) -> Path:
    path.mkdir()
    for name in ("camera", "coins"):
        cv2.imwrite(str(path / f"{name}.png"), getattr(skimage.data, name)())
    return path


def read_rows(out: Path) -> dict:
    with open(out / "results.csv") as f:
        return {row["name"]: row for row in csv.DictReader(f)}


def test_a_sweep_reports_failures_skips_finished_runs_and_resumes(tmp_path, capsys):
    good, late = texture_folder(tmp_path / "good"), tmp_path / "late"
    spec = tmp_path / "spec.toml"
    spec.write_text(f"""
[base]
input = "frames"
iterations = 30
subspaces = 16            # a flag's name is a key too
[grid]
textures = [{json.dumps(str(good))}, {json.dumps(str(late))}]
seed = [1, 2]
""")
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2"]) == 1  # some failed
    printed = capsys.readouterr().out
    names = ["textures=good-seed1", "textures=good-seed2", "textures=late-seed1", "textures=late-seed2"]
    rows = read_rows(out)
    assert list(rows) == names
    assert [rows[n]["status"] for n in names] == ["done", "done", "failed", "failed"]
    assert "4/4 done" not in printed and "2/4 done (0 skipped), 0 running, 2 failed" in printed
    for name in names[2:]:
        error = (out / name / "error.txt").read_text()
        assert f"texture folder {late} does not exist" in error and "exit status 2" in error
        assert f"FAILED {name}: aec-events train: error: texture folder" in printed
        assert "does not exist" in rows[name]["error"]
    for name, seed in zip(names[:2], (1, 2)):
        assert {p.name for p in (out / name).iterdir()} == FINAL   # a train run dir
        config = TrainConfig.from_dict(json.loads((out / name / "config.json").read_text()))
        assert config == TrainConfig(input="frames", iterations=30, n_subspaces=16, threads=1,
                                     textures=str(good), seed=seed)
    assert json.loads((out / "sweep.json").read_text())["runs"] == names
    assert (out / "report" / "index.html").is_file()   # the sweep's report

    # the folder appears: the failed runs are retried, the finished ones left as they are
    shutil.copytree(good, late)
    kept = {p: (p.stat().st_mtime_ns, p.read_bytes()) for name in names[:2] for p in (out / name).iterdir()}
    assert main(["sweep", "--out", str(out), "--workers", "2"]) == 0   # the sweep recorded in --out
    printed = capsys.readouterr().out
    assert "2 finished already" in printed and "4/4 done (2 skipped), 0 running, 0 failed" in printed
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for name in names[:2] for p in (out / name).iterdir()} == kept
    assert f"start {names[2]}" in printed and f"start {names[3]}" in printed and names[0] not in printed
    assert (out / names[2] / "train.log").read_text().count(": aec-events train --input") == 2   # both attempts
    rows = read_rows(out)
    assert all(rows[n]["status"] == "done" for n in names)
    assert not any((out / n / "error.txt").exists() for n in names)

    # the table holds the evaluation of each run
    for name in names:
        assert main(["eval", str(out / name / "policy.pt"), "--json"]) == 0
        result = json.loads(capsys.readouterr().out)
        row = {k: float(rows[name][k]) for k in METRICS}
        for prefix, policy in (("cs", "cycloversion"), ("cg", "cyclovergence")):
            assert row[f"{prefix}_rmse_deg"] == pytest.approx(result[policy]["rmse_deg"], rel=1e-12)
            assert row[f"{prefix}_zero_torsion_rmse_deg"] == pytest.approx(result[policy]["zero_torsion_rmse_deg"], rel=1e-12)
            assert row[f"{prefix}_f"] == pytest.approx(result[policy]["fit"]["f"], rel=1e-9, abs=1e-12)
        assert int(rows[name]["iterations"]) == result["train"]["iterations"] == 30
    assert "| textures=late-seed2 | " in (out / "results.md").read_text()

    # a run dir that holds another run stops the sweep before anything runs
    assert main(["sweep", str(spec), "--out", str(out), "--motor-noise", "0.5"]) == 2
    err = capsys.readouterr().err
    assert f"{out / names[0]} holds another run" in err and "motor_noise_deg 0.0 (the spec: 0.5)" in err


def descendants(pid: int) -> set[int]:
    children = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                parent = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError):
                continue
            children.setdefault(parent, []).append(int(p.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def test_ctrl_c_ends_the_sweep_and_its_ray_instance(tmp_path):
    from helpers import wait_for
    out = tmp_path / "sweep"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    sweep = subprocess.Popen([sys.executable, "-m", "aec_events.cli", "sweep", "--grid", "seed=1",
                              "--input", "frames", "--iterations", "100000", "--subspaces", "16",
                              "--workers", "1", "--out", str(out)], env=env, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                             # as from a terminal: a suite started in the background inherits
                             # SIGINT ignored, and Python then never raises KeyboardInterrupt
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert wait_for(lambda: (out / "seed1" / "config.json").exists(), timeout=120)  # training
        ray_processes = descendants(sweep.pid)
        assert len(ray_processes) >= 3   # Ray's own processes and the run's worker
        os.killpg(sweep.pid, signal.SIGINT)   # Ctrl-C in a terminal: the whole process group
        printed, _ = sweep.communicate(timeout=180)   # Ray stops slowly on a loaded machine
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert sweep.returncode == 130, printed
    assert "interrupted; 1 run(s) unfinished" in printed
    assert wait_for(lambda: not any(Path(f"/proc/{p}").exists() for p in ray_processes), timeout=20)
    assert read_rows(out)["seed1"]["status"] == "unfinished" and not (out / "seed1" / "error.txt").exists()


def test_run_names_say_their_grid_values():
    assert run_name({"input": "events", "offset_deg": 15, "seed": 1, "motor_noise_deg": 0.5}) == "events-o+15-seed1-noise0.5"
    assert run_name({"offset_deg": -15.0, "encoder": "event", "n_subspaces": 16}) == "o-15-event-n16"
    assert run_name({"learn": "both", "gassom": {"lr_end": 0.01}, "textures": "/a/b/pics"}) == "learn=both-gassom.lr_end=0.01-textures=pics"
    runs = Spec({"iterations": 10}, {"offset": [0, 15], "seed": [0, 1]}).runs(Path("/s"))
    assert [r.name for r in runs] == ["o+0-seed0", "o+0-seed1", "o+15-seed0", "o+15-seed1"]
    assert runs[2].config.offset_deg == 15.0 and runs[2].config.threads == 1   # one thread a run
    assert runs[2].directory == Path("/s/o+15-seed0")


@pytest.mark.parametrize("base, grid, message", [
    ({}, {}, "no grid"),
    ({"seeds": 1}, {"seed": [1]}, "unknown key 'seeds'"),
    ({"snapshots": 5}, {"seed": [1]}, "snapshots is not an option of aec-events train"),
    ({"seed": 1}, {"seed": [1, 2]}, "seed both fixed and in the grid"),
    ({}, {"seed": 3}, "grid seed: a non-empty list"),
    ({}, {"seed": []}, "grid seed: a non-empty list"),
    ({}, {"motor-noise": [0.5, -1]}, "sweep run noise-1: motor_noise_deg: motor noise must be >= 0"),
    ({}, {"offset": [1, 1.0]}, r"two runs named o\+1 "),
])
def test_a_bad_spec_is_a_clear_error(base, grid, message):
    with pytest.raises(ConfigError, match=message):
        Spec(base, grid).runs(Path("/s"))


def test_a_spec_file_is_checked_and_merged_with_the_command_line(tmp_path):
    (tmp_path / "s.toml").write_text('[base]\nseed = 4\n[grid]\noffset = [0, 15]\n[grids]\n')
    with pytest.raises(ConfigError, match="unknown table.*grids"):
        Spec.read(tmp_path / "s.toml")
    (tmp_path / "s.toml").write_text('[base]\nseed = 4\niterations = 50\n[grid]\noffset = [0, 15]\n')
    spec = Spec.read(tmp_path / "s.toml").merged({"iterations": 20}, {"seed": [1, 2]})
    assert spec == Spec({"iterations": 20}, {"offset_deg": [0, 15], "seed": [1, 2]})
    (tmp_path / "bad.toml").write_text("[grid\n")
    with pytest.raises(ConfigError, match="not a valid spec"):
        Spec.read(tmp_path / "bad.toml")


def test_a_run_goes_to_train_as_its_own_options(tmp_path):
    overrides = dict(actor={"cyclovergence.lr_actor": 0.01, "estimator": "fisher"},
                     sensor={"slice_us": 10_000, "dvs": {"pos_threshold": 0.3}}, gassom={"lr_end": 0.02})
    config = TrainConfig(iterations=10, n_subspaces=16, offset_deg=-5.0, textures=str(tmp_path), **overrides)
    argv = train_argv(Run("r", {}, config, tmp_path / "r"))   # raises if train would run another config
    assert argv[:1] == ["train"] and argv[-3:] == ["--out", str(tmp_path / "r"), "--no-progress"]
    assert "--offset" in argv and "--iterations" in argv


def test_a_run_dir_is_skipped_resumed_started_or_refused(tmp_path):
    config = TrainConfig(iterations=20, n_subspaces=16, input="frames", threads=1, seed=1)
    run = Run("r", {"seed": 1}, config, tmp_path / "r")
    assert plan(run)[0] == "start"
    words = train_argv(run)
    assert main(words[:-3] + ["--iterations", "10", "--out", str(run.directory), "--no-progress"]) == 0
    action, argv = plan(run)   # a shorter run of the same config: continued to the spec's length
    assert action == "resume" and argv[1:5] == ["--resume", str(run.directory / "checkpoint.pt"), "--iterations", "20"]
    assert main(argv) == 0 and plan(run) == ("skip", None)
    other = Run("r", {"seed": 1}, TrainConfig(iterations=10, n_subspaces=16, input="frames", threads=1, seed=1), run.directory)
    with pytest.raises(SweepError, match=r"iterations 20 \(the spec: 10\)"):
        plan(other)   # ran longer than the spec asks


def test_progress_says_what_changed_with_an_eta():
    lines = []
    progress = Progress(total=5, skipped=1, slots=2, log=lines.append)
    progress.show(running=2, queued=2)
    progress.show(running=2, queued=2)   # nothing changed: no line
    progress.done, progress.seconds = 2, [90.0]
    progress.show(running=2, queued=1)
    assert lines == ["sweep: 1/5 done (1 skipped), 2 running, 0 failed, 2 queued",
                     "sweep: 2/5 done (1 skipped), 2 running, 0 failed, 1 queued, ETA 0:03:00"]


def test_the_shipped_sweep_specs_read_and_name_their_runs(tmp_path):
    specs = sorted((Path(__file__).resolve().parents[1] / "sweeps").glob("*.toml"))
    assert {p.stem for p in specs} >= {"seeds-events", "seeds-frames", "motor-noise"}
    for path in specs:
        runs = Spec.read(path).runs(tmp_path)
        assert len({r.name for r in runs}) == len(runs) > 1, path
    noise = Spec.read(specs[[p.stem for p in specs].index("motor-noise")]).runs(tmp_path)
    assert len(noise) == 21 and {r.config.motor_noise_deg for r in noise} == {0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0}


def test_results_over_the_seeds_give_mean_sd_the_worst_seed_and_the_bars():
    from aec_events.metrics import over_seeds

    def done(offset, seed, cs, cs_f, cg=0.2, cg_f=0.5):
        meets = cs <= 0.5 and cg <= 0.5 and -0.6 <= cs_f <= -0.4 and 0.4 <= cg_f <= 0.6
        return {"offset_deg": offset, "seed": seed, "status": "done", "cs_rmse_deg": cs, "cs_f": cs_f,
                "cg_rmse_deg": cg, "cg_f": cg_f, "bars": "yes" if meets else "no"}

    rows = [done(0, 0, 0.3, -0.5), done(0, 1, 0.5, -0.38), done(0, 2, 0.4, -0.55),
            done(15, 0, 0.2, -0.45, cg=0.7), {"offset_deg": 15, "seed": 1, "status": "failed"}]
    zero, fifteen = over_seeds(rows, ["offset_deg"])
    assert zero["offset_deg"] == 0 and zero["seeds done"] == "3 of 3"
    assert zero["Cs RMSE (deg)"] == "0.400 +- 0.100" and zero["worst Cs RMSE (deg)"] == "0.500 (seed 1)"
    assert zero["worst Cs f"] == "-0.380 (seed 1)" and zero["bars met"] == "2 of 3"   # seed 1: f outside the band
    assert fifteen["seeds done"] == "1 of 2" and fifteen["Cs RMSE (deg)"] == "0.200" and fifteen["bars met"] == "0 of 1"


def test_status_writes_the_results_as_they_stand_and_starts_nothing(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text('[base]\ninput = "frames"\niterations = 20\nsubspaces = 16\nthreads = 1\n[grid]\nseed = [1, 2]\n')
    out = tmp_path / "sweep"
    run = Spec.read(spec).runs(out)[0]
    words = train_argv(run)   # the first run, stopped halfway
    assert main(words[:-3] + ["--iterations", "10", "--out", str(run.directory), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(out), "--status"]) == 0
    table = capsys.readouterr().out
    assert f"| {run.name} | 1 | unfinished | 10 |" in table and "| seed2 | 2 | unfinished |  |" in table
    assert "Over the seeds" in table and "| 0 of 2 | - |" in table
    assert (out / "results.md").read_text() == table and not (out / "seed2").exists()
    assert main(["sweep", str(spec), "--out", str(tmp_path / "none"), "--status"]) == 2
    assert "no sweep there" in capsys.readouterr().err
