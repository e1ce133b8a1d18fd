"""Command line: ``aec-events train | eval | bench | up | sensor | encoder | controller | record |
replay | view | import | export | firmware | sweep``."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import typing
from pathlib import Path

from .checkpoint import CheckpointError
from .config import DVS_KEYS, ConfigError, TrainConfig, resolve_sensor_config
from .fixation_source import SensorWorkerError
from .recording import RecordingError
from .transport import WAIT_S, NodeError


def parse_overrides(items: list[str] | None, what: str) -> dict:
    """KEY=VALUE items as a dict; each value read as JSON, or kept as a word (e.g.
    estimator=fisher). Their keys and values are checked by the config."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--{what} expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def sensor_overrides(sensor_items, dvs_items=None) -> dict:
    """--sensor KEY=VALUE (emulator.sensor.SensorConfig) with --dvs KEY=VALUE (emulator.DVS) as
    its ``dvs``."""
    sensor = parse_overrides(sensor_items, "sensor")
    dvs = parse_overrides(dvs_items, "dvs")
    if dvs:
        sensor["dvs"] = {**sensor.get("dvs", {}), **dvs}
    return sensor


def run_options(exclude=()) -> list:
    """The TrainConfig fields that are options of a run."""
    return [f for f in dataclasses.fields(TrainConfig) if f.metadata.get("cli") and f.name not in exclude]


def add_config_option(parser: argparse.ArgumentParser, name: str, **changes) -> None:
    """The option of the TrainConfig field ``name``: flag, type, default, choices and help from
    the field (``changes``: what differs here, e.g. a bench's default)."""
    f = TrainConfig.__dataclass_fields__[name]
    meta, hint = f.metadata, typing.get_type_hints(TrainConfig)[name]
    flag = meta["flag"] or "--" + name.replace("_", "-")
    if hint is dict:  # KEY=VALUE overrides, checked by the config
        kw = dict(nargs="*", action="extend", metavar="KEY=VALUE", default=None)
    else:
        default = meta.get("cli_default", f.default)
        kw = dict(type=next(t for t in (int, float, str) if t in typing.get_args(hint) + (hint,)),
                  default=default, choices=meta["choices"],
                  metavar=meta["metavar"] or (None if meta["choices"] else flag[2:].upper().replace("-", "_")))
    kw["help"] = meta["help"]
    kw.update(changes)
    if kw.get("default") is not None and "cli_default" not in meta:
        kw["help"] += f" (default {kw['default']})"
    parser.add_argument(flag, dest=name, **kw)


def add_run_options(parser: argparse.ArgumentParser, exclude=()) -> None:
    """The options of a run configuration (TrainConfig), shared by train, up and record."""
    for f in run_options(exclude):
        add_config_option(parser, f.name)
        if f.name == "sensor":
            parser.add_argument("--dvs", nargs="*", action="extend", metavar="KEY=VALUE",
                                help=f"DVS pixel overrides, the sensor's dvs (emulator.DVS: "
                                f"{', '.join(DVS_KEYS)})")


def config_from_args(args) -> TrainConfig:
    """The run configuration of a run's options, every override checked (by the config)."""
    values = {f.name: getattr(args, f.name) for f in run_options() if hasattr(args, f.name)}
    if values.get("iterations", 0) is None:          # train's --iterations unset: the default
        del values["iterations"]
    for name in ("gassom", "actor", "event_encoder"):
        values[name] = parse_overrides(values[name], name)
    values["sensor"] = sensor_overrides(values["sensor"], args.dvs)
    recording = values.get("recording")
    if values["offset_deg"] is None:  # a recording's own offset, if it says (evaluation needs it)
        del values["offset_deg"]
        if recording:
            from .recording import RecordingReader
            with RecordingReader(recording) as reader:
                offset = reader.info.get("config", {}).get("offset_deg")
            if offset is not None:
                values["offset_deg"] = float(offset)
    return TrainConfig(**values)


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
        config = config_from_args(args)
        if config.textures and not config.recording:
            warn_sparse_scenes(config, "train")
        trainer = EmbeddedTrainer(config, record=Path(args.record) if args.record else None)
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


SCENE_CHECK_FIXATIONS = 4  # per texture before a run: about 2 s each


def warn_sparse_scenes(config: TrainConfig, command: str) -> None:
    """A warning line for each texture too sparse to learn torsion from (docs/scenes.md)."""
    from .scenes import SPARSE_EVENTS_PER_EYE, check_scenes
    for check in check_scenes(config, SCENE_CHECK_FIXATIONS):
        if check.sparse:
            print(f"aec-events {command}: warning: scene {check.name!r} gives {check.events_per_eye:,.0f} "
                  f"events per eye and fixation, fewer than {SPARSE_EVENTS_PER_EYE:,}: too sparse to "
                  "learn torsion from (docs/scenes.md; `aec-events scenes` checks a folder)", file=sys.stderr)


def cmd_scenes(args) -> int:
    from .scenes import check_scenes, format_checks
    config = config_from_args(args)

    def progress(check):
        print(f"{check.name}: {check.events_per_eye:,.0f} events per eye and fixation", file=sys.stderr)
    checks = check_scenes(config, args.fixations, progress=None if args.no_progress else progress)
    print(format_checks(checks))
    if args.json:
        Path(args.json).write_text(json.dumps([dataclasses.asdict(c) | {"sparse": c.sparse} for c in checks],
                                              indent=1) + "\n")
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


def cmd_report(args) -> int:
    from .build import use_threads
    from .report import write_report
    use_threads(1)  # small products: one core beats many that contend
    print(write_report(args.source, Path(args.out) if args.out else None, grid=args.grid))
    return 0


def cmd_bench(args) -> int:
    from .bench import bench_emulator, bench_encoders, bench_latency, bench_recording, bench_train
    sensor = sensor_overrides(args.sensor)
    resolve_sensor_config(sensor, TrainConfig.iterations_per_fixation)  # checked before timing
    if args.what == "fuzz":
        from .bench import bench_fuzz
        result = bench_fuzz(args.examples, args.decoder, args.seed, state_dir=args.state_dir)
        print(json.dumps(result, indent=2) if args.json else result["table"])
        return 1 if result["crashes"] else 0
    if args.what == "storm":
        from .storm_bench import bench_storm
        result = bench_storm(args.rate_mev, args.seconds, args.start_s, args.after_s, args.stall_node,
                             args.stall_at_s, args.stall_s, n_subspaces=args.n_subspaces, threads=args.threads,
                             seed=args.seed, inbox_mb=args.inbox_mb, sensor=sensor, source=args.source,
                             recording=args.recording, out_dir=args.out,
                             log=lambda line: print(f"aec-events bench storm: {line}", file=sys.stderr, flush=True))
    elif args.what == "encoders":
        result = bench_encoders(fixations=args.fixations or 20, n_subspaces=args.n_subspaces,
                                seed=args.seed, sensor=sensor, threads=args.threads)
    elif args.what == "recording":
        result = bench_recording(fixations=args.fixations or 10, seed=args.seed)
    elif args.what == "emulator":
        result = bench_emulator(fixations=args.fixations or 24, seed=args.seed, sensor=sensor)
    elif args.what == "latency":
        result = bench_latency(iterations=args.iterations, n_subspaces=args.n_subspaces,
                               threads=args.threads, seed=args.seed)
    else:
        result = bench_train(iterations=args.iterations, n_subspaces=args.n_subspaces,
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
              record=Path(args.record) if args.record else None, ros_domain=args.ros_domain,
              secure=_secure(args), images=args.images, restart=args.restart)
    if code == 0:
        evaluate_run(out)
    return code


def _secure(args):
    """The ``--secure`` config read (``security.SecureConfig``), or None without one."""
    from .security import SecureConfig
    if args.secure and getattr(args, "ros_domain", None) is not None:
        raise ConfigError("--secure and --ros-domain do not go together yet: the access rules "
                          "are written for the plain aec/... keys, not rmw_zenoh's")
    return SecureConfig.read(args.secure) if args.secure else None


def _session(args, name: str):
    from .nodes import connect_session
    return connect_session(name, args.listen or (), args.connect or (), args.wait_s, _secure(args))


def cmd_record(args) -> int:
    from .record_replay import not_written_line, record_emulator, record_session
    if args.emulator:
        config = config_from_args(args)
        summary = record_emulator(args.out, config, args.fixations, progress=not args.no_progress)
    else:
        info = {"endpoints": {"listen": args.listen or [], "connect": args.connect or []}}
        if args.ros_domain is not None:
            info["ros_domain"] = args.ros_domain
        if args.config:
            info["config"] = json.loads(Path(args.config).read_text())
        session = _session(args, "record")
        try:
            summary = record_session(session, args.out, args.duration_s, args.idle_s, info,
                                     ros_domain=args.ros_domain)
        finally:
            session.close()
    total = sum(summary["messages"].values())
    pictures = sum(summary.get("pictures", {}).values())
    print(f"{args.out}: {total} messages, {pictures} pictures drawn, {summary['bytes'] / 1e6:.1f} MB of payload"
          + (f", {summary['dropped']} malformed not recorded" if summary.get("dropped") else "")
          + (f"; of restarts not written: {not_written_line(summary['not_written'])}"
             if summary.get("not_written") else ""))
    return 0


def cmd_view(args) -> int:
    from . import viewer
    if args.secure:  # its session would need a role of its own in the access rules
        raise ConfigError("view does not take --secure yet: run it where the router listens in plain")
    run = viewer.PolicyFiles(args.run) if args.run else None
    live = args.recording is None and (args.connect or args.listen or run is None)
    session = _session(args, "view") if live else None  # first: no viewer for a router that is not there
    try:
        stream = viewer.open_stream(Path(args.save) if args.save else None, args.web_port, args.grpc_port,
                                    log=viewer.log_line)
        sink = viewer.RerunSink(stream)
        if args.recording is not None:
            summary = viewer.view_recording(args.recording, sink, run)
        elif live:
            offset = json.loads((Path(args.run) / "config.json").read_text()).get("offset_deg", 0.0) \
                if run is not None and (Path(args.run) / "config.json").is_file() else 0.0
            summary = viewer.view_live(session, sink, float(offset), run, args.duration_s, args.idle_s,
                                       args.ros_domain)
        else:
            summary = viewer.view_live_files(sink, run, args.duration_s)
        viewer.log_line(f"{summary['logged']} items drawn")
        if args.save:
            stream.flush()
            stream.disconnect()
        else:
            viewer.serve_forever(viewer.log_line)
    finally:
        if session is not None:
            session.close()
    return 0


def cmd_replay(args) -> int:
    from .recording import RecordingReader
    if args.clock == "lockstep":  # the sensor node, fed by the recording
        from .nodes import run_node
        with RecordingReader(args.recording) as reader:
            config = TrainConfig.from_dict(reader.info.get("config", {}))
        changes = {"recording": str(args.recording)}
        if args.start_s is not None or args.end_s is not None:
            changes["recording_window_s"] = [args.start_s, args.end_s]
        if args.iterations is not None:
            changes["iterations"] = args.iterations
        config = dataclasses.replace(config, **changes)  # checked again
        run_node("sensor", config, listen=args.listen or (), connect=args.connect or (),
                 clock="lockstep", wait_s=args.wait_s, ros_domain=args.ros_domain,
                 secure=_secure(args))
        return 0
    from .record_replay import replay_paced
    session = _session(args, "replay")
    try:
        summary = replay_paced(args.recording, session, args.start_s, args.end_s, args.speed,
                               allow_truncated=args.allow_truncated, ros_domain=args.ros_domain)
    finally:
        session.close()
    print(f"{args.recording}: {sum(summary['messages'].values())} messages in {summary['wall_s']:.1f} s, "
          f"{summary['late']} more than 1 ms late")
    return 0


def cmd_import(args) -> int:
    from .importers import import_recording
    summary = import_recording(args.out, args.left, args.right, args.side, args.packet_us, args.format,
                               args.stereo, args.left_stream, args.right_stream, args.sensor_size)
    for eye, camera in summary["cameras"].items():
        stream = f" stream {camera['stream']}" if "stream" in camera else ""
        print(f"{eye}: {camera['file']}{stream}: {camera['events']} events, {camera['width']} x {camera['height']}, "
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


def _fixation_progress(tty: bool, k: int, n: int) -> None:
    """Fixations done, on stderr: one line rewritten on a terminal, else a line every 10."""
    if tty:
        print(f"\r{k}/{n} fixations", end="", file=sys.stderr, flush=True)
    elif k % 10 == 0 or k == n:
        print(f"{k}/{n} fixations", file=sys.stderr, flush=True)


def cmd_firmware(args) -> int:
    """The firmware model: its resources, its agreement with the float encoder, its export."""
    if args.action == "export":
        from firmware_model.export import export_checkpoint_or_policy
        summary = export_checkpoint_or_policy(args.source, args.out_dir)
        print(json.dumps(summary, indent=2) if args.json else
              f"{summary['blob']} ({summary['total_bytes']:,} bytes, {len(summary['regions'])} regions"
              f"{', the encoder' if summary['encoder'] else ', the policy only: no GASSOMs in ' + args.source}), "
              f"{summary['header']}" + (f"; golden vectors {summary['golden_blob']}" if "golden_blob" in summary else ""))
        return 0
    from firmware_model.agreement import encoder_agreement, from_checkpoint, policy_agreement
    if args.checkpoint:
        config, gassoms, controller = from_checkpoint(args.checkpoint)
    else:
        config, gassoms, controller = TrainConfig(encoder="firmware", n_subspaces=args.subspaces,
                                                  seed=args.seed), None, None
    config = dataclasses.replace(config, encoder="firmware", prefetch_fixations=0, threads=1,
                                 **({"recording": args.from_recording} if args.from_recording else {}))
    tty = sys.stderr.isatty()
    progress = functools.partial(_fixation_progress, tty)
    if args.action == "report":
        from firmware_model.report import format_report, measure
        result = measure(config, args.fixations, gassoms, controller, progress)
        text = format_report(result)
    else:
        result = encoder_agreement(config, args.fixations, gassoms, controller, progress)
        if args.checkpoint:
            from .policy_file import load_policy
            result["policy"] = policy_agreement(load_policy(args.checkpoint))
        text = "\n".join(f"{k}: {v}" for k, v in result.items())
    if tty:
        print(file=sys.stderr)
    print(json.dumps(result, indent=2) if args.json else text)
    return 0


def cmd_node(args) -> int:
    from .nodes import run_node
    config = TrainConfig.from_dict(json.loads(Path(args.config).read_text())) if args.config else TrainConfig()
    changes = {name: getattr(args, name) for name in ("iterations", "seed", "encoder") if getattr(args, name) is not None}
    config = dataclasses.replace(config, **changes)  # checked again
    run_node(args.command, config, listen=args.listen or (), connect=args.connect or (), clock=args.clock,
             wait_s=args.wait_s, out_dir=Path(args.out) if args.out else None,
             stats_path=Path(args.stats) if args.stats else None, ros_domain=args.ros_domain,
             secure=_secure(args), images=args.images,
             restartable=args.restartable, resume=args.resume, epoch=args.epoch)
    return 0


def cmd_sweep(args) -> int:
    """A grid of train runs on Ray (docs/sweeps.md); exit status 1 if any failed."""
    from .sweep import SPEC_FILE, Spec, parse_grid, run_sweep, sweep_status
    out = Path(args.out)
    if args.spec:
        spec = Spec.read(Path(args.spec))
    elif (out / SPEC_FILE).is_file():      # resume the sweep recorded there
        spec = Spec.read(out / SPEC_FILE)
    else:
        spec = Spec()
    fixed = {f.name: getattr(args, f.name) for f in run_options() if getattr(args, f.name) is not None}
    for name in ("gassom", "actor", "event_encoder"):
        if name in fixed:
            fixed[name] = parse_overrides(fixed[name], name)
    if args.sensor or args.dvs:
        fixed["sensor"] = sensor_overrides(args.sensor, args.dvs)
    spec = spec.merged(fixed, parse_grid(args.grid))
    if args.status:
        print(sweep_status(spec, out), end="")
        return 0
    failed = run_sweep(spec, out, args.workers, args.address)
    return 1 if failed else 0


def add_endpoint_options(parser: argparse.ArgumentParser, router: bool = False) -> None:
    """Where a command's zenoh session meets the others (the endpoint options of zenoh-python's
    examples). A node, ``record`` and ``replay`` connect to a router (``--connect``, default
    ``DEFAULT_ENDPOINT``) or are it (``--listen``); ``up`` (``router``) is the router, on one
    endpoint."""
    from .transport import DEFAULT_ENDPOINT
    if router:
        parser.add_argument(ENDPOINT_FLAGS["listen"], dest="listen", default=DEFAULT_ENDPOINT,
                            metavar="ENDPOINT", help=f"where up routes zenoh traffic "
                            f"(default {DEFAULT_ENDPOINT})")
    else:
        parser.add_argument(ENDPOINT_FLAGS["connect"], dest="connect", action="append",
                            metavar="ENDPOINT", help=f"a zenoh router to join (default {DEFAULT_ENDPOINT})")
        parser.add_argument(ENDPOINT_FLAGS["listen"], dest="listen", action="append", metavar="ENDPOINT",
                            help="route here instead: be the router the others connect to")
    parser.add_argument(ENDPOINT_FLAGS["wait_s"], dest="wait_s", type=float, default=WAIT_S,
                        help=f"how long to wait for the router and the peers (default {WAIT_S:g} s)")
    parser.add_argument(ENDPOINT_FLAGS["ros_domain"], dest="ros_domain", type=ros_domain_id, metavar="N",
                        help="speak rmw_zenoh (ROS 2 Jazzy and later) on ROS domain N: its keys, "
                        "attachments and liveliness tokens instead of the plain aec/... keys (docs/ros2.md)")
    parser.add_argument(ENDPOINT_FLAGS["secure"], dest="secure", metavar="CONFIG",
                        help="TLS with certificates and access control by role (docs/security.md)")


def ros_domain_id(text: str) -> int:
    """--ros-domain's value, refused here where ROS 2 would refuse it."""
    from .ros_zenoh import DOMAIN_IDS
    value = int(text)  # argparse names the option of a word that is no number
    if value not in DOMAIN_IDS:
        raise argparse.ArgumentTypeError(f"ROS 2 domain ids are 0 to {DOMAIN_IDS[-1]}, not {value}")
    return value


IMAGES_FLAG = "--images"
IMAGES_HELP = ("also publish pictures (docs/viewing.md): the sensor each eye's events as images with "
               "its camera info, the controller the head's joint states and TF")


ENDPOINT_FLAGS = {"connect": "--connect", "listen": "--listen", "wait_s": "--wait-s", "ros_domain": "--ros-domain",
                  "secure": "--secure"}


def endpoint_arguments(connect=(), listen=(), wait_s: float = WAIT_S, ros_domain: int | None = None,
                       secure=None) -> list[str]:
    """The command-line words of ``add_endpoint_options``' options (for a command to start);
    ``secure``: the ``--secure`` config's path."""
    words = [word for endpoint in connect for word in (ENDPOINT_FLAGS["connect"], endpoint)]
    words += [word for endpoint in listen for word in (ENDPOINT_FLAGS["listen"], endpoint)]
    if ros_domain is not None:
        words += [ENDPOINT_FLAGS["ros_domain"], str(ros_domain)]
    words += [ENDPOINT_FLAGS["secure"], str(secure)] if secure is not None else []
    return words + [ENDPOINT_FLAGS["wait_s"], str(wait_s)]


def add_storm_options(parser: argparse.ArgumentParser) -> None:
    """``bench storm``'s: the storm, the stall, the inbox."""
    from .storm_bench import SOURCES, STALL_NODES, StormPlan
    d = StormPlan()
    parser.add_argument("--source", choices=SOURCES, default=SOURCES[0], help="storm: made by the sensor node "
                        "as it goes (emulator), or made beforehand and published from a recording (default emulator)")
    parser.add_argument("--recording", metavar="MCAP", help="storm, --source recording: keep the stream here "
                        "(reused when it is of the same run)")
    parser.add_argument("--rate-mev", type=float, default=d.rate_hz / 1e6, help="storm: M events/s from both "
                        f"cameras together (default {d.rate_hz / 1e6:g}: the DAVIS346's readout limit)")
    parser.add_argument("--seconds", type=float, default=d.seconds, help=f"storm: its length, s (default {d.seconds:g})")
    parser.add_argument("--start-s", type=float, default=d.start_s, help="storm: its start, s of sensor time "
                        f"(default {d.start_s:g})")
    parser.add_argument("--after-s", type=float, default=d.after_s, help="storm: sensor time after it, s "
                        f"(default {d.after_s:g})")
    parser.add_argument("--stall-node", choices=STALL_NODES, default=d.stall_node,
                        help=f"storm: the node stopped (SIGSTOP) and let go (default {d.stall_node})")
    parser.add_argument("--stall-at-s", type=float, default=d.stall_at_s, help="storm: when, s into the storm "
                        f"(default {d.stall_at_s:g})")
    parser.add_argument("--stall-s", type=float, default=d.stall_s, help=f"storm: for how long, s (default "
                        f"{d.stall_s:g}; 0: no stall)")
    add_config_option(parser, "inbox_mb")
    parser.add_argument("--out", metavar="DIR", help="storm: keep the run's files here")


def build_parser() -> argparse.ArgumentParser:
    from .event_encoder import ENCODERS
    from .messages import EYES
    from .launch import RESTARTS
    from .transport import CLOCKS, NODES
    parser = argparse.ArgumentParser(prog="aec-events", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train the agent (embedded runner)")
    add_run_options(t)
    t.add_argument("--record", metavar="MCAP", help="record the run's messages")
    t.add_argument("--out", default="runs/train")
    t.add_argument("--resume", metavar="CHECKPOINT", help="continue a run from its checkpoint.pt "
                   "(to its own iterations, or to --iterations)")
    t.add_argument("--no-progress", action="store_true", help="a line per checkpoint, no bar")
    # unset, so that --resume can tell a run's own length from one asked for
    t.set_defaults(func=cmd_train, iterations=None)

    sc = sub.add_parser("scenes", help="per texture (--textures FOLDER, default the photographs): "
                        "the events the learner sees and whether the scene is too sparse to learn from")
    add_run_options(sc)
    sc.add_argument("--fixations", type=int, default=6, help="saccades per texture (default 6)")
    sc.add_argument("--json", metavar="FILE", help="also write the checks as JSON")
    sc.add_argument("--no-progress", action="store_true")
    sc.set_defaults(func=cmd_scenes)

    e = sub.add_parser("eval", help="the evaluation of a policy or checkpoint: RMSE against "
                       "Listing's law on the gaze grid, the fitted Listing's plane (docs/evaluation.md)")
    e.add_argument("checkpoint")
    e.add_argument("--json", action="store_true")
    e.add_argument("--grid", type=int, default=100, help="points per grid axis (paper: 100)")
    e.add_argument("--plot", metavar="PNG", help="also draw the policies against Listing's law")
    e.set_defaults(func=cmd_eval)

    rp = sub.add_parser("report", help="the paper's figures that apply to a run or a sweep (bases, "
                        "their orientations, policies, RMSE over training, torsion commanded, anaglyphs; "
                        "RMSE and fit against motor noise) as PNGs and one self-contained HTML page "
                        "(docs/report.md)")
    rp.add_argument("source", metavar="RUN_DIR|SWEEP_DIR", help="a run dir (checkpoint.pt and/or "
                    "policy.pt), a sweep dir (run dirs in it), or a policy file or shipped name")
    rp.add_argument("--out", metavar="DIR", help="where (default: SOURCE/report; ./report-NAME for a file)")
    rp.add_argument("--grid", type=int, default=100, help="points per grid axis where a run has no "
                    "eval.json (paper: 100)")
    rp.set_defaults(func=cmd_report)

    b = sub.add_parser("bench", help="train: iterations per second of the embedded loop, per "
                       "stage; emulator: the event camera's speed; latency: per fixation, "
                       "embedded and distributed; recording: MCAP record and replay throughput; "
                       "encoders: the dense, event and firmware encoders side by side, latency and "
                       "work against the events per fixation; fuzz: hostile input to every decoder, counted; "
                       "storm: an event storm and a stalled node in a real-time run (docs/reliability.md)")
    b.add_argument("what", nargs="?", choices=("train", "emulator", "latency", "recording", "encoders", "fuzz",
                                               "storm"), default="train")
    b.add_argument("--examples", type=int, default=100_000, help="fuzz: hostile inputs per decoder")
    b.add_argument("--decoder", action="append", help="fuzz: only this decoder (repeatable; "
                   "default all, docs/reliability.md)")
    b.add_argument("--state-dir", default=None, help="fuzz: keep each decoder's counts there after each "
                   "draw of 5000 inputs; run again with it to go on from the last draw")
    add_config_option(b, "input")
    add_config_option(b, "sensor")
    b.add_argument("--fixations", type=int, default=None,
                   help="emulator: saccades to time (24: two in each of 12 scenes); recording: 10; "
                   "encoders: 20 per DVS threshold level")
    add_config_option(b, "iterations", default=2000, help="iterations to time")
    for name in ("n_subspaces", "threads", "sensor_worker", "seed"):
        add_config_option(b, name)
    add_storm_options(b)
    b.add_argument("--late", type=int, default=0, metavar="ITERATION",
                   help="start the GASSOM's clock here to time late training (narrow neighbourhood)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    u = sub.add_parser("up", help="sensor, encoder and controller as separate processes over zenoh")
    add_run_options(u)
    u.add_argument("--out", default="runs/up", help="config, policy, node stats")
    u.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help="lockstep: deterministic, as fast as compute goes; realtime: the sensor "
                   "paces by the wall clock, late work is counted")
    add_endpoint_options(u, router=True)
    u.add_argument("--record", metavar="MCAP", help="record all aec/** traffic")
    u.add_argument(IMAGES_FLAG, action="store_true", help=IMAGES_HELP)
    u.add_argument("--restart", choices=RESTARTS, default="no", help="on-failure: a node that "
                   "dies is started again from its last checkpoint (every --checkpoint-every "
                   "iterations) and the run goes on, lock-step only, not with --ros-domain "
                   "(docs/processes.md)")
    u.set_defaults(func=cmd_up)

    r = sub.add_parser("record", help="record aec/** traffic (or the emulator alone) to MCAP")
    r.add_argument("out", metavar="OUT.mcap")
    add_endpoint_options(r)
    r.add_argument("--duration-s", type=float, help="stop after this long (default: Ctrl-C)")
    r.add_argument("--idle-s", type=float, help="stop this long after the last message")
    r.add_argument("--config", metavar="JSON", help="the run's config.json, kept in the metadata")
    r.add_argument("--emulator", action="store_true", help="record the event camera alone, "
                   "no zenoh, no agent: --fixations saccades of the run options' schedule")
    r.add_argument("--fixations", type=int, default=100)
    r.add_argument("--no-progress", action="store_true")
    add_run_options(r, exclude=("recording",))
    r.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="publish a recording on zenoh")
    p.add_argument("recording", metavar="IN.mcap")
    add_endpoint_options(p)
    p.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help="realtime: at the recorded pace, every channel; lockstep: as the sensor "
                   "node, one saccade at a time as fast as the encoder and controller go")
    p.add_argument("--start-s", type=float, help="from this long after the first message")
    p.add_argument("--end-s", type=float, help="up to this long after the first message")
    p.add_argument("--speed", type=float, default=1.0, help="realtime: times the recorded pace")
    p.add_argument("--iterations", type=int, help="lockstep: iterations to run (the recording loops)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="replay a truncated file up to its last whole chunk")
    p.set_defaults(func=cmd_replay)

    i = sub.add_parser("import", help="camera files (AEDAT4, Prophesee .raw/.dat/HDF5, ROS bags, .npz) and "
                       "a side file into our MCAP (docs/recordings.md)")
    i.add_argument("out", metavar="OUT.mcap")
    i.add_argument("--left", metavar="FILE", help="the left eye's camera file (a single camera: left)")
    i.add_argument("--right", metavar="FILE", help="the right eye's")
    i.add_argument("--stereo", metavar="FILE", help="one file with two event streams (AEDAT4, ROS bag): "
                   "both eyes, by --left-stream/--right-stream, else by names saying left/right, else in order")
    i.add_argument("--left-stream", metavar="NAME", help="the left eye's stream of a file of several: an "
                   "AEDAT4 track id, output or camera name; a bag topic")
    i.add_argument("--right-stream", metavar="NAME", help="the right eye's")
    i.add_argument("--format", choices=("aedat4", "raw", "dat", "hdf5", "rosbag", "npz"),
                   help="the camera files' format (default: by extension)")
    i.add_argument("--sensor-size", type=int, nargs=2, metavar=("W", "H"),
                   help="for files that do not say it (a .raw or .dat header without one, HDF5, .npz)")
    i.add_argument("--side", metavar="JSON", help="joints, saccade markers, offset (see aec_events.importers)")
    i.add_argument("--packet-us", type=int, default=10_000, help="event packet length")
    i.set_defaults(func=cmd_import)

    from .viewer import GRPC_PORT, WEB_PORT
    v = sub.add_parser("view", help="a run in a browser (Rerun's web viewer, served here): both eyes' "
                       "events, the address filter's windows, torsion commands, rewards, the learned "
                       "policies (docs/viewing.md)")
    v.add_argument("recording", nargs="?", metavar="RECORDING.mcap", help="a recording (default: live "
                   "from zenoh, --connect)")
    add_endpoint_options(v)
    v.add_argument("--run", metavar="DIR", help="a run folder: its learned policies as its checkpoint.pt "
                   "or policy.pt changes (alone: only those, no zenoh)")
    v.add_argument("--save", metavar="OUT.rrd", help="write a Rerun file instead of serving the viewer")
    v.add_argument("--web-port", type=int, default=WEB_PORT, help=f"the web viewer's port (default {WEB_PORT})")
    v.add_argument("--grpc-port", type=int, default=GRPC_PORT, help=f"the viewer's data port (default {GRPC_PORT})")
    v.add_argument("--duration-s", type=float, help="live: stop drawing after this long (default: Ctrl-C)")
    v.add_argument("--idle-s", type=float, help="live: stop drawing this long after the last message")
    v.set_defaults(func=cmd_view)

    x = sub.add_parser("export", help="one eye's events of a recording to AEDAT4 (for DV)")
    x.add_argument("recording", metavar="IN.mcap")
    x.add_argument("out", metavar="OUT.aedat4")
    x.add_argument("--eye", choices=EYES, default=EYES[0])
    x.set_defaults(func=cmd_export)

    f = sub.add_parser("firmware", help="the encoder in fixed point as a chip runs it: report, "
                       "agreement, export (docs/firmware.md)")
    fsub = f.add_subparsers(dest="action", required=True)
    for action, what in (("report", "the memory map and the operations counted on a real stream"),
                         ("agreement", "winners and rewards against the float event encoder")):
        a = fsub.add_parser(action, help=what)
        a.add_argument("--checkpoint", help="a training checkpoint: its GASSOMs, policies and "
                       "fixations (default: a fresh run's)")
        a.add_argument("--fixations", type=int, default=10 if action == "report" else 100)
        a.add_argument("--subspaces", type=int, default=900, help="without --checkpoint")
        a.add_argument("--seed", type=int, default=0, help="without --checkpoint")
        a.add_argument("--from-recording", metavar="MCAP", help="fixations of a recording instead")
        a.add_argument("--json", action="store_true")
    x = fsub.add_parser("export", help="the quantized weights and tables as one blob and a C header")
    x.add_argument("source", metavar="POLICY_OR_CHECKPOINT", help="a policy (file or shipped name) "
                   "or a training checkpoint (with its GASSOMs)")
    x.add_argument("out_dir", metavar="OUT_DIR")
    x.add_argument("--json", action="store_true")
    f.set_defaults(func=cmd_firmware)

    for name, what in zip(NODES, ("the emulated head and event camera", "address filter, encoding, "
                                  "GASSOM: publishes rewards", "the torsion policies and learner")):
        n = sub.add_parser(name, help=f"the {name} node: {what}")
        n.add_argument("--config", metavar="JSON", help="run configuration (a run's config.json); "
                       "default: the defaults")
        n.add_argument("--iterations", type=int, help="override the config's")
        n.add_argument("--seed", type=int, help="override the config's")
        n.add_argument("--encoder", choices=ENCODERS, help="override the config's (the encoder "
                       "node's: dense, event, firmware)")
        add_endpoint_options(n)
        n.add_argument("--clock", choices=CLOCKS, default="lockstep")
        n.add_argument("--out", metavar="DIR", help="controller: policy.pt; encoder: encoder.pt")
        n.add_argument("--stats", metavar="JSON", help="write counts and per-fixation timings here")
        n.add_argument(IMAGES_FLAG, action="store_true", help=IMAGES_HELP)
        n.add_argument("--restartable", action="store_true", help="take part in restarts: "
                       "checkpoints under --out, wait for a peer that died to come back, go back "
                       "to the fixation a restarted peer resumes from")
        n.add_argument("--resume", action="store_true", help="this is a restart: from the newest "
                       "checkpoint under --out (restartable)")
        n.add_argument("--epoch", type=int, default=0, help="with --resume: the restart's epoch, "
                       "greater than any before in the run (up counts them)")
        n.set_defaults(func=cmd_node)

    w = sub.add_parser("sweep", help="a grid of train runs in parallel on Ray, each a run dir under "
                       "--out; resumable; results.csv and results.md (docs/sweeps.md)")
    w.add_argument("spec", nargs="?", metavar="SPEC.toml", help="[base] and [grid] tables (default: "
                   "--out's sweep.json, the sweep recorded there)")
    w.add_argument("--grid", nargs="+", action="extend", metavar="KEY=V1,V2",
                   help="a grid axis, over the spec's (KEY: a run option, e.g. offset=-15,0,15)")
    w.add_argument("--out", default="runs/sweep", metavar="SWEEP_DIR")
    w.add_argument("--status", action="store_true", help="write and print the results as they stand "
                   "(finished runs, and how far the others got), starting nothing")
    w.add_argument("--workers", type=int, help="CPUs for the runs, a run taking its threads "
                   "(default: this machine's CPUs; with --address the cluster's)")
    w.add_argument("--address", metavar="RAY_ADDRESS", help="join this running Ray cluster "
                   "(host:port of `ray start --head`) instead of starting a local instance")
    for f in run_options():   # fixed for every run, over the spec's [base]; unset by default
        add_config_option(w, f.name, default=None)
    w.add_argument("--dvs", nargs="*", action="extend", metavar="KEY=VALUE", help="DVS pixel overrides")
    w.set_defaults(func=cmd_sweep)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, CheckpointError, FileNotFoundError, NodeError, RecordingError,
            SensorWorkerError) as exc:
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
