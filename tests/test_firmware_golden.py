"""Golden vectors: the firmware model reproduces, bit for bit, the integer outputs checked in for
a recorded fixation (tests/data/firmware_golden.npz, made by ``python -m firmware_model.golden``)."""

from pathlib import Path

import numpy as np

from firmware_model.golden import OUTPUTS, golden_inputs, recorded_fixation, run_golden

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "firmware_golden.npz"


def test_the_model_reproduces_the_golden_outputs_bit_for_bit():
    data = dict(np.load(GOLDEN))
    inputs = {k: v for k, v in data.items() if not k.startswith("out_")}
    outputs = run_golden(inputs)
    assert len(outputs["unit"]) > 1000
    for name in OUTPUTS:
        np.testing.assert_array_equal(outputs[name], data[f"out_{name}"], err_msg=name)
        assert outputs[name].dtype.kind == "i"


def test_the_golden_inputs_are_the_recordings_fixation():
    data = np.load(GOLDEN)
    made = golden_inputs(recorded_fixation(ROOT / "recordings" / "emulator_o10.mcap"))
    for name, value in made.items():
        np.testing.assert_array_equal(value, data[name], err_msg=name)
