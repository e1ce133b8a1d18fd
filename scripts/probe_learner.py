"""What the learners of checkpoints are doing, without running anything: for each policy, how
far its current net (the one training explores around) is from Listing's law and from its
parameter average (the one evaluation uses), on 400 states drawn uniformly over the evaluation
grid's ranges; for a policy with the Fisher estimate, the norm of its running gradient and whether the step it would take next
points to Listing's law.
    python scripts/probe_learner.py CHECKPOINT [CHECKPOINT ...]
"""
import sys

import numpy as np

from aec_events.checkpoint import read_checkpoint
from aec_events.geometry import listing_l2
from aec_events.learner import ActorParams, NaturalActor, fisher_solution, state_gradients
from aec_events.policy_file import net_means

rng = np.random.default_rng(0)
STATES = np.stack([rng.uniform(-20, 20, 400), rng.uniform(-20, 20, 400), rng.uniform(3, 15, 400)], 1)


def rms(d) -> float:
    return float(np.sqrt(np.mean(np.square(d))))


print("checkpoint | iteration | policy | current to L2 | average to L2 | current to average | "
      "|running gradient| | next step vs. error (corr.)")
for path in sys.argv[1:]:
    state = read_checkpoint(path)
    target = np.array([listing_l2(*s, state["config"]["offset_deg"]) for s in STATES])
    for i, (name, saved) in enumerate(state["actors"].items()):
        actor = NaturalActor(ActorParams(**saved["params"]))
        actor.load_state_dict(saved)
        current, average = net_means(actor.net, STATES), net_means(actor.averaged_net(), STATES)
        extra = "- | -"
        if actor.params.estimator == "fisher":
            change = state_gradients(actor.net, STATES) @ fisher_solution(actor)
            extra = f"{np.linalg.norm(actor.gradient):.2g} | {np.corrcoef(change, target[:, i] - current)[0, 1]:+.2f}"
        print(f"{path} | {state['iteration']} | {name} | {rms(current - target[:, i]):.2f} | "
              f"{rms(average - target[:, i]):.2f} | {rms(current - average):.2f} | {extra}")
