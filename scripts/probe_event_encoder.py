"""The event encoder against the dense one on the same emulated fixations (docs/event-encoder.md).

    python scripts/probe_event_encoder.py speed [--subspaces 900] [--fixations 8]
    python scripts/probe_event_encoder.py peak CHECKPOINT [--offset 15] [--fixations 40] [--grid -19 -11 1]
        [--thresholds 200 100] [--firings own shared] [--nearest 0]

``speed``: time per fixation of each encoder (the dense one: windows and ``Encoder.score``),
firings and events per fixation. ``peak``: under the GASSOMs of CHECKPOINT, frozen, the mean
reward of each cyclovergence on the grid (cycloversion 0, the same torsion before and after the
saccade), where it peaks (a parabola through its top five points), and the paired contrast
(the reward at -offset minus at the grid point nearest 0, per fixation).
"""

import argparse
import time

import numpy as np
import torch

from aec_events.build import build_address_filter, build_controller, build_eyes, build_source
from aec_events.checkpoint import read_checkpoint
from aec_events.config import TrainConfig
from aec_events.encoder import Encoder, FrozenEncoder
from aec_events.event_encoder import EventEncoder, EventEncoderParams
from aec_events.event_windows import fixation_windows
from aec_events.messages import TorsionCommand


def deliveries(config: TrainConfig, n: int):
    _, eyes = build_eyes(config)
    source = build_source(config, eyes, build_address_filter(config), worker="thread")
    return (source.next() for _ in range(n))


def speed(args) -> None:
    config = TrainConfig(n_subspaces=args.subspaces, threads=1, seed=args.seed, prefetch_fixations=0)
    controller = build_controller(config)
    event, dense = EventEncoder(args.subspaces, {}, 0), Encoder(args.subspaces, {}, 0)
    seconds = {"event": [], "dense": []}
    for delivery in deliveries(config, args.fixations):
        commands = controller.commands(delivery.joints_pre, delivery.joints_post)
        t = time.perf_counter()
        rewards = event.score(delivery.events, commands, 0)
        seconds["event"].append(time.perf_counter() - t)
        t = time.perf_counter()
        dense.score(fixation_windows(delivery.events, commands), commands, 0)
        seconds["dense"].append(time.perf_counter() - t)
        controller.learn(rewards)  # the event encoder's rewards steer the next commands
    for name, s in seconds.items():
        print(f"{name}: {np.median(s) * 1e3:.0f} ms per fixation (median; min {min(s) * 1e3:.0f})")
    print("event encoder:", event.statistics(), {k: round(v, 2) for k, v in event.seconds.items()})
    print("dense encoder seconds:", {k: round(v, 2) for k, v in dense.seconds.items()})


def peak(args) -> None:
    state = read_checkpoint(args.checkpoint)
    n_subspaces = int(state["gassoms"]["fine"]["params"]["n_subspaces"])
    encoders = {"dense": FrozenEncoder.of(state), "dense, nearest": FrozenEncoder.of(state)}
    variants = [("smooth", t, f) for t in args.thresholds for f in args.firings] + \
        [("nearest", args.thresholds[0], args.firings[0])] * args.nearest
    for deposit, threshold, firing in variants:  # a batch never fills: the code stays frozen
        name = (f"event, {deposit}" + (f", threshold {threshold:g}" if len(args.thresholds) > 1 else "")
                + (f", {firing} firings" if len(args.firings) > 1 else ""))
        encoders[name] = e = EventEncoder(n_subspaces, {}, 0, EventEncoderParams(
            batch_firings=2 ** 62, deposit=deposit, threshold=threshold, firing=firing))
        e.load_state_dict({"gassoms": state["gassoms"]})
    lo, hi, step = args.grid
    grid = np.round(np.arange(lo, hi + step / 2, step), 6)
    commands = [TorsionCommand(0, i, 0.0, float(g), 0.0, float(g), 0) for i, g in enumerate(grid)]
    rewards = {name: [] for name in encoders}
    config = TrainConfig(seed=args.seed, prefetch_fixations=0, offset_deg=args.offset)
    for delivery in deliveries(config, args.fixations):
        for name, encoder in encoders.items():
            if name.startswith("event"):
                scored = encoder.score(delivery.events, commands, 0)
            else:
                interpolation = "nearest" if name.endswith("nearest") else "smooth"
                scored = encoder.score(fixation_windows(delivery.events, commands, interpolation=interpolation),
                                       commands, 0)
            rewards[name].append([r.reward for r in scored])
    aligned, zero = int(np.argmin(abs(grid + args.offset))), int(np.argmin(abs(grid)))
    for name, r in rewards.items():
        r = np.array(r)
        mean = r.mean(0)
        j = int(np.clip(np.argmax(mean), 2, len(grid) - 3))
        a, b, _ = np.polyfit(grid[j - 2:j + 3], mean[j - 2:j + 3], 2)
        contrast = r[:, aligned] - r[:, zero]
        fired = (f"; {encoders[name].statistics()['firings_per_sample']:.0f} firings per sample"
                 if name.startswith("event") else "")
        print(f"{name}: peak {-b / (2 * a):+.2f} deg; reward at {grid[aligned]:+g} minus at {grid[zero]:+g}: "
              f"{contrast.mean():.4f} +- {contrast.std():.4f} (sd over {len(r)} fixations){fired}")


def main() -> None:
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("speed")
    s.add_argument("--subspaces", type=int, default=900)
    s.add_argument("--fixations", type=int, default=8)
    s.add_argument("--seed", type=int, default=0)
    p = sub.add_parser("peak")
    p.add_argument("checkpoint")
    p.add_argument("--offset", type=float, default=15.0)
    p.add_argument("--fixations", type=int, default=40)
    p.add_argument("--grid", type=float, nargs=3, default=(-19.0, -11.0, 1.0), metavar=("LO", "HI", "STEP"))
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--thresholds", type=float, nargs="+", default=[200.0],
                   help="event encoders at these firing thresholds (smooth deposit)")
    p.add_argument("--firings", nargs="+", default=["own"], choices=("own", "shared"),
                   help="and with these firings (EventEncoderParams.firing)")
    p.add_argument("--nearest", type=int, default=1, help="1: an event encoder with the nearest deposit too")
    args = parser.parse_args()
    {"speed": speed, "peak": peak}[args.command](args)


if __name__ == "__main__":
    main()
