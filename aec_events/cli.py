"""Command line: ``aec-events train | eval | bench | up | sensor | encoder | controller | record |
replay | import | export``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .checkpoint import CheckpointError
from .config import (EVENT_INTERPOLATIONS, EXPLORE_PRE, INPUTS, LEARN, SENSOR_WORKERS,
                     TEXTURE_ORIENTATIONS, VERGENCE_SAMPLINGS, ConfigError, TrainConfig)
from .recording import RecordingError
from .transport import NodeError


def _parse_overrides(items: list[str] | None, what: str) -> dict:
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--{what} expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value  # a word (e.g. estimator=fisher); its type is checked below
    return out


def _check_overrides(overrides: dict, cls, what: str) -> None:
    """Unknown keys and values of the wrong type are one clear error, not a crash later."""
    fields = cls.__dataclass_fields__
    unknown = {k.split(".")[-1] for k in overrides} - set(fields)
    if unknown:
        raise ConfigError(f"--{what}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                          f"known: {', '.join(fields)}")
    defaults = cls()
    for key, value in overrides.items():
        default = getattr(defaults, key.split(".")[-1])
        numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool) if numeric
              else isinstance(value, type(default)))
        if not ok:
            raise ConfigError(f"--{what} {key}: value {value!r} should be a {type(default).__name__}")
        try:
            cls(**{key.split(".")[-1]: value})
        except ValueError as exc:
            raise ConfigError(f"--{what} {key}: {exc}") from None


def _sensor_overrides(sensor_items, dvs_items) -> dict:
    """--sensor KEY=VALUE (emulator.sensor.SensorConfig) and --dvs KEY=VALUE (emulator.DVS)."""
    import inspect

    from emulator import DVS
    from emulator.sensor import SensorConfig
    sensor = _parse_overrides(sensor_items, "sensor")
    sensor.pop("dvs", None)
    _check_overrides(sensor, SensorConfig, "sensor")
    dvs = _parse_overrides(dvs_items, "dvs")
    known = set(inspect.signature(DVS).parameters) - {"width", "height", "origin", "seed"}
    for key, value in dvs.items():
        if key not in known:
            raise ConfigError(f"--dvs: unknown parameter {key}; known: {', '.join(sorted(known))}")
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ConfigError(f"--dvs {key}: value {value!r} should be a number")
    if dvs:
        sensor["dvs"] = {**SensorConfig().dvs, **dvs}
    return sensor


def config_from_args(args) -> TrainConfig:
    """The run configuration of the ``train``/``up`` options, every override checked."""
    from .gassom import GassomParams
    from .learner import ActorParams
    gassom = _parse_overrides(args.gassom, "gassom")
    actor = _parse_overrides(args.actor, "actor")
    _check_overrides(gassom, GassomParams, "gassom")
    _check_overrides(actor, ActorParams, "actor")
    sensor = _sensor_overrides(args.sensor, args.dvs)
    recording = getattr(args, "from_recording", None)
    recording = str(recording) if recording else None
    offset = args.offset
    if offset is None:  # a recording's own offset, if it says (it is what evaluation needs)
        offset = 0.0
        if recording:
            from .recording import RecordingReader
            with RecordingReader(recording) as reader:
                offset = float(reader.info.get("config", {}).get("offset_deg", 0.0))
    return TrainConfig(input=args.input, iterations=args.iterations, offset_deg=offset,
                       motor_noise_deg=args.motor_noise, seed=args.seed,
                       n_subspaces=args.subspaces, vergence_sampling=args.vergence_sampling,
                       textures=args.textures, texture_orientation=args.texture_orientation,
                       threads=args.threads, sensor_worker=args.sensor_worker,
                       checkpoint_every=args.checkpoint_every, gassom=gassom, actor=actor, sensor=sensor,
                       explore_pre=args.explore_pre, event_interpolation=args.event_interpolation,
                       learn=args.learn, gassom_from=args.gassom_from, recording=recording)


def evaluate_run(out: Path):
    """A finished run's policy.pt: eval.json, policies.png and the table; the policy."""
    from .metrics import evaluate, format_table
    from .policy_file import load_policy
    from .plots import plot_policies
    policy = load_policy(out / "policy.pt")
    result = evaluate(policy)
    (out / "eval.json").write_text(json.dumps(result, indent=2))
    plot_policies(policy, out / "policies.png")
    print(format_table(result))
    return policy


def cmd_train(args) -> int:
    from .embedded import EmbeddedTrainer
    from .policy_file import save_policy

    out = Path(args.out)
    if args.resume:
        trainer = EmbeddedTrainer.resume(Path(args.resume), args.iterations)
        print(f"resumed {args.resume} at iteration {trainer.iteration}", file=sys.stderr)
    else:
        trainer = EmbeddedTrainer(config_from_args(args), record=Path(args.record) if args.record else None)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(trainer.config.to_dict(), indent=2))
    trainer.train(out_dir=out, progress=not args.no_progress)
    save_policy(trainer, out / "policy.pt")
    policy = evaluate_run(out)
    if trainer.config.recording:  # paper Fig. 10: the two eyes' events before and after
        from .alignment import alignment, plot_anaglyphs
        aligned = alignment(policy, trainer.config.recording)
        (out / "alignment.json").write_text(json.dumps(aligned, indent=2))
        plot_anaglyphs(policy, trainer.config.recording, out / "anaglyphs.png")
        print(f"residual orientation offset between the eyes' events, median of {aligned['fixations']} "
              f"fixations: {aligned['before_median_deg']:+.2f} deg without torsion control, "
              f"{aligned['after_median_deg']:+.2f} deg with the learned torsion ({out / 'anaglyphs.png'})")
    print(f"{trainer.iteration} iterations in {trainer.wall_seconds:.0f} s "
          f"({trainer.iteration / max(trainer.wall_seconds, 1e-9):.0f} it/s); "
          f"policy {out / 'policy.pt'}, picture {out / 'policies.png'}")
    return 0


def cmd_eval(args) -> int:
    from .metrics import evaluate, format_table
    from .policy_file import load_policy
    from .plots import plot_policies
    policy = load_policy(args.checkpoint)
    result = evaluate(policy, n=args.grid)
    if args.plot:
        plot_policies(policy, args.plot)
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0


def cmd_bench(args) -> int:
    from .bench import bench_emulator, bench_latency, bench_recording, bench_train
    if args.what == "recording":
        result = bench_recording(fixations=args.fixations or 10, seed=args.seed)
    elif args.what == "emulator":
        result = bench_emulator(fixations=args.fixations or 24, seed=args.seed,
                                sensor=_sensor_overrides(args.sensor, None))
    elif args.what == "latency":
        result = bench_latency(iterations=args.iterations, n_subspaces=args.subspaces,
                               threads=args.threads, seed=args.seed)
    else:
        sensor = _sensor_overrides(args.sensor, None)
        result = bench_train(iterations=args.iterations, n_subspaces=args.subspaces,
                             threads=args.threads, seed=args.seed, start_iteration=args.late,
                             input=args.input, sensor=sensor, sensor_worker=args.sensor_worker)
    print(json.dumps(result, indent=2) if args.json else result["table"])
    return 0


def cmd_up(args) -> int:
    from .launch import up
    config = config_from_args(args)
    if config.input != "events":
        raise ConfigError("up runs the event camera path; frame input is embedded only (train)")
    out = Path(args.out)
    code = up(config, out, clock=args.clock, endpoint=args.listen, wait_s=args.wait_s,
              record=Path(args.record) if args.record else None)
    if code == 0:
        evaluate_run(out)
    return code


def _session(args, name: str):
    from .nodes import connect_session
    return connect_session(name, args.listen or (), args.connect or (), args.wait_s)


def cmd_record(args) -> int:
    from .record_replay import record_emulator, record_session
    if args.emulator:
        config = config_from_args(args)
        summary = record_emulator(args.out, config, args.fixations, progress=not args.no_progress)
    else:
        info = {"endpoints": {"listen": args.listen or [], "connect": args.connect or []}}
        if args.config:
            info["config"] = json.loads(Path(args.config).read_text())
        session = _session(args, "record")
        try:
            summary = record_session(session, args.out, args.duration_s, args.idle_s, info)
        finally:
            session.close()
    total = sum(summary["messages"].values())
    print(f"{args.out}: {total} messages, {summary['bytes'] / 1e6:.1f} MB of payload"
          + (f", {summary['dropped']} malformed not recorded" if summary.get("dropped") else ""))
    return 0


def cmd_replay(args) -> int:
    from .recording import RecordingReader
    if args.clock == "lockstep":  # the sensor node, fed by the recording
        from .nodes import run_node
        with RecordingReader(args.recording) as reader:
            config = TrainConfig.from_dict(reader.info.get("config", {}))
        config.recording = str(args.recording)
        if args.start_s is not None or args.end_s is not None:
            config.recording_window_s = [args.start_s, args.end_s]
        if args.iterations is not None:
            config.iterations = args.iterations
        run_node("sensor", config, listen=args.listen or (), connect=args.connect or (),
                 clock="lockstep", wait_s=args.wait_s)
        return 0
    from .record_replay import replay_paced
    session = _session(args, "replay")
    try:
        summary = replay_paced(args.recording, session, args.start_s, args.end_s, args.speed,
                               allow_truncated=args.allow_truncated)
    finally:
        session.close()
    print(f"{args.recording}: {sum(summary['messages'].values())} messages in {summary['wall_s']:.1f} s, "
          f"{summary['late']} more than 1 ms late")
    return 0


def cmd_import(args) -> int:
    from .importers import import_recording
    summary = import_recording(args.out, args.left, args.right, args.side, args.packet_us)
    for eye, camera in summary["cameras"].items():
        print(f"{eye}: {camera['file']}: {camera['events']} events, {camera['width']} x {camera['height']}, "
              f"{(camera['t_last_us'] - camera['t_first_us']) / 1e6:.3f} s")
    if summary["absent"]:
        print(f"absent (marked in the metadata): {', '.join(summary['absent'])}")
    print(f"{args.out}: {sum(summary['messages'].values())} messages")
    return 0


def cmd_export(args) -> int:
    from .importers import export_aedat4
    count = export_aedat4(args.recording, args.out, args.eye)
    print(f"{args.out}: {count} {args.eye} events")
    return 0


def cmd_node(args) -> int:
    from .nodes import run_node
    config = TrainConfig.from_dict(json.loads(Path(args.config).read_text())) if args.config else TrainConfig()
    if args.iterations is not None:
        config.iterations = args.iterations
    if args.seed is not None:
        config.seed = args.seed
    run_node(args.command, config, listen=args.listen or (), connect=args.connect or (), clock=args.clock,
             wait_s=args.wait_s, out_dir=Path(args.out) if args.out else None,
             stats_path=Path(args.stats) if args.stats else None)
    return 0


def add_run_options(t: argparse.ArgumentParser) -> None:
    """The options of a run configuration (TrainConfig), shared by train and up."""
    t.add_argument("--input", choices=INPUTS, default="events",
                   help="what the eyes deliver: address events (default) or intensity frames (the paper)")
    t.add_argument("--iterations", type=int, default=20_000)
    t.add_argument("--offset", type=float, help="camera orientation offset o (deg; default 0, or "
                   "a recording's own)")
    t.add_argument("--motor-noise", type=float, default=0.0, help="motor noise sd (deg)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--subspaces", type=int, default=900, help="GASSOM subspaces per scale (square)")
    t.add_argument("--vergence-sampling", choices=VERGENCE_SAMPLINGS, default="uniform",
                   help="depth: plane depth U(0.3, 1.5) m (paper); uniform: vergence U(3, 15) deg")
    t.add_argument("--textures", metavar="FOLDER", help="folder of texture images "
                   "(default: the photographs scikit-image bundles)")
    t.add_argument("--texture-orientation", choices=TEXTURE_ORIENTATIONS, default="aligned",
                   help="aligned: each texture upright in the head frame; random: turned by a "
                   "uniform angle per scene (no edge orientation favoured)")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--sensor-worker", choices=SENSOR_WORKERS, default=TrainConfig.sensor_worker,
                   help="events: the sensor runs ahead of the learner in a thread or in a process "
                   "of its own (no interpreter lock shared; the same results)")
    t.add_argument("--checkpoint-every", type=int, default=5000, metavar="ITERATIONS")
    t.add_argument("--gassom", nargs="*", metavar="KEY=VALUE", help="GASSOM parameter overrides")
    t.add_argument("--actor", nargs="*", metavar="KEY=VALUE", help="actor parameter overrides; prefix "
                   "cycloversion. or cyclovergence. for one policy only")
    t.add_argument("--explore-pre", choices=EXPLORE_PRE, default="cycloversion",
                   help="policies whose pre-saccadic torsion is sampled and credited too; the "
                   "others render the pre-saccadic windows at their mean")
    t.add_argument("--sensor", nargs="*", metavar="KEY=VALUE",
                   help="event camera overrides (emulator.sensor.SensorConfig: slice_us, subframes, "
                   "fixational_radius_px, roi, ...)")
    t.add_argument("--dvs", nargs="*", metavar="KEY=VALUE",
                   help="DVS pixel overrides (emulator.DVS: pos_threshold, refractory_us, ...)")
    t.add_argument("--event-interpolation", choices=EVENT_INTERPOLATIONS, default="smooth",
                   help="how a torsion-remapped event address is counted: at the nearest pixel, "
                   "shared among the four around it, or smoothed (Gaussian 1 px) and warped cubically")
    t.add_argument("--learn", choices=LEARN, default="both",
                   help="the policies that learn; another is held at zero torsion")
    t.add_argument("--gassom-from", metavar="CHECKPOINT",
                   help="start from the GASSOMs of a checkpoint (e.g. trained in simulation)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aec-events", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train the agent (embedded runner)")
    add_run_options(t)
    t.add_argument("--from-recording", metavar="MCAP", help="events, markers and joints from a "
                   "recording instead of the emulator (it loops if shorter than the run)")
    t.add_argument("--record", metavar="MCAP", help="record the run's messages")
    t.add_argument("--out", default="runs/train")
    t.add_argument("--resume", metavar="CHECKPOINT", help="continue a run from its checkpoint.pt")
    t.add_argument("--no-progress", action="store_true", help="a line per checkpoint, no bar")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="DESIGN §9 metrics of a policy or checkpoint")
    e.add_argument("checkpoint")
    e.add_argument("--json", action="store_true")
    e.add_argument("--grid", type=int, default=100, help="points per grid axis (paper: 100)")
    e.add_argument("--plot", metavar="PNG", help="also draw the policies against Listing's law")
    e.set_defaults(func=cmd_eval)

    b = sub.add_parser("bench", help="train: iterations per second of the embedded loop, per "
                       "stage; emulator: the event camera's speed; latency: per fixation, "
                       "embedded and distributed; recording: MCAP record and replay throughput")
    b.add_argument("what", nargs="?", choices=("train", "emulator", "latency", "recording"),
                   default="train")
    b.add_argument("--input", choices=INPUTS, default="events")
    b.add_argument("--sensor", nargs="*", metavar="KEY=VALUE", help="as for train")
    b.add_argument("--fixations", type=int, default=None,
                   help="emulator: saccades to time (24: two in each of 12 scenes); recording: 10")
    b.add_argument("--iterations", type=int, default=2000)
    b.add_argument("--subspaces", type=int, default=900)
    b.add_argument("--threads", type=int, default=2)
    b.add_argument("--sensor-worker", choices=SENSOR_WORKERS, default=TrainConfig.sensor_worker)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--late", type=int, default=0, metavar="ITERATION",
                   help="start the GASSOM's clock here to time late training (narrow neighbourhood)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    from .transport import CLOCKS, DEFAULT_ENDPOINT, NODES
    u = sub.add_parser("up", help="sensor, encoder and controller as separate processes over zenoh")
    add_run_options(u)
    u.add_argument("--out", default="runs/up", help="config, policy, node stats")
    u.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help="lockstep: deterministic, as fast as compute goes; realtime: the sensor "
                   "paces by the wall clock, late work is counted")
    u.add_argument("--listen", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                   help=f"where up routes zenoh traffic (default {DEFAULT_ENDPOINT})")
    u.add_argument("--wait-s", type=float, default=60.0, help="how long a node waits for its peers")
    u.add_argument("--record", metavar="MCAP", help="record all aec/** traffic")
    u.add_argument("--from-recording", metavar="MCAP", help="the sensor node replays a recording "
                   "instead of emulating")
    u.set_defaults(func=cmd_up)

    def endpoints(p):
        p.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help=f"a zenoh router to join (default {DEFAULT_ENDPOINT})")
        p.add_argument("--listen", action="append", metavar="ENDPOINT",
                       help="be the router the others connect to, here")
        p.add_argument("--wait-s", type=float, default=60.0, help="how long to wait for the router")

    r = sub.add_parser("record", help="record aec/** traffic (or the emulator alone) to MCAP")
    r.add_argument("out", metavar="OUT.mcap")
    endpoints(r)
    r.add_argument("--duration-s", type=float, help="stop after this long (default: Ctrl-C)")
    r.add_argument("--idle-s", type=float, help="stop this long after the last message")
    r.add_argument("--config", metavar="JSON", help="the run's config.json, kept in the metadata")
    r.add_argument("--emulator", action="store_true", help="record the event camera alone, "
                   "no zenoh, no agent: --fixations saccades of the run options' schedule")
    r.add_argument("--fixations", type=int, default=100)
    r.add_argument("--no-progress", action="store_true")
    add_run_options(r)
    r.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="publish a recording on zenoh")
    p.add_argument("recording", metavar="IN.mcap")
    endpoints(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: at the recorded pace, every channel; lockstep: as the sensor "
                   "node, one saccade at a time as fast as the encoder and controller go")
    p.add_argument("--start-s", type=float, help="from this long after the first message")
    p.add_argument("--end-s", type=float, help="up to this long after the first message")
    p.add_argument("--speed", type=float, default=1.0, help="realtime: times the recorded pace")
    p.add_argument("--iterations", type=int, help="lockstep: iterations to run (the recording loops)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="replay a truncated file up to its last whole chunk")
    p.set_defaults(func=cmd_replay)

    i = sub.add_parser("import", help="camera files (AEDAT4, .npz) and a side file into our MCAP")
    i.add_argument("out", metavar="OUT.mcap")
    i.add_argument("--left", metavar="FILE", help="the left eye's AEDAT4 or .npz (a single camera: left)")
    i.add_argument("--right", metavar="FILE", help="the right eye's")
    i.add_argument("--side", metavar="JSON", help="joints, saccade markers, offset (see aec_events.importers)")
    i.add_argument("--packet-us", type=int, default=10_000, help="event packet length")
    i.set_defaults(func=cmd_import)

    x = sub.add_parser("export", help="one eye's events of a recording to AEDAT4 (for DV)")
    x.add_argument("recording", metavar="IN.mcap")
    x.add_argument("out", metavar="OUT.aedat4")
    x.add_argument("--eye", choices=("left", "right"), default="left")
    x.set_defaults(func=cmd_export)

    for name, what in zip(NODES, ("the emulated head and event camera", "address filter, encoding, "
                                  "GASSOM: publishes rewards", "the torsion policies and learner")):
        n = sub.add_parser(name, help=f"the {name} node: {what}")
        n.add_argument("--config", metavar="JSON", help="run configuration (a run's config.json); "
                       "default: the defaults")
        n.add_argument("--iterations", type=int, help="override the config's")
        n.add_argument("--seed", type=int, help="override the config's")
        n.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help=f"a zenoh router to join (default {DEFAULT_ENDPOINT})")
        n.add_argument("--listen", action="append", metavar="ENDPOINT",
                       help="route here instead: this node is the router the others connect to")
        n.add_argument("--clock", choices=CLOCKS, default="lockstep")
        n.add_argument("--out", metavar="DIR", help="controller: policy.pt; encoder: encoder.pt")
        n.add_argument("--stats", metavar="JSON", help="write counts and per-fixation timings here")
        n.add_argument("--wait-s", type=float, default=60.0, help="how long to wait for the router "
                       "and the peers")
        n.set_defaults(func=cmd_node)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, CheckpointError, FileNotFoundError, NodeError, RecordingError) as exc:
        print(f"aec-events {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # e.g. a texture folder without images
        print(f"aec-events {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"aec-events {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
