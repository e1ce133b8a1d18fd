"""The advantages the learner sees: draw each fixation's torsion samples as training does (the
controller of the checkpoint, its exploration and all), score them under the frozen code, and
regress the fixation's advantages on the standardized exploration of each explored action, as
``natural_gradient_update`` does. Per action: the fitted effect u (reward per sd of
exploration; its mean over fixations is the gradient the learner follows, its spread the noise
it averages away), and per fixation the spread of the advantages and of what the fit leaves.
    python scripts/probe_advantages.py CHECKPOINT [FIXATIONS [KEY=VALUE ...]]
KEY=VALUE: parameters of the run's event-driven encoder to score with instead of its own (e.g.
firing=shared), the code unchanged.
"""
import dataclasses
import sys

import numpy as np

from aec_events.controller import torsion_commands
from aec_events.learner import fixation_advantages
from probes import frozen_run, rewards

path = sys.argv[1]
n_fix = int(sys.argv[2]) if len(sys.argv) > 2 else 60
overrides = dict(kv.split("=", 1) for kv in sys.argv[3:])
run, frozen = frozen_run(path)
if overrides:
    own = run.event_scoring.encoder.params
    types = {f.name: type(getattr(own, f.name)) for f in dataclasses.fields(own)}
    run.event_scoring.encoder.params = dataclasses.replace(
        own, **{k: types[k](v) for k, v in overrides.items()})
controller = run.controller
names = [f"post {p}" for p in controller.learned] + [f"pre {p}" for p in controller.explored_pre]
effects, spreads, residuals, events, firings = [], [], [], [], []
for _ in range(n_fix):
    delivery = run.source.next()
    samples = controller.sample(delivery.joints_post.fixation, delivery.joints_pre.as_array(),
                                delivery.joints_post.as_array())
    r = rewards(run, frozen, delivery, torsion_commands(samples, delivery.joints_post.t_us),
                firings=firings)
    if delivery.events is not None:
        events.append(len(delivery.events.post_left) + len(delivery.events.post_right))
    delta = fixation_advantages(r)
    z = np.stack([(samples.post[p].actions - samples.post[p].mean) / controller.actors[p].params.sigma_deg
                  for p in controller.learned]
                 + [(samples.pre[p].actions - samples.pre[p].mean) / controller.actors[p].params.sigma_deg
                    for p in controller.explored_pre], 1)
    u, *_ = np.linalg.lstsq(z, delta, rcond=None)
    left = delta - z @ u
    effects.append(u)
    spreads.append(delta.std())
    residuals.append(np.sqrt(left @ left / (len(delta) - z.shape[1] - 1)))
run.source.close()
effects = np.array(effects)
print(f"{path}: {n_fix} fixations{' ' + str(overrides) if overrides else ''}, rewards x1e3")
for name, col in zip(names, effects.T * 1e3):
    print(f"  {name}: effect per sd {col.mean():+.2f} +- {col.std() / np.sqrt(len(col)):.2f} (sd over fixations {col.std():.2f})")
for name, col in zip(names, effects.T):
    dev = col - col.mean()
    # heavy tails: a few fixations carrying the steps
    top = np.sort(dev ** 2)[::-1][:max(1, len(dev) // 20)]
    print(f"  {name}: excess kurtosis {np.mean(dev ** 4) / np.mean(dev ** 2) ** 2 - 3:+.1f} (0 for a normal), "
          f"top 5% of fixations {top.sum() / np.sum(dev ** 2):.0%} of the variance (a normal: 28%)")
    # fixations of one scene asking alike: a correlated push
    lags = [float(np.corrcoef(dev[:-k], dev[k:])[0, 1]) for k in (1, 2, 5, 10, 20)]
    print(f"  {name}: autocorrelation over fixations at lags 1 2 5 10 20: " + " ".join(f"{r:+.2f}" for r in lags)
          + f" (+-{1 / np.sqrt(len(dev)):.2f} for none)")
print(f"  advantages' sd per fixation: median {np.median(spreads) * 1e3:.2f}")
print(f"  left by the fit (per sample): median {np.median(residuals) * 1e3:.2f}")
if firings:
    print("  firings per sample, quantiles 10 25 50 75 90 %:",
          " ".join(f"{q:.0f}" for q in np.percentile(firings, [10, 25, 50, 75, 90])))
if events:  # the noise against the fixation's post-saccadic events, by tercile
    order = np.argsort(events)
    for part in np.array_split(order, 3):
        print(f"  fixations with {min(np.take(events, part))}-{max(np.take(events, part))} post events: "
              f"effects' sd {', '.join(f'{c:.2f}' for c in effects[part].std(0) * 1e3)}; "
              f"left by the fit {np.median(np.take(residuals, part)) * 1e3:.2f}"
              + (f"; firings per sample, median {np.median(np.take(firings, part)):.0f}" if firings else ""))
