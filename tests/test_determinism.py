"""Same seed, same run, bit for bit: a run interrupted and resumed equals the uninterrupted one
(the lock-step distributed runner's equality is in test_nodes, the replayed run's in
test_recording)."""

import numpy as np
import torch

from aec_events.checkpoint import read_checkpoint, state_differences
from aec_events.config import TrainConfig
from aec_events.embedded import EmbeddedTrainer


def test_state_differences_names_every_difference_and_nothing_else():
    a = {"x": torch.zeros(3), "y": [1, np.arange(2)], "wall_seconds": 1.0, "z": {"k": "s"}}
    b = {"x": torch.zeros(3), "y": [1, np.arange(2)], "wall_seconds": 2.0, "z": {"k": "s"}}
    assert state_differences(a, b) == []
    b["x"] = torch.tensor([0.0, 0.0, 1e-30])
    b["y"] = [1, np.arange(3)]
    b["z"] = {"k": "t", "extra": 0}
    assert state_differences(a, b) == ["/x", "/y[1]", "/z/extra (in one only)", "/z/k"]
    assert state_differences({"x": torch.zeros(2)}, {"x": torch.zeros(2, dtype=torch.float64)}) == ["/x"]


def test_an_interrupted_run_resumed_equals_the_uninterrupted_one(tmp_path):
    config = TrainConfig(iterations=60, n_subspaces=16, threads=1, seed=5, snapshots=6, input="events")
    whole = EmbeddedTrainer(config)
    whole.train(out_dir=tmp_path / "whole", progress=False)
    cut = EmbeddedTrainer(config)
    while cut.iteration < 30:          # as far as a checkpoint, then the process is gone
        cut.run_fixation()
    cut.source.close()
    cut.save(tmp_path / "cut" / "checkpoint.pt")
    resumed = EmbeddedTrainer.resume(tmp_path / "cut" / "checkpoint.pt")
    resumed.train(out_dir=tmp_path / "cut", progress=False)
    assert state_differences(read_checkpoint(tmp_path / "whole" / "checkpoint.pt"),
                             read_checkpoint(tmp_path / "cut" / "checkpoint.pt")) == []
    other = EmbeddedTrainer(TrainConfig(**{**config.to_dict(), "seed": 6}))
    other.train(out_dir=tmp_path / "other", progress=False)
    assert "/actors/cyclovergence/average" in state_differences(
        read_checkpoint(tmp_path / "whole" / "checkpoint.pt"), read_checkpoint(tmp_path / "other" / "checkpoint.pt"))


def test_world_seed_gives_the_world_of_one_seed_to_the_learner_of_another():
    from aec_events.build import build_controller, build_encoder, build_eyes

    def world(config):   # the first scenes' saccade targets and gazes, and their textures
        head, eyes = build_eyes(config)
        fixations = [eyes.schedule.next_fixation() for _ in range(12)]
        return [(f.target_m.tolist(), f.post_actual.as_array().tolist(), f.scene_changed) for f in fixations]

    def learner(config):  # the GASSOMs' and the policies' initial parameters
        encoder, controller = build_encoder(config), build_controller(config)
        return [g.state_dict() for g in encoder.gassoms.values()], controller.state_dict()

    base = dict(iterations=20, n_subspaces=16, threads=1)
    seed0, seed1 = TrainConfig(**base, seed=0), TrainConfig(**base, seed=1)
    swapped = TrainConfig(**base, seed=1, world_seed=0)
    assert world(swapped) == world(seed0) != world(seed1)
    assert state_differences(learner(swapped), learner(seed1)) == []
    assert state_differences(learner(swapped), learner(seed0)) != []
    # the default is the run seed's own world
    assert world(TrainConfig(**base, seed=1, world_seed=1)) == world(seed1)
    assert TrainConfig.from_dict(swapped.to_dict()).world_seed == 0
