"""Short embedded runs: reward improves, runs are reproducible and resumable, files load."""

import json

import numpy as np
import pytest
import torch

from aec_events import evaluate, load_policy
from aec_events.cli import main
from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer
from aec_events.messages import Joints
from aec_events.policy_file import save_policy


def small_config(**kw):
    base = dict(iterations=300, n_subspaces=16, threads=1, seed=3, snapshots=10, offset_deg=5.0)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module", params=["events", "frames"])
def trained(request):
    trainer = EmbeddedTrainer(small_config(input=request.param))
    trainer.train(progress=False)
    return trainer


def test_reward_improves(trained):
    r = np.array(trained.fixation_rewards)
    assert len(r) == 30
    assert r[-10:].mean() > r[:5].mean() + 0.05  # the code learns: reconstruction error falls


def test_same_seed_same_result(trained):
    # for events, without the sensor thread: running the sensor ahead changes nothing
    again = EmbeddedTrainer(small_config(input=trained.config.input, prefetch_fixations=0))
    again.train(progress=False)
    for name in trained.actors:
        assert torch.equal(trained.actors[name].average, again.actors[name].average)
    assert np.array_equal(trained.fixation_rewards, again.fixation_rewards)
    other = EmbeddedTrainer(small_config(input=trained.config.input, seed=4))
    other.train(progress=False)
    assert not np.array_equal(trained.fixation_rewards, other.fixation_rewards)


def test_a_sensor_process_gives_the_same_run_as_no_prefetch():
    serial = EmbeddedTrainer(small_config(input="events", iterations=100, prefetch_fixations=0))
    serial.train(progress=False)
    ahead = EmbeddedTrainer(small_config(input="events", iterations=100, sensor_worker="process"))
    ahead.train(progress=False)
    assert np.array_equal(serial.fixation_rewards, ahead.fixation_rewards)
    for name in serial.actors:
        assert torch.equal(serial.actors[name].average, ahead.actors[name].average)
    assert ahead.stage_seconds["sensor"] > 0  # the process's stage times come back with its items


def test_resume_continues_the_same_run(tmp_path, trained):
    first = EmbeddedTrainer(small_config(input=trained.config.input, iterations=150))
    first.train(out_dir=tmp_path, progress=False)
    resumed = EmbeddedTrainer.resume(tmp_path / "checkpoint.pt", iterations=300)
    assert resumed.iteration == 150
    resumed.train(progress=False)
    for name in trained.actors:
        assert torch.allclose(trained.actors[name].average, resumed.actors[name].average, atol=1e-6)
    assert np.allclose(trained.fixation_rewards, resumed.fixation_rewards)


def test_policy_file_loads_and_evaluates(tmp_path, trained):
    save_policy(trained, tmp_path / "policy.pt")
    policy = load_policy(tmp_path / "policy.pt")
    assert policy.config["input"] == trained.config.input and policy.config["offset_deg"] == 5.0
    for key in ("input", "offset_deg", "motor_noise_deg", "seed", "iterations"):
        assert key in policy.config
    P, T, V = np.array([0.0, 10.0]), np.array([5.0, -5.0]), np.array([4.0, 8.0])
    assert policy.cycloversion(P, T, V).shape == (2,)
    assert np.allclose(policy.cyclovergence(P, T, V),
                       policy.cyclovergence_net(torch.tensor(np.stack([P, T, V], 1), dtype=torch.float32)).detach().numpy())
    with pytest.raises(ValueError, match="finite"):
        policy.cycloversion(np.nan, 0.0, 5.0)
    result = evaluate(policy, n=12)
    assert result["cyclovergence"]["zero_torsion_rmse_deg"] > 4.0  # the 5 deg offset
    assert len(policy.snapshots["iteration"]) == 10
    # the checkpoint itself loads as a policy too
    trained.save(tmp_path / "checkpoint.pt")
    assert np.allclose(load_policy(tmp_path / "checkpoint.pt").cycloversion(P, T, V), policy.cycloversion(P, T, V))


def test_cli_train_and_eval(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--iterations", "60", "--subspaces", "16", "--threads", "1", "--offset", "-15",
                 "--seed", "1", "--out", str(out), "--no-progress"]) == 0
    assert (out / "policies.png").stat().st_size > 10_000
    assert (out / "policy.pt").is_file() and (out / "checkpoint.pt").is_file()
    capsys.readouterr()
    assert main(["eval", str(out / "policy.pt"), "--json", "--grid", "10"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["config"]["offset_deg"] == -15.0
    assert set(result["cycloversion"]["fit"]) == set("abcdef")
    # resume extends the run
    assert main(["train", "--resume", str(out / "checkpoint.pt"), "--iterations", "80",
                 "--out", str(out), "--no-progress"]) == 0
    assert load_policy(out / "policy.pt").train_stats["iterations"] == 80


def test_cli_errors_are_one_clear_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--input", "pixels"])
    assert exc.value.code == 2 and "invalid choice: 'pixels'" in capsys.readouterr().err
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    assert main(["eval", str(tmp_path / "bad.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert "unreadable checkpoint" in err and "bad.pt" in err and len(err.splitlines()) == 1
    assert main(["eval", str(tmp_path / "missing.pt")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["train", "--textures", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "no readable images" in capsys.readouterr().err
    assert main(["train", "--actor", "bogus=1", "--out", str(tmp_path / "o")]) == 2
    assert "unknown parameter" in capsys.readouterr().err
    assert main(["train", "--actor", "estimator=newton", "--out", str(tmp_path / "o")]) == 2
    assert "unknown estimator 'newton'" in capsys.readouterr().err
    assert main(["train", "--actor", "lr_actor=fast", "--out", str(tmp_path / "o")]) == 2
    assert "should be a float" in capsys.readouterr().err
    assert main(["train", "--motor-noise", "nan", "--out", str(tmp_path / "o")]) == 2
    assert "finite" in capsys.readouterr().err


def test_learning_cyclovergence_alone_holds_cycloversion_at_zero(tmp_path):
    trainer = EmbeddedTrainer(small_config(iterations=60, learn="cyclovergence"))
    before = {n: a.average.clone() for n, a in trainer.actors.items()}
    commands = trainer.controller.commands(Joints(0, 0.0, 0.0, 0.0, 0, "pre"), Joints(0, 5.0, 5.0, 8.0, 0, "post"))
    assert len(commands) == 10 and all(c.cycloversion == 0 and c.pre_cycloversion == 0 for c in commands)
    assert np.std([c.cyclovergence for c in commands]) > 0
    trainer.train(progress=False)
    assert torch.equal(trainer.actors["cycloversion"].average, before["cycloversion"])
    assert not torch.equal(trainer.actors["cyclovergence"].average, before["cyclovergence"])
    save_policy(trainer, tmp_path / "p.pt")
    policy = load_policy(tmp_path / "p.pt")
    assert np.all(policy.cycloversion(np.array([10.0]), np.array([10.0]), np.array([5.0])) == 0)


def test_gassoms_of_another_size_and_a_bad_resume_are_clear_errors(tmp_path):
    from aec_events.build import build_encoder
    from aec_events.checkpoint import write_checkpoint
    from aec_events.config import ConfigError
    from aec_events.encoder import Encoder
    write_checkpoint(tmp_path / "encoder.pt", {"format": "aec-events-encoder/1", **Encoder(16, {}, 0).state_dict()})
    assert build_encoder(small_config(gassom_from=str(tmp_path / "encoder.pt"))).gassoms["fine"].params.n_subspaces == 16
    with pytest.raises(ConfigError, match="16 subspaces, the run 25"):
        build_encoder(small_config(n_subspaces=25, gassom_from=str(tmp_path / "encoder.pt")))
    first = EmbeddedTrainer(small_config(input="frames", iterations=20))
    first.train(out_dir=tmp_path, progress=False)
    with pytest.raises(ConfigError, match="iterations"):
        EmbeddedTrainer.resume(tmp_path / "checkpoint.pt", iterations=-5)


def test_the_runs_gassom_parameters_apply_to_gassoms_it_starts_from(tmp_path):
    """--gassom-from with --gassom KEY=VALUE: the loaded code learns by the run's parameters, so
    lr_start=0 lr_end=0 freezes it; without them it learns by its own."""
    from aec_events.checkpoint import write_checkpoint
    from aec_events.encoder import Encoder
    code = Encoder(16, {}, 0).state_dict()
    write_checkpoint(tmp_path / "encoder.pt", {"format": "aec-events-encoder/1", **code})
    for gassom, frozen in (({"lr_start": 0.0, "lr_end": 0.0}, True), ({}, False)):
        trainer = EmbeddedTrainer(small_config(input="frames", iterations=20, gassom=gassom,
                                               gassom_from=str(tmp_path / "encoder.pt")))
        trainer.train(progress=False)
        for scale, g in trainer.encoder.gassoms.items():
            assert g.params.lr_end == (0.0 if frozen else code["gassoms"][scale]["params"]["lr_end"])
            assert torch.equal(g.bases, code["gassoms"][scale]["bases"]) == frozen


def test_check_reproduces_says_whether_a_policy_file_is_this_checkouts_run(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    trainer = EmbeddedTrainer(small_config(input="frames", iterations=60, snapshots=6))
    trainer.train(progress=False)
    save_policy(trainer, tmp_path / "policy.pt")
    script = Path(__file__).resolve().parents[1] / "scripts" / "check_reproduces.py"
    run = subprocess.run([sys.executable, str(script), str(tmp_path / "policy.pt"), "30"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and "3 snapshot(s) up to iteration 30: identical" in run.stdout, run.stdout + run.stderr
    state = torch.load(tmp_path / "policy.pt", weights_only=False)
    state["snapshots"]["cyclovergence"][1] += 1e-6   # another run's second snapshot
    torch.save(state, tmp_path / "other.pt")
    run = subprocess.run([sys.executable, str(script), str(tmp_path / "other.pt"), "30"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and "DIFFERENT" in run.stdout


KILLED_LEARNER = """
import time
from aec_events.build import build_address_filter, build_eyes, build_source
from aec_events.config import TrainConfig

if __name__ == "__main__":
    config = TrainConfig(n_subspaces=16, threads=1, seed=0)
    _, eyes = build_eyes(config)
    source = build_source(config, eyes, build_address_filter(config), worker="process")
    source.next()
    print(source._runner.pid, flush=True)
    time.sleep(120)
"""


def test_a_sensor_process_does_not_outlive_its_killed_learner(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    from helpers import wait_for
    (tmp_path / "learner.py").write_text(KILLED_LEARNER)
    learner = subprocess.Popen([sys.executable, str(tmp_path / "learner.py")], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(learner.stdout.readline())
        learner.send_signal(signal.SIGKILL)            # it cannot tell its worker to stop
        learner.wait(timeout=10)

        def gone():
            try:
                return "State:\tZ" in open(f"/proc/{worker}/status").read()
            except FileNotFoundError:
                return True
        assert wait_for(gone, timeout=20), f"worker {worker} outlived its learner"
    finally:
        if learner.poll() is None:
            learner.kill()
        try:
            os.kill(worker, signal.SIGKILL)
        except (ProcessLookupError, UnboundLocalError):
            pass


def test_resume_keeps_the_runs_own_length_unless_told(tmp_path):
    from aec_events.cli import build_parser
    parser = build_parser()
    assert parser.parse_args(["train", "--resume", "x.pt"]).iterations is None
    assert parser.parse_args(["train", "--resume", "x.pt", "--iterations", "7"]).iterations == 7
    from aec_events.cli import config_from_args
    assert config_from_args(parser.parse_args(["train"])).iterations == TrainConfig().iterations


def test_a_learner_whose_sensor_process_died_says_so():
    import os
    import signal
    from aec_events.fixation_source import SensorWorkerError
    trainer = EmbeddedTrainer(small_config(input="events", iterations=100, sensor_worker="process"))
    source = trainer.source
    source.next()
    os.kill(source._runner.pid, signal.SIGKILL)       # as the kernel's OOM killer would
    with pytest.raises(SensorWorkerError, match=r"sensor process died \(exit code -9\)"):
        for _ in range(source.prefetch + 1):           # what it made ahead, then nothing
            source.next()
    source.close()


def test_threads_holds_numpys_blas_too():
    # OpenBLAS left at a thread per core spins on a busy machine (docs/speed.md)
    from threadpoolctl import threadpool_info, threadpool_limits
    from aec_events.build import use_threads
    with threadpool_limits(2, user_api="blas"):
        use_threads(1)
        blas = [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
        assert blas and set(blas) == {1} and torch.get_num_threads() == 1
