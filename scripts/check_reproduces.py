"""Does this checkout reproduce a run? Train the run's stored configuration again for its first
ITERATIONS (default 900) and compare the snapshots of the averaged policies with those in its
policy file, bit for bit.

    python scripts/check_reproduces.py POLICY_OR_SHIPPED_NAME [ITERATIONS]

Exits 0 when every snapshot taken is identical, 1 otherwise. A recorded run needs its recording
and its GASSOM checkpoint at the paths its configuration names.
"""
import sys

import torch

from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer
from aec_events.policy_file import load_policy


def main() -> int:
    policy = load_policy(sys.argv[1])
    prefix = int(sys.argv[2]) if len(sys.argv) > 2 else 900
    trainer = EmbeddedTrainer(TrainConfig.from_dict(policy.config))
    try:
        while trainer.iteration < prefix:
            trainer.run_fixation()
    finally:
        trainer.source.close()
    taken = trainer.history.snapshots
    k = len(taken["iteration"])
    same = k > 0 and all(torch.equal(torch.stack(taken[p]), torch.stack(list(policy.snapshots[p]))[:k])
                         for p in ("cycloversion", "cyclovergence"))
    print(f"{sys.argv[1]}: {k} snapshot(s) up to iteration {taken['iteration'][-1] if k else 0}: "
          f"{'identical' if same else 'DIFFERENT'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
