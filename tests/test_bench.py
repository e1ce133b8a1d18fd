"""``aec-events bench encoders``: the structure of its result and that it counts work. Speed is
measured by the bench, never asserted here."""

import json

import pytest
import torch

from aec_events.bench import BENCH_ENCODERS, GassomWork, bench_encoders, crossing, update_macs
from aec_events.gassom import Gassom, GassomParams


@pytest.fixture(scope="module")
def result():
    return bench_encoders(fixations=2, n_subspaces=16, factors=(2.0, 1.0, 0.7))


def test_the_encoders_bench_reports_latency_and_work_of_each_encoder(result):
    assert set(result["encoders"]) == set(BENCH_ENCODERS)
    assert result["events_per_fixation"] > 0 and result["samples_per_fixation"] > 0
    for name, e in result["encoders"].items():
        assert 0 < e["ms_p50"] <= e["ms_p90"], name
        assert e["vectors_per_fixation"] > 0, name
        assert set(e["stage_ms_p50"]) == {"encode", "gassom"}, name
    dense, event, firmware = (result["encoders"][n] for n in BENCH_ENCODERS)
    # every fixation's vectors are coded and learned from: samples x 2 scales x 100 patches
    assert dense["vectors_per_fixation"] == result["samples_per_fixation"] * 200
    for macs in (dense["gassom_macs_per_fixation"], event["gassom_macs_per_fixation"]):
        assert macs["projection"] > 0 and macs["update"] > 0
        assert macs["total"] == macs["projection"] + macs["filter"] + macs["update"]
    assert event["firings_per_fixation"] > 0 and event["gassom_macs_per_firing"] > 0
    assert firmware["firings_per_fixation"] > 0
    assert {"mac", "add", "compare", "table_read"} <= set(firmware["ops_per_fixation"])
    assert all(v > 0 for v in firmware["ops_per_fixation"].values() if v)
    assert "saturated" not in firmware["ops_per_fixation"]   # an event count, not an operation


def test_the_encoders_bench_sweeps_the_event_rate_and_fits_each_encoder(result):
    sweep = result["sweep"]
    assert [level["factor"] for level in sweep] == [2.0, 1.0, 0.7]   # quiet to busy
    assert all(level["fixations"] == 2 for level in sweep)
    # a higher contrast threshold sees fewer events in the same scenes
    assert sweep[0]["events_per_fixation"] < sweep[-1]["events_per_fixation"]
    assert set(result["fits"]) == set(BENCH_ENCODERS)
    assert set(result["crossing"]) == {"event", "firmware"}
    assert "event vs dense" in result["table"] and "ms p50" in result["table"]
    json.dumps({k: v for k, v in result.items() if k != "table"})   # --json prints it


def test_the_crossing_of_two_fits():
    event = {"a_ms": 1.0, "b_ms_per_event": 2e-3}
    dense = {"a_ms": 11.0, "b_ms_per_event": 1e-3}
    c = crossing(event, dense, 0, 20_000)
    assert c["events"] == pytest.approx(10_000) and c["in_range"] and c["event_faster"] == "below"
    c = crossing(event, dense, 20_000, 40_000)
    assert not c["in_range"] and c["event_faster_in_range"] is False


def test_the_update_is_counted_in_the_regime_learn_takes():
    g = Gassom(GassomParams(n_subspaces=100, dim=400), seed=0)
    work = GassomWork({"fine": g})
    x = torch.nn.functional.normalize(torch.randn(10, 400), dim=-1)
    g.step(x[:, None])                                    # early: the dense products
    assert work.vectors == 10 and work.macs["projection"] == 10 * 400 * 200
    assert work.macs["update"] == 10 * 100 * 801 + 11 * 400 * 100
    late = Gassom(GassomParams(n_subspaces=900, dim=400), seed=0)
    late.t = 10 ** 6        # late: a winner's neighbourhood is its 3 x 3 cells, clipped at the edges
    winners = torch.tensor([0, 0, 55])                    # a corner twice (4 cells), row 1 col 25 (9)
    assert update_macs(late, winners) == 2 * 17 * 400 + 3 * 17 + 8 * 400 * 13
