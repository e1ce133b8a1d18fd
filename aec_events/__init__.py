"""aec-events: active efficient coding of torsional eye movements (Listing's law, L2).

The agent: encoding of windows into the paper's input vectors, a GASSOM per scale, two torsion
policies with an actor-only natural gradient, the embedded runner and the evaluation.
"""

from .policy_file import Policy, load_policy
from .metrics import evaluate

__all__ = ["Policy", "evaluate", "load_policy"]
__version__ = "0.1.0"
