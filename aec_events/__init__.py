"""aec-events: active efficient coding of torsional eye movements (Listing's law, L2).

The agent: input vectors from intensity or event windows, a GASSOM per scale, two torsion
policies learned by an actor-only natural gradient, the runners (embedded and zenoh nodes) and
the evaluation. ``load_policy`` reads a policy file or a shipped policy by name
(``aec_events.pretrained``); ``evaluate`` gives its metrics (docs/evaluation.md).
"""

from . import pretrained
from .policy_file import Policy, load_policy
from .metrics import evaluate

__all__ = ["Policy", "evaluate", "load_policy", "pretrained"]
__version__ = "0.1.0"
