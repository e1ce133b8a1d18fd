"""The distributed runner: real node processes, real zenoh sessions on loopback."""

import dataclasses
import json
from pathlib import Path
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch

from aec_events.checkpoint import read_checkpoint
from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer
from aec_events.policy_file import policy_state
from aec_events.messages import Joints, Reward
from aec_events.transport import KEYS, open_session, publish

from helpers import free_endpoint, wait_for

CONFIG = TrainConfig(iterations=30, n_subspaces=16, threads=1, seed=3)


def node(name, config_path, endpoint, tmp_path, *extra):
    err = open(tmp_path / f"{name}.err", "w")
    command = [sys.executable, "-m", "aec_events.cli", name, "--config", str(config_path),
               "--connect", endpoint, "--out", str(tmp_path), "--stats", str(tmp_path / f"{name}.json"),
               "--wait-s", "60", *extra]
    return subprocess.Popen(command, stderr=err)


def log_of(tmp_path, name) -> str:
    return (tmp_path / f"{name}.err").read_text()


@pytest.mark.parametrize("encoder", ["dense", "event", "firmware"])
def test_lockstep_nodes_learn_what_embedded_learns_and_drop_bad_payloads(tmp_path, encoder):
    config = dataclasses.replace(CONFIG, encoder=encoder)
    config_path = tmp_path / "config.json"
    config_path.write_text(json.dumps(CONFIG.to_dict()))   # the nodes are told the encoder (--encoder)
    endpoint = free_endpoint()
    router = open_session(listen=[endpoint], mode="router")
    processes = {}
    try:
        # the encoder and controller start first and wait for the sensor
        for name in ("encoder", "controller"):
            processes[name] = node(name, config_path, endpoint, tmp_path, "--encoder", encoder)
        liveliness = router.liveliness()
        assert wait_for(lambda: len(list(liveliness.get("aec/alive/*"))) == 2, timeout=60)
        # bad input on every key: undecodable bytes, a message on the wrong key, NaN angles
        for key in KEYS.values():
            router.put(key, b"\x00\x01\x02", encoding="aec_msgs/msg/Gaze")
        publish(router, Reward(0, 0, -1.0), KEYS["joints"])
        publish(router, Joints(0, float("nan"), 0.0, 5.0, 0, "pre"), KEYS["joints"])
        assert wait_for(lambda: all("malformed" in log_of(tmp_path, n) for n in processes), timeout=20)
        processes["sensor"] = node("sensor", config_path, endpoint, tmp_path, "--encoder", encoder)
        for name, process in processes.items():
            assert process.wait(timeout=120) == 0, log_of(tmp_path, name)
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
        router.close()

    stats = {name: json.loads((tmp_path / f"{name}.json").read_text()) for name in processes}
    # five keys the encoder hears (the sensor's four, torsion), two the controller hears; both
    # hear the joints key the Reward was put on
    assert stats["encoder"]["dropped"] == {"malformed": 5, "wrong_type": 1}
    assert stats["controller"]["dropped"] == {"malformed": 2, "wrong_type": 1, "non_finite": 1}
    assert "aec/sensor/joints" in log_of(tmp_path, "controller")
    assert len(stats["controller"]["timeline"]) == config.iterations // config.iterations_per_fixation

    embedded = EmbeddedTrainer(config)
    embedded.train(progress=False)
    expected = policy_state(embedded)
    distributed = read_checkpoint(tmp_path / "policy.pt")
    for name, parameters in expected["policies"].items():
        assert torch.equal(distributed["policies"][name], parameters), name  # bit for bit
    assert distributed["train_stats"]["final_reward"] == pytest.approx(expected["train_stats"]["final_reward"])
    gassoms = read_checkpoint(tmp_path / "encoder.pt")["gassoms"]
    for scale, gassom in embedded.gassoms.items():
        assert torch.equal(gassoms[scale]["bases"], gassom.state_dict()["bases"])


def test_up_stops_everything_and_names_the_node_that_died(tmp_path):
    endpoint = free_endpoint()
    err = open(tmp_path / "up.err", "w")
    up = subprocess.Popen([sys.executable, "-m", "aec_events.cli", "up", "--iterations", "1000000",
                           "--subspaces", "16", "--threads", "1", "--out", str(tmp_path),
                           "--listen", endpoint], stderr=err)
    try:
        assert wait_for(lambda: "all nodes live" in (tmp_path / "up.err").read_text(), timeout=90)
        pids = dict(re.findall(r"(\w+) started, pid (\d+)", (tmp_path / "up.err").read_text()))
        os.kill(int(pids["encoder"]), signal.SIGKILL)
        assert up.wait(timeout=60) == 1
    finally:
        if up.poll() is None:
            up.kill()
    text = (tmp_path / "up.err").read_text()
    assert "node 'encoder' died" in text
    for name in ("sensor", "controller"):  # stopped and reaped by up
        assert not os.path.exists(f"/proc/{pids[name]}") or "zombie" in open(f"/proc/{pids[name]}/status").read()


def test_a_node_without_a_router_says_so(tmp_path):
    endpoint = free_endpoint()
    result = subprocess.run([sys.executable, "-m", "aec_events.cli", "controller", "--connect", endpoint,
                             "--wait-s", "1"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert f"no zenoh router at {endpoint}" in result.stderr


def test_real_time_clock_runs_and_counts_late_work(tmp_path):
    endpoint = free_endpoint()
    result = subprocess.run([sys.executable, "-m", "aec_events.cli", "up", "--iterations", "60",
                             "--subspaces", "16", "--threads", "1", "--clock", "realtime",
                             "--out", str(tmp_path), "--listen", endpoint],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr
    assert "real time:" in result.stderr
    stats = {name: json.loads((tmp_path / f"{name}_stats.json").read_text())
             for name in ("sensor", "encoder", "controller")}
    assert stats["sensor"]["clock"] == "realtime" and len(stats["sensor"]["timeline"]) == 6
    assert stats["sensor"]["late_messages"] >= 0
    # every fixation is scored or counted as skipped, learned or counted as unrewarded
    scored = sum("rewards_published_ns" in f for f in stats["encoder"]["timeline"].values())
    assert scored + stats["encoder"]["dropped"].get("skipped_late", 0) == 6
    learned = len(stats["controller"]["timeline"])
    assert learned == scored and learned + stats["controller"]["dropped"].get("unrewarded", 0) == 6
    assert np.isfinite(read_checkpoint(tmp_path / "policy.pt")["train_stats"]["final_reward"])


def test_a_run_recorded_by_up_replays_to_the_same_rewards(tmp_path):
    from aec_events.recording import RecordingReader

    def run(out, *extra):
        result = subprocess.run([sys.executable, "-m", "aec_events.cli", "up", "--iterations", "30",
                                 "--subspaces", "16", "--threads", "1", "--seed", "4", "--out", str(out),
                                 "--listen", free_endpoint(), *extra], capture_output=True, text=True, timeout=180)
        assert result.returncode == 0, result.stderr

    def rewards(path):
        return [m for _, m, _ in RecordingReader(path).messages(keys=[KEYS["reward"]])]
    run(tmp_path / "live", "--record", str(tmp_path / "live.mcap"))
    run(tmp_path / "replay", "--from-recording", str(tmp_path / "live.mcap"),
        "--record", str(tmp_path / "replay.mcap"))
    live = rewards(tmp_path / "live.mcap")
    assert len(live) == 30
    assert sorted(rewards(tmp_path / "replay.mcap"), key=lambda r: r.iteration) == sorted(live, key=lambda r: r.iteration)


def test_record_and_paced_replay_over_zenoh(tmp_path):
    from zenoh import CongestionControl
    from aec_events.recording import RecordingReader
    BLOCK = CongestionControl.BLOCK
    from aec_events.codec import PICTURE_TYPES
    from aec_events.transport import sample_message
    endpoint = free_endpoint()
    router = open_session(listen=[endpoint], mode="router")
    try:
        err = open(tmp_path / "record.err", "w")
        recorder = subprocess.Popen([sys.executable, "-m", "aec_events.cli", "record", str(tmp_path / "out.mcap"),
                                     "--connect", endpoint, "--idle-s", "2"], stdout=subprocess.PIPE, stderr=err, text=True)
        # the recorder's token comes after its subscriber
        assert wait_for(lambda: len(list(router.liveliness().get("aec/alive/record"))) == 1, timeout=60)
        sample = RecordingReader(Path(__file__).resolve().parents[1] / "recordings" / "emulator_o10.mcap")
        for record in list(sample.records())[:12]:
            router.put(record.key, record.payload, encoding=record.typename, congestion_control=BLOCK)
        router.put(KEYS["joints"], b"\x00", encoding="aec_msgs/msg/Gaze", congestion_control=BLOCK)
        out, _ = recorder.communicate(timeout=60)
        assert recorder.returncode == 0
        assert "12 messages" in out and "1 malformed not recorded" in out
        channels = RecordingReader(tmp_path / "out.mcap").channels()
        assert sum(n for typename, n in channels.values() if typename not in PICTURE_TYPES.values()) == 12
        assert channels[KEYS["left_image"]][1] > 0  # and the pictures the recorder drew of them

        got = []
        subscriber = router.declare_subscriber("aec/sensor/**", lambda s: got.append(sample_message(s)[0]))
        replay = subprocess.run([sys.executable, "-m", "aec_events.cli", "replay", str(tmp_path / "out.mcap"),
                                 "--connect", endpoint, "--speed", "20"], capture_output=True, text=True, timeout=60)
        assert replay.returncode == 0, replay.stderr
        assert wait_for(lambda: len(got) == 12, timeout=10) and all(m is not None for m in got)
        subscriber.undeclare()
    finally:
        router.close()
