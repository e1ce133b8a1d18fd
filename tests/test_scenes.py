"""The scene check: per texture, the events the learner sees; sparse scenes are named."""

import cv2
import numpy as np
import pytest

from aec_events.cli import main
from aec_events.config import TrainConfig
from aec_events.events import EVENT_DTYPE
from aec_events.scenes import SPARSE_EVENTS_PER_EYE, WINDOW_PX, check_scenes, foveal_counts
from emulator import TextureError, load_named_textures


def test_foveal_counts_count_the_window_and_its_empty_cells():
    events = np.zeros(4, EVENT_DTYPE)
    centre = (100.0, 80.0)
    x0, y0 = int(centre[0] - WINDOW_PX / 2), int(centre[1] - WINDOW_PX / 2)
    events["x"] = [x0, x0 + 5, x0 + 15, x0 + WINDOW_PX]      # the last is just outside
    events["y"] = [y0, y0 + 5, y0, y0]
    n, empty = foveal_counts(events, centre)
    assert n == 3
    assert empty == pytest.approx(1 - 2 / (WINDOW_PX // 10) ** 2)  # two cells of 121 saw events


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scenes")
    rng = np.random.default_rng(0)
    cv2.imwrite(str(folder / "grey.png"), np.full((256, 256), 128, np.uint8))   # nothing to see
    noise = cv2.GaussianBlur(rng.random((256, 256)).astype(np.float32), (0, 0), 1.5)
    cv2.imwrite(str(folder / "noise.png"), np.round(255 * (noise - noise.min()) / np.ptp(noise)).astype(np.uint8))
    return folder


def test_a_flat_scene_is_sparse_and_a_textured_one_is_not(folder):
    checks = {c.name: c for c in check_scenes(TrainConfig(textures=str(folder), seed=1), fixations=2)}
    assert set(checks) == {"grey", "noise"}
    assert checks["grey"].sparse and checks["grey"].events_per_eye < 0.1 * SPARSE_EVENTS_PER_EYE
    assert not checks["noise"].sparse and checks["noise"].empty_cells < 0.05
    again = check_scenes(TrainConfig(textures=str(folder), seed=1), fixations=2)
    assert [c.events_per_eye for c in again] == [c.events_per_eye for c in checks.values()]  # seeded


def test_train_warns_of_a_sparse_scene_and_scenes_prints_the_table(folder, tmp_path, capsys):
    assert main(["scenes", "--textures", str(folder), "--fixations", "1", "--no-progress",
                 "--json", str(tmp_path / "scenes.json")]) == 0
    out = capsys.readouterr().out
    assert "| grey |" in out and "too sparse" in out.split("| grey |")[1].split("\n")[0]
    assert main(["train", "--textures", str(folder), "--iterations", "10", "--subspaces", "16",
                 "--threads", "1", "--no-progress", "--out", str(tmp_path / "run")]) == 0
    err = capsys.readouterr().err
    assert "warning: scene 'grey'" in err and "scene 'noise'" not in err


def test_an_unreadable_file_in_a_texture_folder_is_named(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((8, 8), np.uint8))
    (tmp_path / "b.png").write_bytes(b"not a png")
    with pytest.raises(TextureError, match="b.png: not a readable image"):
        load_named_textures(tmp_path)
