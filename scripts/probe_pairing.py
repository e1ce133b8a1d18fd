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

from aec_events.address_filter import EventBuffer
from probes import commands, frozen_run, policy_torsion, rewards

tr, frozen = frozen_run(sys.argv[1])
n_fix = int(sys.argv[2]) if len(sys.argv) > 2 else 40
n = tr.config.iterations_per_fixation
source = tr.source
source.prefetch = 0
source.eyes.sensor.config.post_slices = n
source.address_filter.post = {eye: EventBuffer(1 << 20) for eye in source.address_filter.post}  # n slices
spread = []
for _ in range(n_fix):
    delivery = source.next()
    pre = policy_torsion(tr, delivery.joints_pre.as_array())
    post = policy_torsion(tr, delivery.joints_post.as_array())
    r = rewards(tr, frozen, delivery, commands([post] * n, [pre] * n),
                post_slice_us=source.eyes.sensor.config.slice_us)
    spread.append(float(r.std()))
print(f"one slice per sample: reward sd within a fixation at fixed torsion x1e3: "
      f"median {np.median(spread) * 1e3:.2f}, mean {np.mean(spread) * 1e3:.2f} ({n_fix} fixations)")
