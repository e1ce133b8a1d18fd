"""Why the torsion samples of a fixation share one slice of events (docs/event-path.md: "paired" samples).

Under a checkpoint's frozen code, the sensor emits one post-saccadic slice per sample (the same
fixational circle each time, so slices differ only by sensor noise) and every sample is scored
at the policy's mean torsion: the spread of those rewards is the noise that unpaired slices add
to each sample, to compare with the reward effect of 1 deg of torsion (scripts/probe_reward.py).
Scoring all samples on one slice makes it zero by construction.
    python scripts/probe_pairing.py CHECKPOINT [FIXATIONS]
"""
import sys

import numpy as np
import torch

from aec_events.address_filter import EventBuffer
from aec_events.controller import POLICIES
from aec_events.embedded import EmbeddedTrainer
from aec_events.encoder import reward_from_errors
from aec_events.input_vectors import SCALES, input_vectors
from aec_events.event_windows import event_windows
from aec_events.geometry import eye_torsions

tr = EmbeddedTrainer.resume(sys.argv[1])
n_fix = int(sys.argv[2]) if len(sys.argv) > 2 else 40
n = tr.config.iterations_per_fixation
tr.source.prefetch = 0
tr.sensor.config.post_slices = n
tr.address_filter.post = {eye: EventBuffer(1 << 20) for eye in tr.address_filter.post}  # n slices
spread = []
for _ in range(n_fix):
    fixation, buffers = tr.source.next()
    pre = [tr.actors[p].mean(fixation.pre_commanded.as_array()) for p in POLICIES]
    post = [tr.actors[p].mean(fixation.post_commanded.as_array()) for p in POLICIES]
    windows = event_windows(buffers, eye_torsions(np.full(n, pre[0]), np.full(n, pre[1])),
                            eye_torsions(np.full(n, post[0]), np.full(n, post[1])),
                            post_slice_us=tr.sensor.config.slice_us)
    x = input_vectors(*windows)
    rewards = reward_from_errors({s: tr.gassoms[s].reconstruction_error(torch.from_numpy(x[s])) for s in SCALES})
    spread.append(float(rewards.std()))
print(f"one slice per sample: reward sd within a fixation at fixed torsion x1e3: "
      f"median {np.median(spread) * 1e3:.2f}, mean {np.mean(spread) * 1e3:.2f} ({n_fix} fixations)")
