"""Crash and restart, nothing lost: real node processes killed with SIGKILL under `up --restart
on-failure`, a `train` process interrupted and killed, checkpoint files cut mid-write."""

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from aec_events.checkpoint import read_checkpoint
from aec_events.command_guard import REASONS
from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer
from aec_events.inbox import Inbox, PendingPacket
from aec_events.launch import up
from aec_events.messages import Joints, Reward, SaccadeMarker, TorsionCommand
from aec_events.record_replay import FixationLog
from aec_events.recording import RecordingReader
from aec_events.policy_file import policy_state
from aec_events.restart import epoch_attachment
from aec_events.transport import KEYS, NODES, open_session, publish, sample_message

from helpers import free_endpoint, node_pids, wait_for

ROOT = Path(__file__).resolve().parents[1]
# 28 fixations, a checkpoint every 4 of them
CONFIG = TrainConfig(iterations=280, n_subspaces=16, threads=1, seed=7, checkpoint_every=40)
FIXATIONS = 28
# each node is killed once the rewards of this fixation are out: two or three fixations past
# its last checkpoint, so the others have work to undo
KILLS = (("sensor", 6), ("encoder", 14), ("controller", 22))
STALE_COMMANDS_AT = 24  # then a controller of epoch 0 commands the last fixation: never applied


def up_killing(out, kills, then=None, secure=None, **options) -> tuple[int, list]:
    """`up --restart on-failure` of CONFIG (in a thread), each node of ``kills`` killed with
    SIGKILL once the rewards of its fixation are out, then ``then(session, rewarded)``; up's
    exit code and log lines."""
    endpoint, lines, result = free_endpoint(), [], {}
    supervisor = threading.Thread(target=lambda: result.update(code=up(
        CONFIG, out, endpoint=endpoint, log=lines.append, restart="on-failure", secure=secure, **options)))
    supervisor.start()
    rewarded = set()   # the fixations whose rewards have been out, any epoch
    if secure is None:
        session = open_session(connect=[endpoint], mode="client", connect_timeout_s=60)
    else:  # the recorder's role may listen to everything and put nothing
        session = open_session(connect=[endpoint], mode="client", connect_timeout_s=60, secure=secure,
                               role="recorder")
    listener = session.declare_subscriber(KEYS["reward"], lambda sample: rewarded.add(
        sample_message(sample)[0].iteration // CONFIG.iterations_per_fixation))
    try:
        for names, fixation in kills:  # "a+b": both at once
            assert wait_for(lambda: fixation in rewarded, timeout=180), (names, lines)
            pids = node_pids(lines)
            for name in names.split("+"):
                os.kill(pids[name], signal.SIGKILL)
            for name in names.split("+"):
                assert wait_for(lambda: f"{name} restarted" in "\n".join(lines), timeout=30), lines
        if then is not None:
            then(session, rewarded)
        supervisor.join(timeout=300)
    finally:
        listener.undeclare()
        session.close()
        if supervisor.is_alive():  # a hang: nothing of this test may outlive it
            for pid in node_pids(lines).values():
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            supervisor.join(timeout=30)
    return result.get("code"), lines


@pytest.fixture(scope="module")
def uninterrupted_up():
    """CONFIG's run, never interrupted: the same as an uninterrupted `up` in lock-step."""
    trainer = EmbeddedTrainer(CONFIG)
    trainer.train(progress=False)
    return trainer


def assert_as_uninterrupted(out, kills, uninterrupted) -> dict:
    """Every node did every fixation once and the run ended as ``uninterrupted``; the stats."""
    stats = {name: json.loads((out / f"{name}_stats.json").read_text()) for name in NODES}
    every_fixation_once = {str(k): 1 for k in range(FIXATIONS)}
    for name in NODES:  # fixation ids continuous, each fixation done once
        assert stats[name]["completed"] == every_fixation_once, (name, stats[name]["restarts"])
        assert sorted(stats[name]["timeline"], key=int) == list(every_fixation_once), name
        assert stats[name]["epoch"] == len(kills)
        events = stats[name]["restarts"]
        resumed = sum(killed == name for killed, _ in kills)
        assert len(events) == len(kills) and sum("resumed" in e for e in events) == resumed, events
    assert sum(sum(s["undone"].values()) for s in stats.values()) > 0  # the others went back
    expected, policy = policy_state(uninterrupted), read_checkpoint(out / "policy.pt")
    for name, parameters in expected["policies"].items():
        assert torch.equal(policy["policies"][name], parameters), name
    assert torch.equal(policy["visited_states"], expected["visited_states"])
    assert policy["train_stats"]["final_reward"] == expected["train_stats"]["final_reward"]
    gassoms = read_checkpoint(out / "encoder.pt")["gassoms"]
    for scale, gassom in uninterrupted.gassoms.items():
        assert torch.equal(gassoms[scale]["bases"], gassom.state_dict()["bases"]), scale
    return stats


def test_up_restarts_each_killed_node_and_ends_as_the_uninterrupted_run(tmp_path, uninterrupted_up):
    def stale_commands(session, rewarded):
        assert wait_for(lambda: STALE_COMMANDS_AT in rewarded, timeout=180)
        n, last = CONFIG.iterations_per_fixation, FIXATIONS - 1
        stale = [TorsionCommand(0, last * n + i, 25.0, -25.0, 25.0, -25.0, last) for i in range(n)]
        for command in stale:
            publish(session, command, KEYS["torsion"], attachment=epoch_attachment(0))
        publish(session, stale[0], KEYS["torsion"])  # and one without an epoch
    code, lines = up_killing(tmp_path, KILLS, stale_commands, record=tmp_path / "run.mcap")
    assert code == 0, lines
    stats = assert_as_uninterrupted(tmp_path, KILLS, uninterrupted_up)
    # the recording holds the run as it was learned: each fixation once, the rewards of the
    # uninterrupted run, none of the stale commands
    reader = RecordingReader(tmp_path / "run.mcap")
    messages = [message for _, message, _ in reader.messages()]
    reader.close()
    plans = [m.fixation for m in messages if isinstance(m, SaccadeMarker) and m.kind == "plan"]
    assert plans == list(range(FIXATIONS))
    rewards = [m for m in messages if isinstance(m, Reward)]
    assert [r.iteration for r in rewards] == list(range(CONFIG.iterations))
    n = CONFIG.iterations_per_fixation
    assert [float(np.mean([r.reward for r in rewards[k * n:(k + 1) * n]])) for k in range(FIXATIONS)] == \
        uninterrupted_up.history.fixation_rewards
    commands = [m for m in messages if isinstance(m, TorsionCommand)]
    assert [c.iteration for c in commands] == list(range(CONFIG.iterations))
    assert all(abs(c.cycloversion) < 25.0 for c in commands)  # not the stale ones
    assert stats["encoder"]["dropped"].get("stale_epoch", 0) >= CONFIG.iterations_per_fixation
    assert stats["encoder"]["dropped"].get("no_epoch", 0) >= 1
    expected = policy_state(uninterrupted_up)

    # a node that dies once the others have finished resumes at the end: its outputs, no peers
    from aec_events.cli import main
    endpoint = free_endpoint()
    router = open_session(listen=[endpoint], mode="router")
    try:
        (tmp_path / "policy.pt").unlink()
        node = ["controller", "--config", str(tmp_path / "config.json"), "--connect", endpoint, "--wait-s", "20"]
        assert main([*node, "--out", str(tmp_path), "--resume", "--epoch", "9"]) == 0
        assert torch.equal(read_checkpoint(tmp_path / "policy.pt")["policies"]["cyclovergence"],
                           expected["policies"]["cyclovergence"])
    finally:
        router.close()


def test_two_nodes_killed_at_once_restart_and_the_run_ends_as_the_uninterrupted_one(tmp_path, uninterrupted_up):
    code, lines = up_killing(tmp_path, (("encoder+controller", 14),))
    assert code == 0, lines
    stats = {name: json.loads((tmp_path / f"{name}_stats.json").read_text()) for name in NODES}
    for name in NODES:
        assert stats[name]["completed"] == {str(k): 1 for k in range(FIXATIONS)}, name
        assert stats[name]["epoch"] == 2   # each killed node restarted in an epoch of its own
    expected, policy = policy_state(uninterrupted_up), read_checkpoint(tmp_path / "policy.pt")
    for name, parameters in expected["policies"].items():
        assert torch.equal(policy["policies"][name], parameters), name
    gassoms = read_checkpoint(tmp_path / "encoder.pt")["gassoms"]
    for scale, gassom in uninterrupted_up.gassoms.items():
        assert torch.equal(gassoms[scale]["bases"], gassom.state_dict()["bases"]), scale


def test_a_recording_of_restarts_keeps_each_fixation_once_and_drops_the_stale():
    written = []
    log = FixationLog(lambda *item: written.append(item))

    def fixation(k, epoch, parts=("pre", "plan", "events", "reward"), tag=""):
        made = {"pre": Joints(k, 0.0, 0.0, 5.0, k, "pre"), "plan": SaccadeMarker("plan", k, k),
                "events": f"events {k}{tag}", "reward": Reward(k, k, -1.0)}
        for part in parts:
            log.put(epoch, (part, "", b"", k, made[part]))

    fixation(0, 0)
    fixation(1, 0)
    fixation(2, 0, ("pre", "plan", "events"))  # killed here; the others go back to fixation 1
    log.put(0, ("late", "", b"", 2, Reward(2, 2, -1.0)))  # before the new epoch: held, then undone
    fixation(1, 1, tag=" again")
    log.put(0, ("stale", "", b"", 1, Reward(1, 1, -1.0)))
    log.put(None, ("bare", "", b"", 1, Reward(1, 1, -1.0)))
    fixation(2, 1, tag=" again")
    fixation(3, 1)
    log.flush()
    assert [(item[0], item[-1] if isinstance(item[-1], str) else item[3]) for item in written] == [
        ("pre", 0), ("plan", 0), ("events", "events 0"), ("reward", 0),
        ("pre", 1), ("plan", 1), ("events", "events 1"), ("reward", 1),
        ("pre", 2), ("plan", 2), ("events", "events 2 again"), ("reward", 2),
        ("pre", 3), ("plan", 3), ("events", "events 3"), ("reward", 3)]
    assert log.dropped == {"undone": 4, "stale_epoch": 1, "no_epoch": 1, "resent": 4}


def test_restarts_under_secure_with_images_end_as_the_uninterrupted_run(tmp_path, uninterrupted_up):
    """--secure: the access rules let each role hold its epoch tokens, and the encoder's command
    guard takes the fixations sent again (after the controller's restart: a new controller's
    numbers; after its own: its checkpoint's) and refuses none; --images: the picture stages
    go back with their nodes."""
    from aec_events.security import SecureConfig
    subprocess.run([sys.executable, str(ROOT / "scripts" / "make_dev_ca.py"), str(tmp_path / "pki")], check=True,
                   capture_output=True, cwd=ROOT)
    kills = (("controller", 6), ("encoder", 14))
    code, lines = up_killing(tmp_path / "run", kills, secure=SecureConfig.read(tmp_path / "pki" / "secure.json"),
                             images=True)
    assert code == 0, lines
    stats = assert_as_uninterrupted(tmp_path / "run", kills, uninterrupted_up)
    assert not set(stats["encoder"]["dropped"]) & set(REASONS), stats["encoder"]["dropped"]


# the sensor in a thread: a killed run leaves no worker process behind (that one's own test is
# in test_training.py)
# 300 iterations: long enough that the signal, sent as the first checkpoint (20) appears, lands before the end
# even when a loaded machine delays this process by seconds
TRAIN = ["--iterations", "300", "--subspaces", "16", "--threads", "1", "--seed", "2", "--checkpoint-every", "20",
         "--sensor-worker", "thread"]


@pytest.fixture(scope="module")
def uninterrupted_train(tmp_path_factory):
    """The run of TRAIN, never interrupted (in this process: the same as `train`'s)."""
    from aec_events.cli import build_parser, config_from_args
    trainer = EmbeddedTrainer(config_from_args(build_parser().parse_args(["train", *TRAIN])))
    trainer.train(progress=False)
    return trainer


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_train_stopped_then_resumed_ends_as_the_uninterrupted_run(tmp_path, sig, uninterrupted_train):
    with open(tmp_path / "train.err", "w") as err:
        # SIGINT as a terminal's Ctrl-C sends it, whatever this process inherited: a shell's background job
        # (`pytest ... &`) starts with SIGINT ignored, and a child started so ignores it too
        train = subprocess.Popen([sys.executable, "-m", "aec_events.cli", "train", *TRAIN, "--out", str(tmp_path),
                                  "--no-progress"], stderr=err,
                                 preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert wait_for(lambda: (tmp_path / "checkpoint.pt").exists(), timeout=120)
        train.send_signal(sig)
        train.wait(timeout=60)
    finally:
        if train.poll() is None:
            train.kill()
    err = (tmp_path / "train.err").read_text()
    assert train.returncode != 0, "the run ended before the signal reached it"
    assert train.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    if sig == signal.SIGINT:
        assert "interrupted" in err
    resumed = EmbeddedTrainer.resume(tmp_path / "checkpoint.pt")
    assert 0 < resumed.iteration < resumed.config.iterations  # stopped mid-run
    resumed.train(progress=False)
    for name, actor in uninterrupted_train.actors.items():
        for key, value in actor.state_dict()["net"].items():
            assert torch.equal(resumed.actors[name].state_dict()["net"][key], value), (name, key)
        assert torch.equal(resumed.actors[name].average, actor.average), name
    for scale, gassom in uninterrupted_train.gassoms.items():
        assert torch.equal(resumed.gassoms[scale].state_dict()["bases"], gassom.state_dict()["bases"]), scale
    assert resumed.fixation_rewards == uninterrupted_train.fixation_rewards


WRITER = """
import sys
import torch
from aec_events.checkpoint import write_checkpoint
for i in range(10**6):
    write_checkpoint(sys.argv[1], {"format": "test", "i": i, "data": torch.full((2**23,), float(i))})
"""
WHOLE_BYTES = 4 * 2**23  # the tensor alone


def test_a_checkpoint_killed_mid_write_leaves_the_previous_one_whole(tmp_path):
    path = tmp_path / "checkpoint.pt"
    tmp = tmp_path / "checkpoint.pt.tmp"

    def cut_short():
        try:
            return path.exists() and 0 < tmp.stat().st_size < WHOLE_BYTES
        except FileNotFoundError:
            return False
    for _ in range(2):
        writer = subprocess.Popen([sys.executable, "-c", WRITER, str(path)])
        try:
            assert wait_for(cut_short, timeout=120)
            writer.send_signal(signal.SIGKILL)     # in the middle of a write
            writer.wait(timeout=30)
        finally:
            if writer.poll() is None:
                writer.kill()
        state = read_checkpoint(path)
        assert torch.equal(state["data"], torch.full((2**23,), float(state["i"])))


def test_restarts_need_the_lockstep_clock_and_a_place_for_checkpoints(tmp_path, capsys):
    from aec_events.cli import main
    assert main(["up", "--restart", "on-failure", "--clock", "realtime", "--out", str(tmp_path),
                 "--listen", free_endpoint(), "--iterations", "10", "--subspaces", "16"]) == 2
    assert "restarts need the lockstep clock" in capsys.readouterr().err
    assert main(["controller", "--restartable", "--wait-s", "1"]) == 2
    assert "keeps its checkpoints under --out" in capsys.readouterr().err
    # rmw_zenoh owns the attachment the epoch would travel in
    assert main(["up", "--restart", "on-failure", "--ros-domain", "0", "--out", str(tmp_path),
                 "--listen", free_endpoint(), "--iterations", "10", "--subspaces", "16"]) == 2
    assert "restarts do not go with --ros-domain" in capsys.readouterr().err
    assert main(["controller", "--restartable", "--ros-domain", "0", "--out", str(tmp_path), "--wait-s", "1"]) == 2
    assert "restarts do not go with --ros-domain" in capsys.readouterr().err


def test_the_inbox_keeps_the_epoch_of_each_sample_with_its_item():
    # the node decodes a packet with its epoch's decoder and drops an item of another epoch
    # when it takes it: both need the epoch the sample came with, untagged ones None
    inbox = Inbox(1 << 20)
    assert inbox.put_packet(1, "aec/sensor/left/events", b"\0" * 64, 3) is None
    assert inbox.put_message(2, Reward(0, 0, 0.0), 60, 2) is None
    assert inbox.put_message(3, Reward(0, 1, 0.0), 60) is None
    (t1, packet, e1), (t2, _, e2), (t3, _, e3) = (inbox.get_nowait() for _ in range(3))
    assert isinstance(packet, PendingPacket) and (t1, e1) == (1, 3)
    assert (t2, e2, t3, e3) == (2, 2, 3, None)
