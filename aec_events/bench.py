"""Benchmarks (``aec-events bench``): speed is measured here, never asserted in tests.

``bench_train`` times the embedded loop after a warm-up, per stage, beside the matrix-product
floor of this CPU: the two dense products per scale and fixation that a GASSOM at N subspaces
cannot avoid (projections X W and, while the neighbourhood is wide, the update X^T Y).
``bench_emulator`` times the event camera on the whole 346 x 260 array, during fixational
motion and during a saccade: sensor time emulated per wall second, events per second, and
milliseconds per frame for rendering and for the DVS pixel model. ``bench_latency`` times a
fixation from its last event packet to the policy update, embedded and over zenoh.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time

import numpy as np
import torch

from .config import TrainConfig
from .embedded import STAGES, EmbeddedTrainer
from .input_vectors import INPUT_DIM, PATCHES_PER_SCALE, SCALES


def matmul_floor(n_subspaces: int, samples: int, repeats: int = 20) -> dict:
    """Median seconds of one fixation's unavoidable dense products at N subspaces."""
    m = samples * PATCHES_PER_SCALE
    x = torch.randn(m, INPUT_DIM)
    w = torch.randn(INPUT_DIM, 2 * n_subspaces)
    y = torch.randn(m, 2 * n_subspaces)
    times_encode, times_update = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        x @ w
        t1 = time.perf_counter()
        x.T @ y
        t2 = time.perf_counter()
        times_encode.append(t1 - t0)
        times_update.append(t2 - t1)
    enc, upd = float(np.median(times_encode)), float(np.median(times_update))
    per_fixation = len(SCALES) * (enc + upd)
    return {"encode_product_ms": enc * 1e3, "update_product_ms": upd * 1e3,
            "floor_iterations_per_second": samples / per_fixation,
            "floor_encode_only_iterations_per_second": samples / (len(SCALES) * enc)}


def bench_train(iterations: int = 2000, n_subspaces: int = 900, threads: int = 2, seed: int = 0,
                warmup: int = 200, start_iteration: int = 0, input: str = "events",
                sensor: dict | None = None, sensor_worker: str = TrainConfig.sensor_worker) -> dict:
    config = TrainConfig(input=input, iterations=warmup + iterations, n_subspaces=n_subspaces,
                         threads=threads, seed=seed, snapshots=0, sensor=sensor or {},
                         sensor_worker=sensor_worker)
    trainer = EmbeddedTrainer(config)
    if start_iteration:  # time the late-training regime: narrow neighbourhood, small steps
        for g in trainer.gassoms.values():
            g.t = start_iteration
    while trainer.iteration < warmup:
        trainer.run_fixation()
    for stage in STAGES:  # in place: the fixation source's thread adds to the same dict
        trainer.stage_seconds[stage] = 0.0
    done_before = trainer.iteration
    per_fixation = []
    while trainer.iteration < config.iterations:
        t0 = time.perf_counter()
        trainer.run_fixation()
        per_fixation.append(time.perf_counter() - t0)
    trainer.source.close()
    n = trainer.iteration - done_before
    k = config.iterations_per_fixation
    floor = matmul_floor(n_subspaces, k)
    stage_ms = {s: trainer.stage_seconds[s] / n * 1e3 for s in STAGES}
    median_it = k / float(np.median(per_fixation))
    result = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
                   f"{threads} thread(s)",
        "input": input, "sensor": sensor or {}, "sensor_worker": sensor_worker,
        "n_subspaces": n_subspaces, "iterations": n,
        "iterations_per_second_mean": n / float(np.sum(per_fixation)),
        "iterations_per_second_median": median_it,
        "fixation_ms_p50": float(np.median(per_fixation)) * 1e3,
        "fixation_ms_p95": float(np.percentile(per_fixation, 95)) * 1e3,
        "stage_ms_per_iteration": stage_ms,
        "matmul_floor": floor,
        "ratio_to_floor": floor["floor_iterations_per_second"] / median_it,
    }
    rows = [f"embedded loop, {input}" + (f" {sensor}" if sensor else "") + f", N = {n_subspaces}, {threads} thread(s), "
            f"{n} iterations after {warmup} warm-up" + (f", GASSOM clock at {start_iteration}" if start_iteration else ""),
            f"  iterations/s: median {median_it:.0f}, mean {result['iterations_per_second_mean']:.0f}"
            f"  (fixation p50 {result['fixation_ms_p50']:.1f} ms, p95 {result['fixation_ms_p95']:.1f} ms)",
            "  per iteration: " + ", ".join(f"{s} {v:.3f} ms" for s, v in stage_ms.items()),
            f"  matrix-product floor: {floor['floor_iterations_per_second']:.0f} it/s "
            f"(X W {floor['encode_product_ms']:.2f} ms + X^T Y {floor['update_product_ms']:.2f} ms "
            f"per scale and fixation); loop is {result['ratio_to_floor']:.2f}x the floor"]
    result["table"] = "\n".join(rows)
    return result


def bench_emulator(fixations: int = 24, per_scene: int = 2, seed: int = 0, sensor: dict | None = None) -> dict:
    """The event camera on the full sensor (both eyes), over saccades and fixations of the
    training schedule: rendering and the DVS pixel model timed apart, per phase.

    The event rate differs 15x between textures (grass and gravel against the smooth
    photographs), so the bench times the first ``per_scene`` fixations of each scene and skips
    the others: 24 fixations span 12 scenes. After a skip the pixels restart settled on the
    saccade's first image (untimed). ``sensor``: SensorConfig overrides (the region of interest
    is always off here)."""
    from emulator import Gaze, Head, Schedule, load_textures
    from emulator.eye_movements import fixational_offsets_deg, saccade_path
    from emulator.sensor import EventSensor

    head = Head()
    schedule = Schedule(load_textures(), head, np.random.default_rng(seed))  # the run's defaults
    config = dataclasses.replace(TrainConfig(sensor=sensor or {}).sensor_config, roi=False)
    sensor = EventSensor(head, config, seed=seed)
    dvs = sensor.dvs_pair()
    counts = {phase: dict.fromkeys(dvs[0][0].counts, 0) for phase in ("fixation", "saccade")}
    boxes = [box for _, box in dvs]
    circle = np.c_[fixational_offsets_deg(config.fixational_radius_px, config.subframes),
                   np.zeros(config.subframes + 1)]
    slice_times = np.round(np.linspace(0, config.slice_us, config.subframes + 1)).astype(np.int64)
    totals = {phase: dict.fromkeys(("sensor_us", "render_s", "dvs_s", "events", "frames"), 0.0)
              for phase in ("fixation", "saccade")}
    speeds = {"fixation": [], "saccade": []}      # sensor-s per wall-s of each timed fixation
    per_frame = {"fixation": [], "saccade": []}   # (events, DVS s) per eye frame of each
    t_us, timed, skipped = 0, 0, True
    while timed < fixations:
        fixation = schedule.next_fixation()
        if (schedule.saccade_index - 1) % schedule.saccades_per_scene >= per_scene:
            skipped = True
            continue
        saccade, saccade_times = saccade_path(Gaze(*(fixation.pre_actual.as_array() + circle[-1])),
                                              Gaze(*(fixation.post_actual.as_array() + circle[0])),
                                              config.max_step_px, sensor.extent_px())
        if skipped:
            for (d, _), frame in zip(dvs, sensor.log_frames(fixation.scene, saccade[:1], boxes)):
                d.reset_log(frame[0], t_us)
            skipped = False
        paths = (("saccade", saccade, saccade_times),
                 ("fixation", fixation.post_actual.as_array() + circle, slice_times))
        for phase, gazes, times in paths:
            t0 = time.perf_counter()
            stacks = sensor.log_frames(fixation.scene, gazes[1:], boxes)
            before = [dict(d.counts) for d, _ in dvs]
            t1 = time.perf_counter()
            events = sum(len(d.emit_log_many(frames, t_us + times[1:])) for (d, _), frames in zip(dvs, stacks))
            t2 = time.perf_counter()
            for (d, _), b in zip(dvs, before):
                for key in counts[phase]:
                    counts[phase][key] += d.counts[key] - b[key]
            t_us += int(times[-1])
            total = totals[phase]
            total["sensor_us"] += times[-1]
            total["render_s"] += t1 - t0
            total["dvs_s"] += t2 - t1
            total["events"] += events
            total["frames"] += 2 * (len(gazes) - 1)
            speeds[phase].append(times[-1] * 1e-6 / (t2 - t0))
            per_frame[phase].append((events / (2 * (len(gazes) - 1)), (t2 - t1) / (2 * (len(gazes) - 1))))
        timed += 1
    result = {"sensor": "346 x 260, both eyes, emulator.DVS defaults", "fixations": fixations,
              "scenes": -(-fixations // per_scene), "slice_us": config.slice_us,
              "subframes": config.subframes}
    rows = [f"event camera, full 346 x 260 sensor, both eyes, {fixations} saccades and fixations "
            f"of the training schedule over {result['scenes']} scenes (slice {config.slice_us / 1e3:g} ms, "
            f"{config.subframes} sub-frames)"]
    for phase, t in totals.items():
        wall = t["render_s"] + t["dvs_s"]
        low, median, high = np.percentile(speeds[phase], [0, 50, 100])
        # the DVS's cost per frame as a fixed part (the pixels) and a part per event
        events_pf, seconds_pf = np.array(per_frame[phase]).T
        per_event_s, fixed_s = np.polyfit(events_pf, seconds_pf, 1)
        result[phase] = r = {
            "sensor_seconds_per_wall_second": t["sensor_us"] * 1e-6 / wall,
            "sensor_seconds_per_wall_second_min_median_max": [float(low), float(median), float(high)],
            "events_per_second": t["events"] / wall,
            "events_per_sensor_second": t["events"] / (t["sensor_us"] * 1e-6),
            "render_ms_per_frame": t["render_s"] / t["frames"] * 1e3,
            "dvs_ms_per_frame": t["dvs_s"] / t["frames"] * 1e3,
            "events_per_frame": t["events"] / t["frames"],
            "dvs_counts": counts[phase],
            "dvs_ms_per_frame_fixed": fixed_s * 1e3, "dvs_us_per_event": per_event_s * 1e6,
            "refractory_lost_fraction": counts[phase]["refractory_lost"] / max(
                counts[phase]["refractory_lost"] + counts[phase]["on"] + counts[phase]["off"], 1)}
        rows.append(f"  {phase:<8}: {r['sensor_seconds_per_wall_second']:.2f} sensor-s per wall-s "
                    f"(per fixation min {low:.2f}, median {median:.2f}, max {high:.2f}), "
                    f"{r['events_per_second'] / 1e6:.2f} M events/s of wall time, "
                    f"{r['events_per_sensor_second'] / 1e6:.2f} M of sensor time; per eye frame: "
                    f"render {r['render_ms_per_frame']:.3f} ms, DVS {r['dvs_ms_per_frame']:.3f} ms, "
                    f"{r['events_per_frame']:.0f} events; {100 * r['refractory_lost_fraction']:.1f}% of "
                    f"the crossings lost to the refractory period; DVS per frame ~ "
                    f"{r['dvs_ms_per_frame_fixed']:.3f} ms + {r['dvs_us_per_event']:.3f} us per event (fit over fixations)")
    result["table"] = "\n".join(rows)
    return result


LATENCY_STAGES = ("filter", "encode", "gassom", "policy")


def _percentiles(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)),
            "p99": float(np.percentile(v, 99)), "mean": float(v.mean())}


def bench_latency(iterations: int = 1000, warmup: int = 200, n_subspaces: int = 900, threads: int = 2,
                  seed: int = 0, endpoint: str | None = None, out_dir=None) -> dict:
    """Latency per fixation (docs/speed.md): from the sensor's last event packet of a fixation to
    the controller having applied its update, embedded and distributed (lock-step, the three
    node processes of ``up``), with the stage breakdown. Neither composition prefetches the
    next fixation here, so the sensor's emulation never competes with the measured work; the
    latency does not include the emulation, which happens before the last packet."""
    import tempfile
    from pathlib import Path

    from .launch import up

    config = TrainConfig(iterations=warmup + iterations, n_subspaces=n_subspaces, threads=threads,
                         seed=seed, snapshots=0, prefetch_fixations=0)
    n = config.iterations_per_fixation
    skip = warmup // n

    # embedded: the stage times of each fixation, in one process
    trainer = EmbeddedTrainer(config)
    embedded = {s: [] for s in (*LATENCY_STAGES, "sample")}
    trainer.stage_seconds["filter_post"] = 0.0
    while trainer.iteration < config.iterations:
        before = dict(trainer.stage_seconds)
        trainer.run_fixation()
        diff = {s: trainer.stage_seconds[s] - before[s] for s in trainer.stage_seconds}
        diff["filter"] = diff["filter_post"]  # the messages after the offset: the latency's
        diff["encode"] += diff["windows"]      # as the encoder node times it
        for s in (*LATENCY_STAGES, "sample"):
            embedded[s].append(diff[s])
    trainer.source.close()
    embedded = {s: np.array(v[skip:]) * 1e3 for s, v in embedded.items()}
    embedded_ms = sum(embedded.values())

    # distributed: three processes, timelines stamped on the host's monotonic clock
    if endpoint is None:
        import socket
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(out_dir) if out_dir is not None else Path(tmp)
        code = up(config, out, endpoint=endpoint, log=lambda line: None)
        if code != 0:
            raise RuntimeError(f"bench latency: the distributed run failed (exit {code})")
        timelines = {name: json.loads((out / f"{name}_stats.json").read_text())["timeline"]
                     for name in ("sensor", "encoder", "controller")}
    sensor, encoder, controller = (timelines[k] for k in ("sensor", "encoder", "controller"))
    fixations = [k for k in sorted(controller, key=int) if int(k) >= skip]
    ms = lambda ns: ns / 1e6  # noqa: E731
    distributed = {
        "latency": np.array([ms(controller[k]["updated_ns"] - sensor[k]["last_packet_ns"]) for k in fixations]),
        "filter": np.array([encoder[k]["filter_s"] * 1e3 for k in fixations]),
        "encode": np.array([encoder[k]["encode_s"] * 1e3 for k in fixations]),
        "gassom": np.array([encoder[k]["gassom_s"] * 1e3 for k in fixations]),
        "policy": np.array([controller[k]["policy_s"] * 1e3 for k in fixations]),
        "to_encoder": np.array([ms(encoder[k]["post_received_ns"] - sensor[k]["last_packet_ns"]) for k in fixations]),
        "to_controller": np.array([ms(controller[k]["rewards_received_ns"] - encoder[k]["rewards_published_ns"])
                                   for k in fixations]),
    }
    compute = sum(distributed[s] for s in LATENCY_STAGES)
    distributed["transport"] = distributed["latency"] - compute

    floor = matmul_floor(n_subspaces, n)
    floor_ms = 1e3 / floor["floor_iterations_per_second"]  # per iteration
    emb = _percentiles(embedded_ms)
    dist = _percentiles(distributed["latency"])
    result = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
                   f"{threads} thread(s)",
        "n_subspaces": n_subspaces, "iterations": len(fixations) * n, "warmup_iterations": warmup,
        "iterations_per_fixation": n,
        "embedded_fixation_ms": emb, "distributed_fixation_ms": dist,
        "embedded_stage_ms": {s: _percentiles(v) for s, v in embedded.items()},
        "distributed_stage_ms": {s: _percentiles(v) for s, v in distributed.items() if s != "latency"},
        "transport_added_per_iteration_ms": {p: (dist[p] - emb[p]) / n for p in ("p50", "p95", "p99")},
        "matmul_floor": floor,
        "embedded_compute_to_floor": emb["p50"] / n / floor_ms,
    }
    rows = [f"latency per fixation ({n} iterations), lock-step, N = {n_subspaces}, {threads} thread(s), "
            f"{len(fixations)} fixations after {warmup} warm-up iterations; ms p50 / p95 / p99",
            f"  {'':<22}{'fixation':>26}{'per iteration':>26}"]
    for name, p in (("embedded", emb), ("distributed (zenoh)", dist)):
        rows.append(f"  {name:<22}{p['p50']:>8.1f} {p['p95']:>8.1f} {p['p99']:>8.1f}"
                    f"{p['p50'] / n:>10.2f} {p['p95'] / n:>7.2f} {p['p99'] / n:>7.2f}")
    added = result["transport_added_per_iteration_ms"]
    rows.append(f"  transport adds per iteration: p50 {added['p50']:.2f} ms, p95 {added['p95']:.2f} ms, "
                f"p99 {added['p99']:.2f} ms (goal <= 1 / - / 5)")
    rows.append("  stages, p50 ms per fixation: embedded " +
                ", ".join(f"{s} {result['embedded_stage_ms'][s]['p50']:.1f}" for s in embedded) +
                "; distributed " + ", ".join(f"{s} {v['p50']:.1f}" for s, v in result["distributed_stage_ms"].items()))
    rows.append(f"  matrix-product floor {floor_ms:.2f} ms per iteration; embedded compute "
                f"{emb['p50'] / n:.2f} ms = {result['embedded_compute_to_floor']:.2f}x the floor (goal <= 3x)")
    result["table"] = "\n".join(rows)
    return result


def bench_recording(fixations: int = 20, seed: int = 0, roi: bool = False) -> dict:
    """Record and replay throughput: the sensor's messages of ``fixations`` saccades encoded
    (CDR, EVT 3.0) and written to MCAP, then read and decoded back; events/s and MB/s."""
    import os
    import tempfile

    from .messages import EventPacket
    from .recording import RecordingReader, RecordingWriter
    from .build import build_eyes

    config = TrainConfig(seed=seed, sensor={"roi": roi})
    _, eyes = build_eyes(config)
    messages = [m for _ in range(fixations) for m in eyes.deliver().messages]
    events = sum(len(m.events) for m in messages if isinstance(m, EventPacket))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")
        t0 = time.perf_counter()
        with RecordingWriter(path) as writer:
            for message in messages:
                writer.write(message)
        t1 = time.perf_counter()
        with RecordingReader(path) as reader:
            back = sum(len(m.events) for _, m, _ in reader.messages() if isinstance(m, EventPacket))
        t2 = time.perf_counter()
        file_mb = os.path.getsize(path) / 1e6
    if back != events:
        raise RuntimeError(f"bench recording: read {back} events of {events}")
    payload_mb = writer.bytes_written / 1e6
    result = {"fixations": fixations, "sensor": "full 346 x 260" if not roi else "training region",
              "events": events, "payload_mb": payload_mb, "file_mb": file_mb,
              "record_events_per_second": events / (t1 - t0), "record_mb_per_second": payload_mb / (t1 - t0),
              "replay_events_per_second": events / (t2 - t1), "replay_mb_per_second": payload_mb / (t2 - t1)}
    result["table"] = "\n".join([
        f"MCAP recording of {fixations} saccades ({result['sensor']}, both eyes): {events / 1e6:.2f} M events, "
        f"{payload_mb:.1f} MB CDR payload, {file_mb:.1f} MB file (zstd)",
        f"  record (encode + write): {result['record_events_per_second'] / 1e6:.2f} M events/s, "
        f"{result['record_mb_per_second']:.0f} MB/s of payload",
        f"  replay (read + decode): {result['replay_events_per_second'] / 1e6:.2f} M events/s, "
        f"{result['replay_mb_per_second']:.0f} MB/s of payload"])
    return result
