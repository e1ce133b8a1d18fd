"""The report (``aec-events report``): the orientation of a basis against the emulator's camera
offset, the figures and the page of a tiny real run and a tiny sweep, the page in a real
browser."""

import base64
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from aec_events.cli import main
from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer
from aec_events.geometry import PRINCIPAL_POINT, vergence_for_depth
from aec_events.input_vectors import input_vectors
from aec_events.metrics import evaluate
from aec_events.policy_file import load_policy, save_policy
from aec_events.report import (ReportError, basis_components, change_markers, component_orientations,
                               offset_schedule, orientation_differences, resolved_config, sweep_series,
                               varying_keys)
from emulator import Gaze, Scene, eye_poses, render_window

RUN_PNGS = ("fig03-bases", "fig05-06-orientations", "fig07-policies", "fig08-rmse", "fig09-actions",
            "fig10-anaglyphs")


def grating(angle_deg, size=10, period_px=5.0, phase=0.3):
    """A sinusoidal grating whose wave vector points ``angle_deg`` from x (right) towards y (down)."""
    y, x = np.mgrid[:size, :size].astype(float)
    a = np.radians(angle_deg)
    return np.cos(2 * np.pi * (x * np.cos(a) + y * np.sin(a)) / period_px + phase)


def test_the_orientation_of_a_grating_and_of_noise():
    angles = np.arange(-85.0, 90.0, 12.5)
    theta, coherence = component_orientations(np.stack([grating(a) for a in angles]))
    assert np.abs((theta - angles + 90) % 180 - 90).max() < 1.0
    assert coherence.min() > 0.7
    _, noise = component_orientations(np.random.default_rng(0).normal(size=(200, 10, 10)))
    assert np.median(noise) < 0.3  # unoriented: left out of the histograms


@pytest.mark.parametrize("cyclovergence_deg, expected_deg", [(0.0, 10.0), (-10.0, 0.0)])
def test_left_minus_right_is_the_camera_offset_the_torsion_leaves(cyclovergence_deg, expected_deg):
    # the emulator's eyes see a grating plane, the right camera rolled by o = +10 deg; a "basis"
    # made of the input vectors of its windows has left - right orientations of o without
    # torsion control and 0 once cyclovergence cancels o
    size = 801
    v, u = np.mgrid[:size, :size].astype(float)
    texture = (0.5 + 0.4 * np.cos(2 * np.pi * (u * np.cos(0.5) + v * np.sin(0.5)) / 9.0)).astype(np.float32)
    depth = 3.0
    scene = Scene(texture, depth, depth / 114.5, origin_u=size / 2, origin_v=size / 2)
    (R_l, c_l), (R_r, c_r) = eye_poses(Gaze(0.0, 0.0, float(vergence_for_depth(depth))), 0.0,
                                       cyclovergence_deg, offset_deg=10.0)
    left = render_window(scene, R_l, c_l, PRINCIPAL_POINT)
    right = render_window(scene, R_r, c_r, PRINCIPAL_POINT)
    x = input_vectors(left, left, right, right)["fine"]            # (100 patches, 400)
    bases = np.stack([x.T, x.T], 1)                                # (400, 2, 100)
    d = orientation_differences(basis_components(bases))
    assert len(d["left - right"]["deg"]) > 0.9 * d["left - right"]["pairs"]
    assert abs(np.median(d["left - right"]["deg"]) - expected_deg) < 1.0
    assert np.abs(d["pre - post"]["deg"]).max() < 1e-6


def test_series_of_a_sweep_and_changes_of_a_run():
    configs = [{"seed": s, "motor_noise_deg": n, "offset_deg": o, "threads": t}
               for s, n, o, t in ((0, 0.0, 0.0, 1), (1, 0.0, 0.0, 2), (0, 1.0, 15.0, 1))]
    assert varying_keys(configs) == ["offset_deg"]
    # a config of an older release, without the fields added since, is the same setting
    now = TrainConfig(seed=1).to_dict()
    older = {k: v for k, v in TrainConfig(seed=0).to_dict().items() if k not in ("inbox_mb", "encoder", "baseline_mm")}
    assert varying_keys([resolved_config(older), resolved_config(now)]) == []
    assert resolved_config({"not": "ours"}) == {"not": "ours"}
    assert change_markers({"offset_change": [5000, 10.0], "baseline_change": None}) == [(5000, "offset changed to 10 deg")]
    assert offset_schedule({"offset_deg": 15.0, "offset_change": [5000, 0.0]}) == [(0, 15.0), (5000, 0.0)]
    # a change takes effect at the first fixation that starts at or after its iteration
    assert change_markers({"baseline_change": [5005, 80.0]}) == [(5010, "baseline changed to 80 mm")]
    with pytest.raises(ReportError, match="offset_change"):
        change_markers({"offset_change": 5000})


def tiny_run(path, evaluated=True, **changes):
    """A real run dir as ``train`` leaves it, of a tiny frames run (eval.json on a coarse grid)."""
    config = TrainConfig(**{**dict(input="frames", iterations=100, n_subspaces=16, threads=1, seed=0,
                                   snapshots=6, offset_deg=10.0), **changes})
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
    trainer = EmbeddedTrainer(config)
    trainer.train(out_dir=path, progress=False)
    save_policy(trainer, path / "policy.pt")
    if evaluated:
        (path / "eval.json").write_text(json.dumps(evaluate(load_policy(path / "policy.pt"), n=11)))
    return path


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    tiny_run(root / "noise0-seed0")
    tiny_run(root / "noise0-seed1", seed=1)
    tiny_run(root / "noise1-seed0", evaluated=False, motor_noise_deg=1.0)
    (root / "not-started").mkdir()  # a run not started yet: a config, no policy
    (root / "not-started" / "config.json").write_text((root / "noise0-seed0" / "config.json").read_text())
    (root / "notes").mkdir()  # not a run
    return root


@pytest.fixture(scope="module")
def run_report(sweep, tmp_path_factory):
    run = tmp_path_factory.mktemp("run") / "o10"
    shutil.copytree(sweep / "noise0-seed0", run)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "offset_change": [50, 0.0]}))
    out = run / "report"
    assert main(["report", str(run), "--grid", "11"]) == 0
    return run, out


def png_pixels(path):
    import matplotlib.image
    return matplotlib.image.imread(path)[..., :3]


def assert_self_contained(page: str, images: int):
    assert not re.search(r"""(src|href)\s*=\s*['"]?\s*(https?:|//)""", page, re.I)
    assert "<link" not in page and "<script" not in page and "url(" not in page
    sources = re.findall(r"src='([^']*)'", page)
    assert len(sources) == images
    for src in sources:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_run_report_has_every_figure_of_a_run(run_report):
    run, out = run_report
    page = (out / "index.html").read_text()
    for stem in RUN_PNGS:
        pixels = png_pixels(out / f"{stem}.png")
        assert pixels.shape[0] > 300 and pixels.std() > 0.05, stem
    assert "not shown" not in page
    assert_self_contained(page, len(RUN_PNGS))
    assert page.count(f"{run} (seed 0, offset +10 deg, input frames, encoder dense, 100 iterations)") >= len(RUN_PNGS)
    assert "offset changed to 0 deg at iteration 50" in page  # the config's change, marked in Fig. 8


def test_a_run_without_a_checkpoint_says_why_its_bases_are_not_shown(run_report, tmp_path):
    # a run of a recording, with its policy file only: no bases, anaglyphs of the recording's events
    run, _ = run_report
    shutil.copy(run / "policy.pt", tmp_path / "policy.pt")
    recording = Path(__file__).resolve().parents[1] / "recordings" / "emulator_o10.mcap"
    config = json.loads((run / "config.json").read_text())
    (tmp_path / "config.json").write_text(json.dumps({**config, "recording": str(recording), "input": "events",
                                                          "offset_change": None}))
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "r"), "--grid", "11"]) == 0
    page = (tmp_path / "r" / "index.html").read_text()
    assert page.count("not shown: the run has no checkpoint.pt") == 2
    assert not (tmp_path / "r" / "fig03-bases.png").exists() and (tmp_path / "r" / "fig08-rmse.png").is_file()
    assert "evaluated here on a 11^3 grid" in page
    assert "event counts of the first saccades of the recording" in page
    assert png_pixels(tmp_path / "r" / "fig10-anaglyphs.png").std() > 0.05


def test_a_sweep_report_puts_its_runs_against_motor_noise(sweep, tmp_path):
    assert main(["report", str(sweep), "--out", str(tmp_path), "--grid", "11"]) == 0
    page = (tmp_path / "index.html").read_text()
    for stem in ("fig11-noise-rmse", "fig12-noise-fit"):
        assert png_pixels(tmp_path / f"{stem}.png").std() > 0.05
    assert_self_contained(page, 2)
    # over the seeds: the head, motor noise 0 (seeds 0 and 1) and 1 (seed 0); then the runs: the
    # head, the three runs and the one not started
    assert page.count("<tr>") == (1 + 2) + (1 + 4)
    assert "Over the seeds" in page and "<td>2 of 2</td>" in page and "<td>1 of 1</td>" in page
    assert "not-started" in page and "notes" not in page
    assert "evaluated here on a 11^3 grid" in page and "eval.json" in page
    from aec_events.report import load_run
    series = sweep_series([load_run(sweep / name, grid=11) for name in ("noise0-seed0", "noise0-seed1", "noise1-seed0")])
    assert list(series) == ["all runs"] and {x: len(rows) for x, rows in series["all runs"].items()} == {0.0: 2, 1.0: 1}


def test_bad_sources_are_named(tmp_path, capsys):
    assert main(["report", str(tmp_path / "absent")]) == 2
    assert "absent" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "neither a run dir" in capsys.readouterr().err


def browser():
    return next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


def test_the_page_renders_in_a_browser(request, tmp_path):
    # a person looks at this page: a real browser renders it, offline, and its picture is not blank
    exe = browser()
    if exe is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed (.ci/run installs it)")
        pytest.skip("no chromium on this machine (apt-get install chromium)")
    _, out = request.getfixturevalue("run_report")  # only once there is a browser
    shot = tmp_path / "page.png"
    done = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                           f"--user-data-dir={tmp_path / 'profile'}", "--host-resolver-rules=MAP * ~NOTFOUND",
                           "--enable-logging=stderr", "--v=0", "--window-size=1280,4000",
                           f"--screenshot={shot}", (out / "index.html").as_uri()],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not re.search(r"CONSOLE|Uncaught|Failed to load|net::ERR", done.stderr), done.stderr[-2000:]
    pixels = png_pixels(shot)
    assert pixels.shape[:2] == (4000, 1280)
    rgb = np.round(pixels * 255).astype(np.int64).reshape(-1, 3)
    colours = np.unique((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2])
    assert len(colours) > 2000 and pixels.std() > 0.1  # figures, not a blank or broken page
