"""The picture of a policy: every title and label inside the figure, none over another."""

import numpy as np
import torch

from aec_events.config import TrainConfig
from aec_events.plots import plot_policies, policies_figure
from aec_events.policy import TorsionNet, parameters_vector
from aec_events.policy_file import Policy


def a_policy(**config) -> Policy:
    g = torch.Generator().manual_seed(0)
    nets = [TorsionNet(generator=g) for _ in range(2)]
    vectors = torch.stack([parameters_vector(nets[0])] * 4)
    snapshots = {"iteration": [5_000, 10_000, 15_000, 20_000], "cycloversion": vectors,
                 "cyclovergence": vectors}
    visited = np.random.default_rng(0).uniform([-20, -20, 3], [20, 20, 15], (200, 3))
    return Policy(*nets, TrainConfig(**config).to_dict(), visited, snapshots)


def test_no_title_or_label_is_cut_or_covers_another(tmp_path):
    for policy, title in ((a_policy(offset_deg=-15.0), "events-o-15-seed0"),
                          (a_policy(recording="r.mcap", learn="cyclovergence", offset_deg=10.0), None)):
        fig = policies_figure(policy, n=9, title=title)
        renderer = fig.canvas.get_renderer()
        fig.canvas.draw()
        box = fig.bbox
        titles = [fig._suptitle] + [ax.title for ax in fig.axes if ax.get_title()]
        texts = titles + [t for ax in fig.axes for t in (ax.xaxis.label, ax.yaxis.label) if t.get_text()]
        assert len(titles) == 7
        for text in texts:
            extent = text.get_window_extent(renderer)
            assert (extent.x0 >= box.x0 and extent.x1 <= box.x1 and extent.y0 >= box.y0
                    and extent.y1 <= box.y1), text.get_text()
        extents = [t.get_window_extent(renderer) for t in titles]
        for i, a in enumerate(extents):
            assert not any(a.overlaps(b) for b in extents[i + 1:]), titles[i].get_text()
        assert ("held at zero" in fig.axes[0].get_title()) == (title is None)
    plot_policies(policy, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 10_000
