"""``aec-events bench storm``: an event storm and a stalled consumer in a real-time run
(docs/reliability.md, "Event storms and slow consumers").

The run is ``up``'s, on the real-time clock: the router here, the three nodes as processes. The
sensor's event camera adds a storm (``emulator.storm``: flicker events over the whole array at
``rate_hz`` from both cameras together) over [start_s, start_s + seconds) of sensor time, and
one node is stopped (SIGSTOP) for ``stall_s`` from ``stall_at_s`` into the storm, then let go
(SIGCONT). A client session here follows the sensor's clock on its saccade markers, to time the
stall, and the nodes' resident memory is read from /proc every ``RSS_PERIOD_S``.

Two sources of the storm (``source``): ``emulator``, the sensor node making it as it goes (the
event camera's work, and the codec's encoding, in real time: on a small machine it falls behind
and says so, late); ``recording``, the same stream made beforehand into a recording and
published from it, the recorded bytes at their sensor times, by ``RecordedStreamNode`` standing
in for the sensor node in this process (no emulation, no encoding: the readout limit's rate is
within reach).

Reported: each node's peak RSS against the bound its buffers allow; what was dropped, by
reason, in events and packets; the latency per fixation (the sensor's last packet to the
controller's update) before, during and after the storm; and the number of fixations after the
storm until the latency is back within ``RECOVERY_FACTOR`` times the pre-storm median for
``RECOVERY_RUN`` fixations in a row.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from .codec import MessageDecoder, TYPES, packet_event_count
from .config import TrainConfig
from .events import EVENT_DTYPE
from .inbox import EVENT_PACKET_TYPE, MB, SMALL_MESSAGE_BYTES, SMALL_MESSAGES
from .messages import Joints
from .nodes import READY_FIXATIONS, SensorNode
from .transport import KEYS, NODES, WAIT_S, declare_publisher, loopback_endpoint, open_session, sample_message

RSS_PERIOD_S = 0.1
RECOVERY_FACTOR = 1.5        # latency back within this times the pre-storm median ...
RECOVERY_RUN = 5             # ... for this many fixations in a row
FIXATION_SENSOR_S = 0.27     # a fixation's mean sensor time at the defaults: sizes the run
# Evt3Decoder's peak memory per byte of payload, measured on storm packets of 5 and 15 MB:
# the largest packet's decoding is the encoder's largest transient
DECODE_PEAK_PER_PAYLOAD_BYTE = 21
STALL_NODES = ("encoder", "controller")
SOURCES = ("emulator", "recording")
WARMUP_FIXATIONS = 5         # the run's first: the nodes' start (first GASSOM steps, routes)


@dataclasses.dataclass(frozen=True)
class StormPlan:
    """What the bench does to a run: the storm (sensor time) and the stall (into the storm)."""
    rate_hz: float = 12e6
    start_s: float = 8.0
    seconds: float = 10.0
    after_s: float = 12.0
    stall_node: str = "encoder"
    stall_at_s: float = 2.0
    stall_s: float = 3.0

    def __post_init__(self):
        if self.stall_node not in STALL_NODES:
            raise ValueError(f"the stalled node is one of {', '.join(STALL_NODES)}, not {self.stall_node!r}")
        if min(self.rate_hz, self.start_s, self.seconds, self.after_s, self.stall_at_s, self.stall_s) < 0:
            raise ValueError("storm rate, times and the stall must be >= 0")

    @property
    def end_s(self) -> float:
        return self.start_s + self.seconds


def storm_config(config: TrainConfig, plan: StormPlan) -> TrainConfig:
    """The run's config with the storm in its sensor and iterations for the whole plan."""
    sensor = {**config.sensor, "storm_rate_hz": float(plan.rate_hz), "storm_start_us": int(plan.start_s * 1e6),
              "storm_duration_us": int(plan.seconds * 1e6)}
    fixations = math.ceil((plan.end_s + plan.after_s) / FIXATION_SENSOR_S)
    return dataclasses.replace(config, sensor=sensor, iterations=fixations * config.iterations_per_fixation)


# --- the analysis: pure functions of the nodes' stats -------------------------------------------
def fixation_phases(sensor_timeline: dict, start_us: int, end_us: int,
                    warmup: int = WARMUP_FIXATIONS) -> dict[int, str]:
    """Each fixation's phase by its sensor time: "before" the storm, "during" (overlapping it)
    or "after"; a fixation starts where the one before it ended. The first ``warmup`` are
    "warmup" (before the storm, but not its baseline)."""
    phases, begin = {}, 0
    for k in sorted(sensor_timeline, key=int):
        end = sensor_timeline[k]["sensor_end_us"]
        phases[int(k)] = "before" if end <= start_us else "after" if begin >= end_us else "during"
        if phases[int(k)] == "before" and int(k) < warmup:
            phases[int(k)] = "warmup"
        begin = end
    return phases


def latencies_ms(sensor_timeline: dict, controller_timeline: dict) -> dict[int, float]:
    """Per fixation learned: the sensor's last packet to the controller's update, ms."""
    return {int(k): (v["updated_ns"] - sensor_timeline[k]["last_packet_ns"]) / 1e6
            for k, v in controller_timeline.items() if "updated_ns" in v and k in sensor_timeline}


def recovery_fixations(phases: dict[int, str], latencies: dict[int, float], threshold_ms: float,
                       run: int = RECOVERY_RUN) -> int | None:
    """Fixations after the storm before the first of ``run`` learned ones in a row that were all
    learned within ``threshold_ms``; None if no such run came. A fixation skipped (not learned)
    neither counts in a run nor breaks it: a node slower than its stream skips some before the
    storm too."""
    after = sorted(k for k, phase in phases.items() if phase == "after")
    streak = []
    for i, k in enumerate(after):
        if k not in latencies:
            continue
        streak = streak + [i] if latencies[k] <= threshold_ms else []
        if len(streak) == run:
            return streak[0]
    return None


def phase_latencies(phases: dict[int, str], latencies: dict[int, float]) -> dict[str, dict]:
    out = {}
    for phase in ("before", "during", "after"):
        ks = [k for k, p in phases.items() if p == phase]
        values = np.array([latencies[k] for k in ks if k in latencies])
        out[phase] = {"fixations": len(ks), "learned": len(values),
                      **({"p50": float(np.median(values)), "p95": float(np.percentile(values, 95)),
                          "max": float(values.max())} if len(values) else {})}
    return out


def encoder_bound_mb(rss_before_mb: float, config: TrainConfig, largest_packet_bytes: int) -> dict:
    """What the encoder may hold beyond its memory before the storm, from the capacities."""
    filter_mb = 4 * (1 << 17) * config.sensor_config.post_slices * EVENT_DTYPE.itemsize / MB
    parts = {"inbox_events": config.inbox_mb, "inbox_small": SMALL_MESSAGES * SMALL_MESSAGE_BYTES / MB,
             "address_filter": filter_mb, "ready_fixations": (READY_FIXATIONS + 1) * filter_mb,
             "decoding": DECODE_PEAK_PER_PAYLOAD_BYTE * largest_packet_bytes / MB}
    return {"parts_mb": parts, "bound_mb": rss_before_mb + sum(parts.values())}


# --- the run ------------------------------------------------------------------------------------
def rss_mb(pid: int) -> float | None:
    """A process's resident memory now (/proc), None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class RecordedStreamNode(SensorNode):
    """The sensor node's stand-in for a recording of its stream: each record's CDR bytes
    published as recorded, at its sensor time on the wall clock, neither decoded (but for the
    joints, to find the fixations) nor encoded again; with the sensor node's timeline
    and its wait for the last rewards. One stream per topic, as the sensor's."""

    def __init__(self, recording: Path, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.recording = Path(recording)

    def run(self) -> None:
        from .recording import RecordingReader
        self.wait_for_peers()
        publishers, decoder = {}, MessageDecoder()
        fixation, events, last = -1, 0, None   # the fixation being published, its events, its last packet
        with RecordingReader(self.recording) as reader:
            for record in reader.wire_records():
                if record.typename == TYPES[Joints]:
                    joints = decoder.decode(record.typename, record.payload, record.key)
                    if joints.phase == "pre":
                        if fixation >= 0:
                            self._published(fixation, events, last)
                        if joints.fixation >= self.fixations:
                            break
                        fixation, events = joints.fixation, 0
                self.pacer.wait(record.log_time_ns)
                if record.key not in publishers:
                    publishers[record.key] = declare_publisher(self.session, record.key, self.ros)
                publishers[record.key].put(record.payload, encoding=record.typename)
                if record.typename == EVENT_PACKET_TYPE:
                    count = packet_event_count(record.payload)
                    events += count
                    self.published["event_packets"] += 1
                    self.published["events"] += count
                    last = (time.monotonic_ns(), record.log_time_ns // 1000)
                else:
                    self.published["messages"] += 1
            else:
                self._published(fixation, events, last)
        self._wait_rewards(self.fixations - 1)
        self.log(f"real time: {self.pacer.late} message(s) published late, at most "
                 f"{self.pacer.late_ns_max / 1e6:.1f} ms")

    def _published(self, k: int, events: int, last) -> None:
        self.stamp(k, "last_packet_ns", last[0])
        self.stamp(k, "sensor_end_us", last[1])
        self.stamp(k, "events", events)
        self._take_rewards(block=False)


def record_storm(config: TrainConfig, path: Path, log) -> Path:
    """The run's sensor stream, storm included, as a recording at ``path`` (kept if one of the
    same config is there already)."""
    from .record_replay import record_emulator
    from .recording import RecordingError, RecordingReader
    if path.is_file():
        try:
            with RecordingReader(path) as reader:
                if reader.info.get("config") == config.to_dict():
                    log(f"the storm's recording {path} is there already")
                    return path
        except RecordingError:
            pass
    log(f"recording the storm's stream to {path}")
    started = time.monotonic()
    summary = record_emulator(path, config, config.iterations // config.iterations_per_fixation, progress=False)
    log(f"recorded {summary['bytes'] / MB:.0f} MB of payload in {time.monotonic() - started:.0f} s")
    return path


class SensorClock:
    """The sensor's clock as its saccade markers show it, heard by a client session of the
    router: the latest sensor time (us) seen."""

    def __init__(self, endpoint: str):
        self.t_us = -1
        self._decoder = MessageDecoder()
        self.session = open_session(connect=[endpoint], mode="client", connect_timeout_s=30)
        self._sub = self.session.declare_subscriber(KEYS["saccade"], self._on_sample)

    def _on_sample(self, sample) -> None:
        marker, _ = sample_message(sample, self._decoder)
        if marker is not None:
            self.t_us = max(self.t_us, marker.t_us)

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


class UpRun:
    """``up`` in real time, in a thread: its nodes' pids as its log names them."""

    def __init__(self, config: TrainConfig, out_dir: Path, endpoint: str, log):
        from .launch import up
        self.pids: dict[str, int] = {}
        self.code = None

        def up_log(line: str) -> None:
            words = line.split()
            if len(words) == 4 and words[1:3] == ["started,", "pid"]:
                self.pids[words[0]] = int(words[3])
            log(line)

        def run():
            self.code = up(config, out_dir, clock="realtime", endpoint=endpoint, log=up_log)
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        while self._thread.is_alive() and len(self.pids) < len(NODES):
            time.sleep(0.05)

    def running(self) -> bool:
        return self._thread.is_alive()

    def finish(self) -> int:
        self._thread.join()
        return self.code


class RecordedRun:
    """The encoder and controller as ``up`` starts them, the sensor's stream published from a
    recording by ``RecordedStreamNode`` in a thread here (its memory is this process's)."""

    def __init__(self, config: TrainConfig, recording: Path, out_dir: Path, endpoint: str, log):
        from .launch import node_command
        from .nodes import connect_session
        out_dir.mkdir(parents=True, exist_ok=True)
        config_path = out_dir / "config.json"
        config_path.write_text(json.dumps(config.to_dict(), indent=2))
        self.router = open_session(listen=[endpoint], mode="router")
        self.processes = {name: subprocess.Popen(node_command(name, config_path, endpoint, "realtime", out_dir, WAIT_S))
                          for name in ("encoder", "controller")}
        self.pids = {"sensor": os.getpid(), **{name: p.pid for name, p in self.processes.items()}}
        session = connect_session("sensor", connect=[endpoint])
        self.node = RecordedStreamNode(recording, config, session, clock="realtime", log=lambda line: log(f"sensor: {line}"))
        self.error = None

        def run():
            try:
                self.node.run()
            except Exception as exc:  # raised again by finish()
                self.error = exc
            finally:
                self.node.write_stats(out_dir / "sensor_stats.json")
                self.node.close()
                session.close()
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def running(self) -> bool:
        failed = any(p.poll() not in (None, 0) for p in self.processes.values())
        return not failed and (self._thread.is_alive() or any(p.poll() is None for p in self.processes.values()))

    def finish(self) -> int:
        from .launch import stop
        if any(p.poll() not in (None, 0) for p in self.processes.values()):
            stop(self.processes)
        self._thread.join()
        for p in self.processes.values():
            p.wait()
        self.router.close()
        if self.error is not None:
            raise self.error
        return max(abs(p.returncode) for p in self.processes.values())


def run_storm(config: TrainConfig, plan: StormPlan, out_dir: Path, endpoint: str, log=None,
              recording: Path | None = None) -> dict:
    """Run in real time with the plan's storm (from ``recording`` where given, else the
    emulator's) and stall; the nodes' stats, the RSS samples (wall s, sensor s, MB per node)
    and when the stall was."""
    log = log or (lambda line: None)
    run = UpRun(config, out_dir, endpoint, log) if recording is None else RecordedRun(config, recording, out_dir,
                                                                                       endpoint, log)
    pids = run.pids
    clock = SensorClock(endpoint)
    samples, stall, stopped = [], {}, None
    t0 = time.monotonic()
    try:
        while run.running():
            now = time.monotonic() - t0
            sensor_s = clock.t_us / 1e6
            samples.append({"wall_s": now, "sensor_s": sensor_s, **{n: rss_mb(p) for n, p in pids.items()}})
            if stopped is None and not stall and plan.stall_s > 0 and sensor_s >= plan.start_s + plan.stall_at_s:
                os.kill(pids[plan.stall_node], signal.SIGSTOP)
                stopped, stall = now, {"node": plan.stall_node, "from_wall_s": now, "sensor_s": sensor_s}
                log(f"{plan.stall_node} stopped at sensor time {sensor_s:.2f} s")
            elif stopped is not None and now - stopped >= plan.stall_s:
                os.kill(pids[plan.stall_node], signal.SIGCONT)
                stall["to_wall_s"], stopped = now, None
                log(f"{plan.stall_node} let go after {plan.stall_s:g} s")
            time.sleep(RSS_PERIOD_S)
    finally:
        if stopped is not None:
            os.kill(pids[plan.stall_node], signal.SIGCONT)
        code = run.finish()
        clock.close()
    if code != 0:
        raise RuntimeError(f"bench storm: the run failed (exit {code}); its logs above")
    stats = {name: json.loads((out_dir / f"{name}_stats.json").read_text()) for name in NODES}
    return {"stats": stats, "rss": samples, "stall": stall}


def summarize(config: TrainConfig, plan: StormPlan, run: dict, warmup: int = WARMUP_FIXATIONS) -> dict:
    """The bench's figures from a run (``run_storm``)."""
    stats, samples = run["stats"], run["rss"]
    sensor_tl, controller_tl = stats["sensor"]["timeline"], stats["controller"]["timeline"]
    start_us, end_us = int(plan.start_s * 1e6), int(plan.end_s * 1e6)
    phases = fixation_phases(sensor_tl, start_us, end_us, warmup)
    latencies = latencies_ms(sensor_tl, controller_tl)
    by_phase = phase_latencies(phases, latencies)
    threshold = RECOVERY_FACTOR * by_phase["before"].get("p50", math.nan)
    recovery = recovery_fixations(phases, latencies, threshold)

    # delivered: the storm fixations' events over the wall time the sensor took to publish them
    storm = sorted(k for k, p in phases.items() if p == "during")
    delivered = {}
    if storm and storm[0] > 0:
        first, last = str(storm[0] - 1), str(storm[-1])
        wall_s = (sensor_tl[last]["last_packet_ns"] - sensor_tl[first]["last_packet_ns"]) / 1e9
        sensor_s = (sensor_tl[last]["sensor_end_us"] - sensor_tl[first]["sensor_end_us"]) / 1e6
        events = sum(sensor_tl[str(k)]["events"] for k in storm)
        delivered = {"events": events, "wall_s": wall_s, "sensor_s": sensor_s,
                     "events_per_wall_s": events / wall_s, "events_per_sensor_s": events / sensor_s}

    rss = {}
    for name in NODES:
        before = [s[name] for s in samples if s.get(name) is not None and 0 <= s["sensor_s"] < plan.start_s]
        during = [s[name] for s in samples if s.get(name) is not None and s["sensor_s"] >= plan.start_s]
        rss[name] = {"before_mb": max(before, default=math.nan), "peak_sampled_mb": max(during, default=math.nan),
                     "peak_mb": stats[name]["peak_rss_mb"]}
    if run["source"] == "recording":  # the stand-in's process made the recording too: its samples
        rss["sensor"]["peak_mb"] = rss["sensor"]["peak_sampled_mb"]
    encoder = stats["encoder"]
    rss["encoder"].update(encoder_bound_mb(rss["encoder"]["before_mb"], config,
                                           encoder["inbox"]["largest_packet_bytes"]))
    rss["controller"]["bound_mb"] = rss["controller"]["before_mb"] + SMALL_MESSAGES * SMALL_MESSAGE_BYTES / MB
    return {"plan": dataclasses.asdict(plan), "source": run["source"], "inbox_mb": config.inbox_mb, "n_subspaces": config.n_subspaces,
            "threads": config.threads, "seed": config.seed, "fixations": len(phases),
            "delivered": delivered, "rss": rss, "stall": run["stall"],
            "dropped": {name: stats[name]["dropped"] for name in NODES},
            "inbox": {name: stats[name]["inbox"] for name in NODES},
            "published": {name: stats[name]["published"] for name in NODES},
            "address_filter": encoder.get("address_filter", {}),
            "sensor_late": {"messages": stats["sensor"]["late_messages"], "max_ms": stats["sensor"]["late_ms_max"]},
            "latency_ms": by_phase, "recovery_threshold_ms": threshold, "recovery_fixations": recovery,
            "latency_by_fixation": {str(k): [phases[k], latencies.get(k)] for k in sorted(phases)},
            "rss_samples": samples}


def storm_table(result: dict) -> str:
    """The figures as markdown (docs/reliability.md keeps one)."""
    plan, d = result["plan"], result["delivered"]
    stall = result["stall"]
    rows = [f"event storm ({result['source']}): {plan['rate_hz'] / 1e6:g} M events/s (both cameras) for "
            f"{plan['seconds']:g} s of sensor "
            f"time from {plan['start_s']:g} s; {plan['stall_node']} stopped {plan['stall_s']:g} s from "
            f"{plan['stall_at_s']:g} s into the storm; real time, N = {result['n_subspaces']}, "
            f"{result['threads']} thread(s), inbox {result['inbox_mb']:g} MB, seed {result['seed']}, "
            f"{result['fixations']} fixations", ""]
    if d:
        rows.append(f"delivered: {d['events'] / 1e6:.1f} M events of {d['sensor_s']:.1f} s of sensor time in "
                    f"{d['wall_s']:.1f} s of wall time: {d['events_per_wall_s'] / 1e6:.2f} M events/s "
                    f"({d['events_per_sensor_s'] / 1e6:.2f} M per sensor second); sensor late: "
                    f"{result['sensor_late']['messages']} messages, at most {result['sensor_late']['max_ms'] / 1e3:.1f} s"
                    + (f"; stall at sensor time {stall['sensor_s']:.1f} s" if stall else ""))
        rows.append("")
    rows += ["| node | RSS before the storm (MB) | peak in the run (MB) | bound (MB) |", "|---|---|---|---|"]
    for name, r in result["rss"].items():
        bound = f"{r['bound_mb']:.0f}" if "bound_mb" in r else "-"
        label = "sensor's stand-in (the bench's process, the router's too)" if (
            name == "sensor" and result["source"] == "recording") else name
        rows.append(f"| {label} | {r['before_mb']:.0f} | {r['peak_mb']:.0f} | {bound} |")
    parts = result["rss"]["encoder"].get("parts_mb")
    if parts:
        rows.append("")
        rows.append("encoder bound = RSS before + " + " + ".join(f"{k} {v:.0f}" for k, v in parts.items()) + " MB")
    rows += ["", "| dropped | where | packets or messages | events |", "|---|---|---|---|"]
    for name, inbox in result["inbox"].items():
        for reason, c in inbox["dropped"].items():
            if c["event_packets"] or c["messages"]:
                rows.append(f"| {reason} | {name} inbox | {c['event_packets'] + c['messages']:,} "
                            f"({c['bytes'] / MB:.0f} MB) | {c['events']:,} |")
    for name, dropped in result["dropped"].items():
        for reason, count in sorted(dropped.items()):
            if reason not in ("inbox_full", "oversized"):
                rows.append(f"| {reason} | {name} | {count:,} | |")
    for reason, count in sorted(result["address_filter"].items()):
        if count:
            rows.append(f"| {reason} | encoder address filter | | {count:,} |")
    rows += ["", "| latency per fixation (ms) | fixations | learned | p50 | p95 | max |", "|---|---|---|---|---|---|"]
    for phase, p in result["latency_ms"].items():
        figures = " | ".join(f"{p[q]:.0f}" if q in p else "-" for q in ("p50", "p95", "max"))
        rows.append(f"| {phase} the storm | {p['fixations']} | {p['learned']} | {figures} |")
    recovery = result["recovery_fixations"]
    rows += ["", f"back within {RECOVERY_FACTOR:g}x the pre-storm median ({result['recovery_threshold_ms']:.0f} ms) "
             f"for {RECOVERY_RUN} fixations in a row: "
             + (f"{recovery} fixations after the storm" if recovery is not None else "not within the run")]
    return "\n".join(rows)


def bench_storm(rate_mev: float = 12.0, seconds: float = 10.0, start_s: float = 8.0, after_s: float = 12.0,
                stall_node: str = "encoder", stall_at_s: float = 2.0, stall_s: float = 3.0,
                n_subspaces: int = 900, threads: int = 1, seed: int = 0, inbox_mb: float = TrainConfig.inbox_mb,
                sensor: dict | None = None, source: str = "emulator", recording=None, endpoint: str | None = None,
                out_dir=None, log=None, warmup: int = WARMUP_FIXATIONS) -> dict:
    """The storm bench (module docstring); ``out_dir`` keeps the run's files (default: a
    temporary folder); ``recording``: where the ``recording`` source keeps its stream (default:
    in the run's folder); ``warmup``: the first fixations, left out of the pre-storm figures."""
    if source not in SOURCES:
        raise ValueError(f"the storm's source is one of {', '.join(SOURCES)}, not {source!r}")
    log = log or (lambda line: None)
    plan = StormPlan(rate_mev * 1e6, start_s, seconds, after_s, stall_node, stall_at_s, stall_s)
    config = storm_config(TrainConfig(n_subspaces=n_subspaces, threads=threads, seed=seed, snapshots=0,
                                      inbox_mb=inbox_mb, sensor=sensor or {}), plan)
    endpoint = endpoint or loopback_endpoint()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(out_dir) if out_dir is not None else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        stream = None
        if source == "recording":
            stream = record_storm(config, Path(recording) if recording else out / "storm.mcap", log)
        run = run_storm(config, plan, out, endpoint, log, stream)
        result = summarize(config, plan, {**run, "source": source}, warmup)
    result["table"] = storm_table(result)
    return result
