import sys
from pathlib import Path

import numpy as np
import pytest
import torch

# the shared helpers (tests/helpers.py) import as `helpers` from every test module, whatever
# pytest's import mode
sys.path.insert(0, str(Path(__file__).resolve().parent))

torch.set_num_threads(1)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
