"""The event encoder's GASSOMs learning from the same emulated fixations (the same commands) with
`update_projections` "scored" and "current": the mean reward per block of 25 fixations, the CPU
seconds of each, and how far apart their bases end.

    python scripts/compare_update_projections.py FIXATIONS OUT.json
"""
import dataclasses
import json
import sys
import time

import numpy as np

from aec_events.config import TrainConfig
from aec_events.bench import deliveries
from aec_events.build import build_encoder, use_threads
use_threads(1)
fixations = int(sys.argv[1])
config = TrainConfig(n_subspaces=900, threads=1, seed=0, snapshots=0, encoder="event")
encoders = {mode: build_encoder(dataclasses.replace(config, event_encoder={"update_projections": mode}))
            for mode in ("scored", "current")}
init = {k: g.bases.clone() for k, g in encoders["scored"].gassoms.items()}
rewards = {m: [] for m in encoders}
cpu = {m: 0.0 for m in encoders}
for k, (delivery, commands, _) in enumerate(deliveries(config, fixations)):
    for m, enc in encoders.items():
        t = time.process_time()
        r = enc.score(delivery.events, commands, 0)
        cpu[m] += time.process_time() - t
        rewards[m].append(float(np.mean([x.reward for x in r])))
    if k % 25 == 24:
        print(k + 1, {m: round(float(np.mean(v[-25:])), 5) for m, v in rewards.items()}, flush=True)
a, b = encoders["scored"].gassoms, encoders["current"].gassoms
out = {"fixations": fixations, "cpu_s": cpu,
       "rewards": rewards,
       "bases_apart": {s: float((a[s].bases - b[s].bases).norm() / (b[s].bases - init[s]).norm()) for s in a},
       "t": {s: a[s].t for s in a}}
json.dump(out, open(sys.argv[2], "w"))
print(out["bases_apart"], cpu)
