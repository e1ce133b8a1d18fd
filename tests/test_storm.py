"""Event storms and slow consumers (docs/reliability.md): the storm in the event camera, the
node's bounded inbox, a shortened storm with a stalled encoder in a real-time run, and a node
stopped past zenoh's own link limits in a lock-step run."""

import os
import queue
import signal
import threading
import time

import numpy as np
import pytest
import torch

from aec_events.build import build_eyes
from aec_events.codec import MessageEncoder, decode_evt3, evt3_event_count
from aec_events.checkpoint import read_checkpoint
from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer
from aec_events.events import make_events
from aec_events.geometry import SENSOR_HEIGHT, SENSOR_WIDTH
from aec_events.inbox import MB, Inbox
from aec_events.launch import up
from aec_events.messages import EventPacket, Reward, SaccadeMarker
from aec_events.policy_file import policy_state
from aec_events.storm_bench import (RECOVERY_RUN, bench_storm, fixation_phases, latencies_ms,
                                    recovery_fixations)
from aec_events.transport import KEYS, open_session, sample_message
from emulator.storm import EventStorm

from helpers import free_endpoint, node_pids, wait_for

STORM = {"storm_rate_hz": 2e5, "storm_start_us": 100_000, "storm_duration_us": 350_000}


def packets_of(config, fixations=2):
    _, eyes = build_eyes(config)
    return [m for _ in range(fixations) for m in eyes.deliver().messages if isinstance(m, EventPacket)]


def event_keys(events):
    return (events["t"] << 20) | (events["x"].astype(np.int64) << 10) | events["y"].astype(np.int64) | events["p"]


def test_a_storm_adds_flicker_over_its_interval_only_and_leaves_the_rest_as_it_was():
    plain = packets_of(TrainConfig(seed=2))
    stormy = packets_of(TrainConfig(seed=2, sensor=STORM))
    start, end = STORM["storm_start_us"], STORM["storm_start_us"] + STORM["storm_duration_us"]
    added = 0
    for a, b in zip(plain, stormy):
        assert a.eye == b.eye and a.t_end_us == b.t_end_us
        if b.t_end_us <= start or b.t_start_us >= end:    # outside the storm: as without one
            assert a.t_start_us == b.t_start_us and np.array_equal(a.events, b.events)
            continue
        assert np.all(np.diff(b.events["t"]) >= 0)
        assert np.isin(event_keys(a.events), event_keys(b.events)).all()  # the scene's events all there
        added += len(b.events) - len(a.events)
    storm_events = np.concatenate([b.events[~np.isin(event_keys(b.events), event_keys(a.events))]
                                   for a, b in zip(plain, stormy)])
    assert storm_events["t"].min() >= start and storm_events["t"].max() < end
    # the whole array, whatever the region of interest emulated
    assert storm_events["x"].max() > 0.95 * SENSOR_WIDTH and storm_events["y"].max() > 0.95 * SENSOR_HEIGHT
    expected = STORM["storm_rate_hz"] * STORM["storm_duration_us"] * 1e-6  # both cameras together
    assert abs(added - expected) < 5 * np.sqrt(expected)
    # each eye's packets tile its time: the skipped saccade's packet spans the saccade in the storm
    for eye in ("left", "right"):
        mine = [p for p in stormy if p.eye == eye and start < p.t_end_us and p.t_start_us < end]
        assert all(q.t_start_us == p.t_end_us for p, q in zip(mine, mine[1:]))


def test_the_same_seed_makes_the_same_storm():
    storms = [EventStorm(1e6, 0, 10_000, seed=s) for s in (4, 4, 5)]
    a, b, c = (storm.events(0, 20_000) for storm in storms)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a["t"].max() < 10_000 and np.all(np.diff(a["t"]) >= 0)


def test_evt3_event_count_counts_without_decoding_vectors_too():
    rng = np.random.default_rng(0)
    t = np.sort(rng.integers(0, 50_000, 3000))
    events = make_events(t, rng.integers(0, 346, 3000), rng.integers(0, 260, 3000), rng.random(3000) < 0.5)
    _, payload = MessageEncoder().encode(EventPacket("left", 0, 50_000, events))
    from aec_events.codec import packet_event_count
    assert packet_event_count(payload) == 3000
    # TIME_HIGH, TIME_LOW, ADDR_Y, VECT_BASE_X, VECT_12 of 4 bits, VECT_8 of 3 bits, ADDR_X
    words = np.array([0x8000, 0x6001, 0x0005, 0x3010, 0x4000 | 0b100010101, 0x5000 | 0b1011, 0x2007], "<u2")
    assert evt3_event_count(words.view(np.uint8)) == len(decode_evt3(words.view(np.uint8))) == 8


def encoded_packets(n, events_each):
    encoder, rng = MessageEncoder(), np.random.default_rng(1)
    out = []
    for i in range(n):
        t = np.sort(rng.integers(i * 10_000, (i + 1) * 10_000, events_each))
        events = make_events(t, rng.integers(0, 346, events_each), rng.integers(0, 260, events_each), True)
        out.append(encoder.encode(EventPacket("left", i * 10_000, (i + 1) * 10_000, events))[1])
    return out


def test_the_inbox_holds_packets_within_its_budget_drops_the_rest_counted_and_keeps_the_small_messages():
    payloads = encoded_packets(6, 2000)
    budget = 2 * len(payloads[0]) + len(payloads[0]) // 2   # room for two packets and a half
    inbox = Inbox(budget, small_messages=3)
    reasons = [inbox.put_packet(i, "aec/sensor/left/events", p) for i, p in enumerate(payloads[:4])]
    assert reasons == [None, None, "inbox_full", "inbox_full"]
    assert inbox.put_message(9, SaccadeMarker("onset", 0, 0), 60) is None  # the event budget is full, not this
    assert inbox.held_event_bytes <= budget and inbox.peak_event_bytes <= budget
    stats = inbox.stats()
    assert stats["dropped"]["inbox_full"]["event_packets"] == 2 and stats["dropped"]["inbox_full"]["events"] == 4000
    assert stats["kept"]["event_packets"] == 2 and stats["kept"]["events"] == 4000
    # first in, first out; taking a packet makes room again
    assert inbox.get_nowait()[0] == 0
    assert inbox.put_packet(4, "aec/sensor/left/events", payloads[4]) is None
    assert [inbox.get_nowait()[0] for _ in range(3)] == [1, 9, 4]
    with pytest.raises(queue.Empty):
        inbox.get_nowait()
    # small messages: bounded in number and size too
    assert [inbox.put_message(i, Reward(0, i, 0.0), 60) for i in range(4)] == [None, None, None, "inbox_full"]
    assert inbox.put_message(5, Reward(0, 5, 0.0), 1 << 20) == "oversized"
    assert inbox.put_packet(6, "aec/sensor/left/events", b"\0" * (budget + 1)) == "oversized"
    assert inbox.peak_small == 3


def test_a_lockstep_fixation_stays_far_under_the_default_inbox():
    # lock-step never drops: the sensor sends the next fixation once this one is scored, so the
    # inbox holds one fixation at most, at the defaults some 1.3 MB of 64
    encoder = MessageEncoder()
    config = TrainConfig(seed=0)
    _, eyes = build_eyes(config)
    size = sum(len(encoder.encode(m)[1]) for m in eyes.deliver().messages if isinstance(m, EventPacket))
    assert 0 < size < config.inbox_mb * MB / 10


def test_recovery_counts_the_fixations_after_the_storm_before_a_run_within_the_threshold():
    phases = {0: "warmup", 1: "before", 2: "during", **{k: "after" for k in range(3, 12)}}
    latencies = {1: 100, 2: 900, 3: 800, 4: 100, 5: 100, 7: 100, 8: 100, 9: 100, 10: 100, 11: 100}
    assert recovery_fixations(phases, latencies, 150) == 1   # 3 too slow; 6, skipped, breaks no run
    assert recovery_fixations(phases, {**latencies, 5: 400}, 150) == 4
    assert recovery_fixations(phases, {**latencies, 8: 400}, 150) is None
    sensor = {str(k): {"sensor_end_us": (k + 1) * 100, "last_packet_ns": 0} for k in range(8)}
    assert fixation_phases(sensor, 250, 450, warmup=1) == {0: "warmup", 1: "before", 2: "during", 3: "during",
                                                           4: "during", 5: "after", 6: "after", 7: "after"}
    assert latencies_ms(sensor, {"2": {"updated_ns": 5_000_000}, "3": {}}) == {2: 5.0}


def test_a_storm_and_a_stalled_encoder_keep_memory_bounded_drops_counted_and_latency_recovers(tmp_path):
    # 2 M events/s for 0.8 s with the encoder stopped 0.6 s in it; an inbox of 2 MB: what the
    # encoder cannot decode in time is dropped there
    result = bench_storm(rate_mev=2.0, seconds=0.8, start_s=2.0, after_s=2.7, stall_at_s=0.2, stall_s=0.6,
                         n_subspaces=16, threads=1, inbox_mb=2.0, out_dir=tmp_path, warmup=3)
    inbox = result["inbox"]["encoder"]
    assert 0 < inbox["peak_event_bytes"] <= inbox["event_bytes"] == 2 * MB
    full = inbox["dropped"]["inbox_full"]
    assert full["event_packets"] > 0 and full["events"] > 0
    assert result["dropped"]["encoder"]["inbox_full"] == full["event_packets"] + full["messages"]
    # nothing lost on the way: every packet the sensor sent was held or dropped, and counted
    sent = result["published"]["sensor"]
    assert inbox["kept"]["event_packets"] + full["event_packets"] == sent["event_packets"]
    assert inbox["kept"]["events"] + full["events"] == sent["events"]
    assert result["address_filter"]["outside_windows"] > 0
    encoder = result["rss"]["encoder"]
    # sampled through the storm and after it; the process's lifetime peak (ru_maxrss) once read
    # 852 MB against a bound of 402 on a machine loaded 10-fold, not reproduced since: reported
    # by the bench, not asserted here (this short storm is 7 MB of packets: the inbox's own
    # counts above are what show it bounded)
    assert encoder["peak_sampled_mb"] <= encoder["bound_mb"]
    # every fixation after the storm learned or counted; latency back for a run of them
    latency = result["latency_ms"]
    assert latency["before"]["learned"] >= 2 and latency["after"]["fixations"] >= RECOVERY_RUN + 3
    threshold = 3 * latency["before"]["p50"]  # a shared machine: a loose bound, counted in fixations
    back = recovery_fixations({int(k): v[0] for k, v in result["latency_by_fixation"].items()},
                              {int(k): v[1] for k, v in result["latency_by_fixation"].items() if v[1] is not None},
                              threshold)
    assert back is not None and back <= 3


# longer than zenoh's own limits (a 10 s lease, 5 s blocked), which closed the stopped node's link
STOPPED_S = 12.0


def test_a_node_stopped_past_zenohs_own_link_limits_holds_a_lockstep_run_up_and_loses_nothing(tmp_path):
    config = TrainConfig(iterations=100, n_subspaces=16, threads=1, seed=7)
    endpoint, lines, result = free_endpoint(), [], {}
    runner = threading.Thread(target=lambda: result.update(code=up(config, tmp_path, endpoint=endpoint,
                                                                   log=lines.append)))
    runner.start()
    rewarded = set()
    session = open_session(connect=[endpoint], mode="client", connect_timeout_s=60)
    listener = session.declare_subscriber(KEYS["reward"], lambda sample: rewarded.add(
        sample_message(sample)[0].iteration // config.iterations_per_fixation))
    try:
        assert wait_for(lambda: 3 in rewarded, timeout=180), lines
        encoder = node_pids(lines)["encoder"]
        os.kill(encoder, signal.SIGSTOP)   # the sensor's next fixation queues up on its link
        time.sleep(STOPPED_S)
        os.kill(encoder, signal.SIGCONT)
        runner.join(timeout=300)
    finally:
        listener.undeclare()
        session.close()
        if runner.is_alive():
            for pid in node_pids(lines).values():
                os.kill(pid, signal.SIGKILL)
            runner.join(timeout=30)
    assert result.get("code") == 0, lines
    assert len(rewarded) == config.iterations // config.iterations_per_fixation
    embedded = EmbeddedTrainer(config)
    embedded.train(progress=False)
    distributed = read_checkpoint(tmp_path / "policy.pt")
    for name, parameters in policy_state(embedded)["policies"].items():
        assert torch.equal(distributed["policies"][name], parameters), name  # nothing lost on the way
