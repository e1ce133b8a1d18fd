"""Benchmarks (``aec-events bench``): speed is measured here, never asserted in tests.

``bench_train`` times the embedded loop after a warm-up, per stage, beside the matrix-product
floor of this CPU: the two dense products per scale and fixation that a GASSOM at N subspaces
cannot avoid (projections X W and, while the neighbourhood is wide, the update X^T Y).
``bench_emulator`` times the event camera on the whole 346 x 260 array, during fixational
motion and during a saccade: sensor time emulated per wall second, events per second, and
milliseconds per frame for rendering and for the DVS pixel model. ``bench_latency`` times a
fixation from its last event packet to the policy update, embedded and over zenoh.
``bench_encoders`` times the dense, event and firmware encoders on the same fixations and counts
their work, then fits their latency against the events per fixation (docs/speed.md).
``bench_fuzz`` feeds every decoder hostile input (``aec_events.fuzz``, docs/reliability.md) and
counts what each rejects, accepts and crashes on.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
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
    from .transport import loopback_endpoint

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
    endpoint = endpoint or loopback_endpoint()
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


# --- the three encoders side by side ---------------------------------------------------------
BENCH_ENCODERS = ("dense", "event", "firmware")
# DVS contrast thresholds of the work-against-events sweep, as factors of the run's: a higher
# threshold sees fewer events in the same scenes (quiet), a lower one more (busy)
# (not 0.5: a scene that busy fills the address filter's buffers, so its events stop at their
# capacity; a level whose fixations overflow is flagged)
THRESHOLD_FACTORS = (4.0, 2.0, 1.0, 0.7)
DVS_DEFAULT_THRESHOLD = 0.25          # emulator.DVS's pos_threshold and neg_threshold
# counters of the firmware model that count events (saturations, clipped values), not operations
NOT_OPERATIONS = ("saturated", "aged_out", "clipped")


def update_macs(gassom, winners) -> int:
    """Multiply-accumulates of one ``Gassom.learn`` on ``winners``, in the regime it takes at
    the GASSOM's clock: while the neighbourhood is wide the dense products (the mass, x^T (h c)
    over all N subspaces), late the sparse ones over the (sample, subspace) pairs of non-zero
    weight; then the moments, the step and the Gram-Schmidt of the subspaces moved. Elementwise
    weights (h / ||c||) and the neighbourhood table are not counted."""
    p = gassom.params
    dim, n, side = p.dim, p.n_subspaces, gassom.side
    m = len(winners)
    _, nb_sigma = gassom.schedule()
    profile = torch.exp(-gassom._map_d2_1d[0] / (2 * nb_sigma ** 2))  # as learn builds its table
    reach = int((profile >= p.weight_floor).sum())
    if reach ** 2 > n // 50:   # learn's dense regime
        return m * n * (1 + 2 * dim) + 11 * dim * n
    w = np.asarray(winners)
    rows, cols = w // side, w % side
    low = lambda a: np.maximum(a - reach + 1, 0)                   # noqa: E731
    high = lambda a: np.minimum(a + reach - 1, side - 1) + 1       # noqa: E731
    pairs = int(((high(rows) - low(rows)) * (high(cols) - low(cols))).sum())
    cover = np.zeros((side + 1, side + 1), np.int64)   # the subspaces moved: a difference map
    np.add.at(cover, (low(rows), low(cols)), 1)
    np.add.at(cover, (low(rows), high(cols)), -1)
    np.add.at(cover, (high(rows), low(cols)), -1)
    np.add.at(cover, (high(rows), high(cols)), 1)
    moved = int((cover.cumsum(0).cumsum(1)[:side, :side] > 0).sum())
    return 2 * pairs * dim + 3 * pairs + 8 * dim * moved


class GassomWork:
    """Counts the multiply-accumulates of a pair of GASSOMs (one per scale) by wrapping their
    ``projections`` (rows x 400 x 2N), ``transition`` (the forward filter's two side x side
    kernel products per row: 2 side^3) and ``learn`` (``update_macs``); ``vectors``: the rows
    projected. Wraps the instances only: the encoders' code runs as in training."""

    KINDS = ("projection", "filter", "update")

    def __init__(self, gassoms: dict):
        self.macs = dict.fromkeys(self.KINDS, 0)
        self.vectors = 0
        for g in gassoms.values():
            self._wrap(g)

    def _wrap(self, g) -> None:
        projections, transition, learn = g.projections, g.transition, g.learn
        dim, n, side = g.params.dim, g.params.n_subspaces, g.side

        def counted_projections(x, inputs=None):
            d = dim if inputs is None else len(inputs)
            rows = x.numel() // d
            self.vectors += rows * d / dim     # a part of a vector counts as that part of one
            self.macs["projection"] += rows * d * 2 * n
            return projections(x, inputs)

        def counted_transition(posterior, stay=None):
            self.macs["filter"] += posterior.shape[0] * 2 * side ** 3
            return transition(posterior, stay)

        def counted_learn(x, proj, winners, energies=None):
            self.macs["update"] += update_macs(g, winners)
            return learn(x, proj, winners, energies)

        g.projections, g.transition, g.learn = counted_projections, counted_transition, counted_learn

    def snapshot(self) -> dict:
        return {"vectors": self.vectors, **self.macs}


def firmware_operations(encoder) -> dict:
    """The firmware model's operation counters, summed over its parts (stream, firing, fixation)."""
    total = {}
    for part in encoder.ops.values():
        for kind, value in part.items():
            if kind not in NOT_OPERATIONS:
                total[kind] = total.get(kind, 0) + int(value)
    return total


def bench_encoder_set(config: TrainConfig) -> dict:
    """{name: (scoring, GassomWork)}: the dense, event and firmware encoders of ``config``, built
    as a run builds them (the same encoder seed, so the same initial GASSOMs), each with the
    run's scoring (the dense one codes count windows, the others stream the buffers)."""
    from .build import build_encoder, build_event_scoring
    out = {}
    for name in BENCH_ENCODERS:
        c = dataclasses.replace(config, encoder=name)
        encoder = build_encoder(c)
        out[name] = (build_event_scoring(c, encoder), GassomWork(encoder.gassoms))
    return out


def stage_seconds(scoring) -> dict:
    """Seconds so far of a scoring's two parts: ``encode`` (the count windows and input vectors,
    or streaming the events through the blocks) and ``gassom`` (energies, filter, learning)."""
    s = scoring.encoder.seconds
    return {"encode": s["encode"] + scoring.seconds["windows"], "gassom": s["gassom"]}


def _difference(after: dict, before: dict) -> dict:
    return {k: v - before.get(k, 0) for k, v in after.items()}


def deliveries(config: TrainConfig, fixations: int, controller=None):
    """(delivery, commands, overflow) of ``fixations`` fixations of the run's source, delivered
    on demand (no prefetching: the emulation never runs beside the timed work), the commands
    drawn by ``controller`` (default: the run's, fresh; it does not learn: the commands only have
    to be the same for all);
    ``overflow``: the fixation's events the address filter's full buffers dropped."""
    from .build import build_address_filter, build_controller, build_eyes, build_source
    config = dataclasses.replace(config, prefetch_fixations=0)
    _, eyes = build_eyes(config)
    address_filter = build_address_filter(config)
    buffers = [*address_filter.pre.values(), *address_filter.post.values()]
    source = build_source(config, eyes, address_filter, worker="thread")
    controller = controller or build_controller(config)
    try:
        for _ in range(fixations):
            before = sum(b.overflow for b in buffers)
            delivery = source.next()
            overflow = sum(b.overflow for b in buffers) - before
            yield delivery, controller.commands(delivery.joints_pre, delivery.joints_post), overflow
            controller.forget(delivery.joints_post.fixation + 1)
    finally:
        source.close()


def time_fixations(config: TrainConfig, encoders: dict, fixations: int, warmup: int = 1) -> list[dict]:
    """Each encoder scores each of ``warmup + fixations`` emulated fixations with the same
    commands, learning as in training; per timed fixation: its events and, per encoder, the
    milliseconds of its scoring and its work (GASSOM MACs; firings; the firmware's operations)."""
    records = []
    names = list(encoders)
    for k, (delivery, commands, overflow) in enumerate(deliveries(config, warmup + fixations)):
        fixation = delivery.events
        post = len(fixation.post_left) + len(fixation.post_right)
        record = {"events": post + len(fixation.pre_left) + len(fixation.pre_right), "post_events": post,
                  "overflow": int(overflow), "samples": len(commands)}
        for name in names[k % len(names):] + names[:k % len(names)]:  # rotated: no encoder always first
            scoring, work = encoders[name]
            encoder = scoring.encoder
            before, seconds = work.snapshot(), stage_seconds(scoring)
            ops_before = firmware_operations(encoder) if name == "firmware" else None
            t0 = time.perf_counter()
            scoring.score(fixation, commands)
            r = {"ms": (time.perf_counter() - t0) * 1e3, **_difference(work.snapshot(), before),
                 "stage_ms": {k: v * 1e3 for k, v in _difference(stage_seconds(scoring), seconds).items()}}
            if name != "dense":
                r["firings"] = len(encoder.last_firings.unit)
            if ops_before is not None:
                r["ops"] = _difference(firmware_operations(encoder), ops_before)
            record[name] = r
        if k >= warmup:
            records.append(record)
    return records


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def encoder_summary(records: list[dict], name: str) -> dict:
    """One encoder over timed fixations: latency median and p90 (ms), and its mean work per
    fixation (GASSOM MACs by kind; firings and MACs per firing for the streaming encoders; the
    firmware model's operations, with the host's float learning apart)."""
    rs = [r[name] for r in records]
    ms = [r["ms"] for r in rs]
    macs = {kind: _mean([r[kind] for r in rs]) for kind in GassomWork.KINDS}
    out = {"ms_p50": float(np.median(ms)), "ms_p90": float(np.percentile(ms, 90)), "ms_mean": _mean(ms),
           "stage_ms_p50": {k: float(np.median([r["stage_ms"][k] for r in rs])) for k in rs[0]["stage_ms"]},
           "vectors_per_fixation": _mean([r["vectors"] for r in rs])}
    if name == "firmware":   # the chip scores; the host's float GASSOMs only learn
        out["ops_per_fixation"] = {k: _mean([r["ops"].get(k, 0) for r in rs])
                                   for k in sorted({k for r in rs for k in r["ops"]})}
        out["ops_total_per_fixation"] = sum(out["ops_per_fixation"].values())
        out["host_gassom_macs_per_fixation"] = {**macs, "total": sum(macs.values())}
    else:
        out["gassom_macs_per_fixation"] = {**macs, "total": sum(macs.values())}
    if name != "dense":
        out["firings_per_fixation"] = _mean([r["firings"] for r in rs])
        if name == "event":
            out["gassom_macs_per_firing"] = out["gassom_macs_per_fixation"]["total"] / max(out["firings_per_fixation"], 1e-9)
    return out


def linear_fit(events, ms) -> dict:
    """Least squares ms = a + b events over fixations (a: ms, b: ms per event)."""
    b, a = np.polyfit(np.asarray(events, float), np.asarray(ms, float), 1)
    return {"a_ms": float(a), "b_ms_per_event": float(b), "b_us_per_1000_events": float(b) * 1e6}


def crossing(event_fit: dict, dense_fit: dict, low: float, high: float) -> dict:
    """Where the two fits cross (events per fixation), which side the event encoder is the
    faster on, and whether the crossing is within the measured range [low, high]."""
    a_e, b_e, a_d, b_d = (event_fit["a_ms"], event_fit["b_ms_per_event"], dense_fit["a_ms"], dense_fit["b_ms_per_event"])
    out = {"measured_events": [float(low), float(high)]}
    if b_e == b_d:
        out.update(events=None, in_range=False, event_faster="everywhere" if a_e < a_d else "nowhere")
        return out
    x = (a_d - a_e) / (b_e - b_d)
    out.update(events=float(x), in_range=bool(low <= x <= high),
               event_faster="below" if b_e > b_d else "above")   # the side of x where its fit is lower
    if not out["in_range"]:  # one is the faster over the whole measured range
        mid = (low + high) / 2
        out["event_faster_in_range"] = bool(a_e + b_e * mid < a_d + b_d * mid)
    return out


def threshold_sensor(sensor: dict, factor: float) -> dict:
    """The sensor overrides with the DVS contrast thresholds (ON and OFF) scaled by ``factor``."""
    dvs = dict(sensor.get("dvs", {}))
    for key in ("pos_threshold", "neg_threshold"):
        dvs[key] = factor * float(dvs.get(key, DVS_DEFAULT_THRESHOLD))
    return {**sensor, "dvs": dvs}


def bench_encoders(fixations: int = 20, n_subspaces: int = 900, seed: int = 0, sensor: dict | None = None,
                   threads: int = 1, factors=THRESHOLD_FACTORS, sweep_fixations: int | None = None) -> dict:
    """The dense, event and firmware encoders side by side on the same emulated fixations and
    commands, from the same initial GASSOMs, learning as in training: latency per fixation and
    work per fixation; then the work against the number of events, over scenes made quieter and
    busier by the DVS contrast threshold (``factors`` of the run's; ``sweep_fixations`` each,
    default ``fixations``; the factor 1 is the side-by-side run), with a linear fit per encoder
    and where the event encoder's fit crosses the dense one's."""
    from .build import use_threads
    if fixations < 1 or (sweep_fixations is not None and sweep_fixations < 1):
        raise ValueError("bench encoders: at least one fixation per level")
    use_threads(threads)
    sensor = sensor or {}
    config = TrainConfig(n_subspaces=n_subspaces, threads=threads, seed=seed, snapshots=0, sensor=sensor)
    encoders = bench_encoder_set(config)
    records = time_fixations(config, encoders, fixations, warmup=1)
    levels = [{"factor": 1.0, "records": records}]
    for factor in (f for f in factors if f != 1.0):  # the encoders learn on: one history
        level_config = dataclasses.replace(config, sensor=threshold_sensor(sensor, factor))
        levels.append({"factor": float(factor),
                       "records": time_fixations(level_config, encoders, sweep_fixations or fixations, warmup=0)})
    levels.sort(key=lambda level: -level["factor"])   # quiet to busy
    every = [r for level in levels for r in level["records"]]
    events = [r["events"] for r in every]
    fits = {name: linear_fit(events, [r[name]["ms"] for r in every]) for name in BENCH_ENCODERS}
    result = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, {threads} thread(s)",
        "n_subspaces": n_subspaces, "fixations": fixations, "seed": seed, "sensor": sensor,
        "samples_per_fixation": records[0]["samples"] if records else 0,
        "events_per_fixation": _mean([r["events"] for r in records]),
        "post_events_per_fixation": _mean([r["post_events"] for r in records]),
        "encoders": {name: encoder_summary(records, name) for name in BENCH_ENCODERS},
        "sweep": [{"factor": level["factor"],
                   "dvs_threshold": threshold_sensor(sensor, level["factor"])["dvs"]["pos_threshold"],
                   "fixations": len(level["records"]),
                   "events_per_fixation": _mean([r["events"] for r in level["records"]]),
                   # fixations whose buffers overflowed: their events stop at the capacity
                   "overflowed_fixations": sum(r["overflow"] > 0 for r in level["records"]),
                   "ms_p50": {name: float(np.median([r[name]["ms"] for r in level["records"]]))
                              for name in BENCH_ENCODERS}} for level in levels],
        "fits": fits,
        "crossing": {name: crossing(fits[name], fits["dense"], min(events), max(events))
                     for name in ("event", "firmware")},
    }
    result["table"] = encoders_table(result)
    return result


def _crossing_line(name: str, c: dict) -> str:
    low, high = c["measured_events"]
    if c["events"] is None:
        return f"  {name} vs dense: parallel fits; {name} is the faster {c['event_faster']}"
    where = f"{c['events'] / 1e3:.1f} k events per fixation"
    if c["in_range"]:
        return (f"  {name} vs dense: the fits cross at {where}; {name} is the faster {c['event_faster']} it "
                f"(measured {low / 1e3:.1f}-{high / 1e3:.1f} k)")
    return (f"  {name} vs dense: the fits do not cross in the measured range ({low / 1e3:.1f}-{high / 1e3:.1f} k "
            f"events; they would at {where}): {name} is the {'faster' if c['event_faster_in_range'] else 'slower'} "
            f"throughout")


def encoders_table(result: dict) -> str:
    """The rows ``bench encoders`` prints."""
    enc = result["encoders"]
    rows = [f"encoders side by side, N = {result['n_subspaces']}, {result['machine']}, {result['fixations']} "
            f"fixations after 1 warm-up, {result['samples_per_fixation']} samples each; "
            f"{result['events_per_fixation'] / 1e3:.1f} k events per fixation "
            f"({result['post_events_per_fixation'] / 1e3:.1f} k post-saccadic), both eyes",
            f"  {'encoder':<10}{'ms p50':>9}{'ms p90':>9}{'encode':>8}{'gassom':>8}{'vectors':>9}{'firings':>9}"
            f"{'GASSOM MMAC: project':>22}{'filter':>8}{'update':>8}{'total':>8}"]
    for name in BENCH_ENCODERS:
        e = enc[name]
        macs = e.get("gassom_macs_per_fixation") or e["host_gassom_macs_per_fixation"]
        firings = f"{e['firings_per_fixation']:.0f}" if "firings_per_fixation" in e else "-"
        stage = e["stage_ms_p50"]
        rows.append(f"  {name:<10}{e['ms_p50']:>9.1f}{e['ms_p90']:>9.1f}{stage['encode']:>8.1f}{stage['gassom']:>8.1f}"
                    f"{e['vectors_per_fixation']:>9.0f}{firings:>9}"
                    f"{macs['projection'] / 1e6:>22.0f}{macs['filter'] / 1e6:>8.0f}{macs['update'] / 1e6:>8.0f}"
                    f"{macs['total'] / 1e6:>8.0f}" + ("  (MACs: the host's learning only)" if name == "firmware" else ""))
    ops = enc["firmware"]["ops_per_fixation"]
    rows.append("  firmware model, operations per fixation (M): " +
                ", ".join(f"{k} {v / 1e6:.1f}" for k, v in sorted(ops.items(), key=lambda kv: -kv[1])) +
                f"; total {enc['firmware']['ops_total_per_fixation'] / 1e6:.1f}")
    rows.append(f"  event encoder: {enc['event']['gassom_macs_per_firing'] / 1e6:.2f} M GASSOM MACs per firing "
                "(its projection: each sample block's pre halves once, each firing's post halves, and the firings "
                "a fixation leaves queued again at their update)")
    rows.append("work against events, DVS contrast threshold x factor (fixations, mean events, ms p50 per encoder):")
    rows.append(f"  {'factor':>7}{'threshold':>10}{'fixations':>10}{'k events':>10}" +
                "".join(f"{name + ' ms':>13}" for name in BENCH_ENCODERS))
    for level in result["sweep"]:
        full = level["overflowed_fixations"]
        rows.append(f"  {level['factor']:>7.2f}{level['dvs_threshold']:>10.3f}{level['fixations']:>10}"
                    f"{level['events_per_fixation'] / 1e3:>10.1f}" +
                    "".join(f"{level['ms_p50'][name]:>13.1f}" for name in BENCH_ENCODERS) +
                    (f"  ({full} with full buffers)" if full else ""))
    rows.append("  fit ms = a + b events over all fixations: " + "; ".join(
        f"{name} a = {f['a_ms']:.1f} ms, b = {f['b_us_per_1000_events']:.1f} us per 1000 events"
        for name, f in result["fits"].items()))
    rows += [_crossing_line(name, c) for name, c in result["crossing"].items()]
    return "\n".join(rows)


def bench_fuzz(examples: int = 100_000, decoders=None, seed: int = 0, workdir=None, log=None,
               state_dir=None) -> dict:
    """``examples`` hostile inputs of each decoder (all, or the names in ``decoders``): per
    decoder the rejections, acceptances and crashes, the slowest input's CPU time and the
    peak RSS (docs/reliability.md). Each decoder runs in a process of its own, so that one
    that kills its process (native code aborting) is a crash counted with the input that did.
    ``state_dir``: each decoder's counts are kept there after each draw of ``fuzz.CHUNK_EXAMPLES``
    (``NAME-EXAMPLES-seedSEED.json``), and a run stopped part way goes on from its last draw."""
    import tempfile
    from pathlib import Path
    try:
        from . import fuzz
    except ImportError as exc:  # hypothesis is a test dependency
        raise SystemExit(f"aec-events bench fuzz: needs hypothesis ({exc}): pip install 'aec-events[test]'")
    unknown = sorted(set(decoders or ()) - set(fuzz.TARGETS))
    if unknown:
        from .config import ConfigError
        raise ConfigError(f"--decoder {', '.join(unknown)}: choose from {', '.join(fuzz.TARGETS)}")
    with tempfile.TemporaryDirectory(prefix="aec-fuzz-", dir=workdir or _memory_folder()) as scratch:
        names, results = list(decoders or fuzz.TARGETS), []
        log = log or (lambda line: print(f"aec-events bench fuzz: {line}", file=sys.stderr, flush=True))
        for i, name in enumerate(names):
            state = None if state_dir is None else Path(state_dir) / f"{name}-{examples}-seed{seed}.json"
            results.append(r := _fuzz_in_child(fuzz, name, examples, seed, Path(scratch) / name, state))
            log(f"{name} ({i + 1}/{len(names)}): {r['examples']} inputs, {r['rejected']} rejected, "
                f"{r['accepted']} accepted, {r['crashes']} crashes")
    result = {"examples_per_decoder": examples, "seed": seed, "machine": platform.processor() or platform.machine(),
              "decoders": results, "crashes": sum(r["crashes"] for r in results)}
    result["table"] = fuzz_table(result)
    return result


def _memory_folder() -> str | None:
    """/dev/shm where it is a writable folder: every input is written to a file and the journal
    rewritten before it, which costs ~2.5 ms an open on a disk-backed /tmp and 0.02 ms in
    memory (docs/reliability.md); None (the system's temporary folder) elsewhere."""
    import os
    shm = "/dev/shm"
    return shm if os.path.isdir(shm) and os.access(shm, os.W_OK | os.X_OK) else None


def _cpu_seconds(pid: int) -> float | None:
    """A process's CPU time (user + system) from /proc; None where there is no /proc."""
    import os
    from pathlib import Path
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _fuzz_in_child(fuzz, name: str, examples: int, seed: int, scratch, state=None) -> dict:
    """``fuzz.run_target`` in a forked process; its death (a signal, or silence: twice the hang
    limit of CPU time without a new input, or ``WALL_HANG_FACTOR`` times that of wall time) is a
    crash of the input its journal names. Silence is counted in CPU time so that a child starved
    by other work on the machine is not taken for a hung one."""
    import multiprocessing
    scratch.mkdir(parents=True)
    if state is not None:
        state.parent.mkdir(parents=True, exist_ok=True)
    journal = scratch / "journal.txt"
    receive, send = multiprocessing.Pipe(duplex=False)

    def child():
        import faulthandler
        faulthandler.disable()  # its death is reported by the parent, with the input
        torch.set_num_threads(1)  # tiny inputs: more threads only contend
        def progress(done, total, wall_s):
            if done < total:  # the last is the parent's line
                print(f"aec-events bench fuzz: {name}: {done} of {total} inputs, "
                      f"{wall_s / 60:.0f} min, about {wall_s * (total - done) / done / 60:.0f} min to go",
                      file=sys.stderr, flush=True)
        send.send(fuzz.run_target(fuzz.TARGETS[name], examples, scratch, seed=seed, quiet=True, journal=journal,
                                  progress=progress, state=state))

    process = multiprocessing.get_context("fork").Process(target=child, daemon=True)
    process.start()
    limit_s = 2 * fuzz.HANG_S
    progress_at, progress_cpu = time.time(), 0.0   # the last new input: wall time and child CPU
    while not receive.poll(1):
        mtime = journal.stat().st_mtime if journal.exists() else progress_at
        cpu = _cpu_seconds(process.pid)
        if mtime > progress_at:
            progress_at, progress_cpu = mtime, cpu or 0.0
        silent_s = time.time() - progress_at
        silent_cpu_s = None if cpu is None else cpu - progress_cpu
        if silent_cpu_s is None:   # no CPU time to go by: wall time alone
            hung = silent_s > limit_s
        else:
            hung = silent_cpu_s > limit_s or silent_s > fuzz.WALL_HANG_FACTOR * limit_s
        if not process.is_alive() or hung:
            process.kill()
            process.join()
            why = f"the process died (exit {process.exitcode})" if not hung else \
                f"no progress for {silent_s:.0f} s" + (f" ({silent_cpu_s:.0f} CPU s)" if silent_cpu_s is not None else "")
            last = journal.read_text() if journal.exists() else "before the first input"
            return {"decoder": name, "what": fuzz.TARGETS[name].what, "examples": 0, "rejected": 0,
                    "accepted": 0, "crashes": 1, "slowest_cpu_s": float("nan"), "peak_rss_mb": float("nan"),
                    "rss_growth_mb": float("nan"), "rss_growth_after_first_mb": float("nan"),
                    "memory_blowup": False,
                    "crash_reports": [f"{name}: {why}; {last}"]}
    result = receive.recv()
    process.join()
    return result


def fuzz_table(result: dict) -> str:
    rows = [f"hostile input, {result['examples_per_decoder']} examples per decoder, seed {result['seed']}, "
            f"{result['machine']}",
            f"  {'decoder':<20}{'examples':>9}{'rejected':>9}{'accepted':>9}{'crashes':>8}{'slowest s':>10}"
            f"{'peak RSS MB':>12}{'growth MB':>10}{'after 1st':>10}"]
    for r in result["decoders"]:
        rows.append(f"  {r['decoder']:<20}{r['examples']:>9}{r['rejected']:>9}{r['accepted']:>9}{r['crashes']:>8}"
                    f"{r['slowest_cpu_s']:>10.3f}{r['peak_rss_mb']:>12.0f}{r['rss_growth_mb']:>10.0f}"
                    f"{r['rss_growth_after_first_mb']:>10.0f}"
                    + ("  MEMORY" if r["memory_blowup"] else ""))
    for r in result["decoders"]:
        rows += [f"crash in {r['decoder']}: {report}" for report in r["crash_reports"]]
    return "\n".join(rows)
