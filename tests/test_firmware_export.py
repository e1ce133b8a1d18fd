"""``aec-events firmware export`` of a training checkpoint: the encoder's regions beside the
policy's, checked against the model by a C program built with the system compiler, and the
golden vectors as their own blob and header."""

import subprocess
import sys

import numpy as np
import pytest

from aec_events.checkpoint import read_checkpoint
from aec_events.embedded import EmbeddedTrainer
from aec_events.config import TrainConfig
from aec_events.gassom import Gassom
from firmware_model.blob import read_blob
from firmware_model.gassom import quantize_gassom
from test_firmware_blob import C_PROGRAM, compiler

SUM_PROGRAM = r"""
#include <stdio.h>
#include <stdint.h>
#include "HEADER"
static uint8_t buffer[AEC_BLOB_TOTAL_SIZE];
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb");
    long long total = 0;
    uint32_t i;
    if (!f || fread(buffer, 1, sizeof buffer, f) != AEC_BLOB_TOTAL_SIZE) return 2;
    fclose(f);
    for (i = 0; i < AEC_NAME_LEN; i++) total += ((const AEC_NAME_TYPE *)(buffer + AEC_NAME_OFFSET))[i];
    printf("%lld\n", total);
    return 0;
}
"""


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    trainer = EmbeddedTrainer(TrainConfig(iterations=20, n_subspaces=16, threads=1, seed=1, encoder="firmware",
                                          prefetch_fixations=0, sensor_worker="thread"))
    trainer.train(progress=False)
    trainer.save(out / "checkpoint.pt")
    return out / "checkpoint.pt"


def c_sum(tmp_path, header, region, blob):
    """The sum of a region's integers as a C program reads them from the blob."""
    cc = compiler()
    source = SUM_PROGRAM.replace("HEADER", header).replace("AEC_NAME", f"AEC_{region.upper()}")
    (tmp_path / f"sum_{region}.c").write_text(source)
    exe = tmp_path / f"sum_{region}"
    build = subprocess.run([cc, "-std=c99", "-Wall", "-Werror", "-pedantic", "-I", str(tmp_path), "-o", str(exe),
                            str(tmp_path / f"sum_{region}.c")], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    return int(subprocess.run([str(exe), str(tmp_path / blob)], capture_output=True, text=True, check=True).stdout)


def test_a_checkpoint_exports_the_encoder_and_c_reads_it_as_the_model(tmp_path, checkpoint):
    if compiler() is None:
        pytest.skip("no C compiler (cc, gcc or clang) on PATH")
    result = subprocess.run([sys.executable, "-m", "aec_events.cli", "firmware", "export", str(checkpoint),
                             str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    regions = read_blob((tmp_path / "firmware.bin").read_bytes())
    state = read_checkpoint(checkpoint)
    for scale, prefix in (("coarse", "c"), ("fine", "f")):
        q = quantize_gassom(Gassom.from_state_dict(state["gassoms"][scale]), 50_000.0)
        assert np.array_equal(regions[f"{prefix}_bases"].array, q.bases)
        assert regions[f"{prefix}_bases"].frac_bits == q.basis_shift
        assert c_sum(tmp_path, "aec_firmware.h", f"{prefix}_bases", "firmware.bin") == int(q.bases.astype(np.int64).sum())
    # the policy's self-test runs from the same blob and header
    (tmp_path / "selftest.c").write_text(C_PROGRAM)
    build = subprocess.run([compiler(), "-std=c99", "-Wall", "-Werror", "-pedantic", "-I", str(tmp_path),
                            "-o", str(tmp_path / "selftest"), str(tmp_path / "selftest.c")], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(tmp_path / "selftest"), str(tmp_path / "firmware.bin")], capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.strip().endswith("mismatches 0"), run.stderr
    # the golden vectors: their own blob, read by C as the .npz holds them
    golden = np.load("tests/data/firmware_golden.npz")
    assert c_sum(tmp_path, "aec_golden.h", "out_reward", "golden.bin") == int(golden["out_reward"].sum())
    assert c_sum(tmp_path, "aec_golden.h", "out_winner", "golden.bin") == int(golden["out_winner"].sum())


def test_the_report_and_the_agreement_run_from_the_command_line(checkpoint):
    import json
    report = subprocess.run([sys.executable, "-m", "aec_events.cli", "firmware", "report", "--checkpoint",
                             str(checkpoint), "--fixations", "3", "--json"], capture_output=True, text=True, timeout=300)
    assert report.returncode == 0, report.stderr
    result = json.loads(report.stdout)
    memory = {r["region"]: r["bytes"] for r in result["memory"]}
    assert memory["GASSOM bases"] == 2 * 400 * 2 * 16 * 2          # int16 at N = 16
    assert result["stream"]["events"] > 0 and result["stream"]["firings"] > 0
    assert result["operations"]["per event"]["add"] > 0 and result["operations"]["per firing"]["mac"] > 0
    assert {t["target"] for t in result["targets"]} and result["stream"]["saturated"] == 0
    agreement = subprocess.run([sys.executable, "-m", "aec_events.cli", "firmware", "agreement", "--checkpoint",
                                str(checkpoint), "--fixations", "3", "--json"], capture_output=True, text=True,
                               timeout=300)
    assert agreement.returncode == 0, agreement.stderr
    result = json.loads(agreement.stdout)
    assert result["samples"] == 30 and result["firings"] > 0
    assert result["winner_agreement"] > 0.9 and result["reward_pearson_r"] > 0.9
    assert max(v["policy_max"] for v in result["policy"].values()) < 0.05


def test_a_bad_blob_and_a_missing_source_are_named():
    bad = subprocess.run([sys.executable, "-m", "aec_events.cli", "firmware", "export", "no-such-policy", "/tmp/x"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "no-such-policy" in bad.stderr
