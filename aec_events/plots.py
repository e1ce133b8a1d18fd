"""Pictures of a policy: the learned laws against Listing's law (after the paper's Fig. 7), the
RMSE over training and the vergence visited."""

from __future__ import annotations

import numpy as np

from .config import change_starts
from .geometry import listing_l2
from .metrics import PAN_RANGE, TILT_RANGE, VERGENCE_RANGE, rmse_history
from .policy_file import Policy


def _policy_panels(fig, ax_map, ax_sections, x, tilt, learned, law, name, law_name, xlabel,
                   ylabel, spread) -> None:
    """A contour map of a learned policy (mean over its ignored input) against the law, and
    sections at five tilts with the spread over the ignored input as a band."""
    levels = np.arange(-4, 4.01, 0.4)
    cf = ax_map.contourf(x, tilt, learned.mean(-1).T, levels=levels, cmap="RdBu_r", extend="both")
    ax_map.contour(x, tilt, law.T, levels=levels, colors="k", linewidths=0.6)
    fig.colorbar(cf, ax=ax_map, label="deg")
    ax_map.set(title=f"{name}\nlearned (colour), {law_name} (lines)", xlabel=xlabel, ylabel="tilt T (deg)")
    for t in (-20, -10, 0, 10, 20):
        k = np.argmin(np.abs(tilt - t))
        mean, sd = learned[:, k].mean(-1), learned[:, k].std(-1)
        line, = ax_sections.plot(x, mean, label=f"T={t:+d}")
        ax_sections.fill_between(x, mean - sd, mean + sd, color=line.get_color(), alpha=0.2)
        ax_sections.plot(x, law[:, k], "--", color=line.get_color())
    ax_sections.set(title=f"{name.split(' ')[0]} at five tilts\ndashed: {law_name}; band: sd over {spread}",
                    xlabel=xlabel, ylabel=ylabel)
    ax_sections.legend(fontsize=8)


def plot_policies(policy: Policy, path, n: int = 41, title: str | None = None) -> None:
    """Draw ``policies_figure`` to a PNG."""
    import matplotlib.pyplot as plt
    fig = policies_figure(policy, n, title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def policies_figure(policy: Policy, n: int = 41, title: str | None = None):
    """Learned policies against Listing's law (after the paper's Fig. 7), the RMSE over
    training and the vergence visited, under a title (the run's setting, after ``title``)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    o = policy.offset_deg
    pan = np.linspace(*PAN_RANGE, n)
    tilt = np.linspace(*TILT_RANGE, n)
    verg = np.linspace(*VERGENCE_RANGE, n)
    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5), layout="constrained")
    cfg = policy.config
    source = "events from a recording" if cfg.get("recording") else cfg.get("input", "?")
    starts = change_starts(policy.run_config)
    knocked = (f" (from {cfg.get('offset_deg', 0.0):+g} at {starts['offset_change']})"
               if "offset_change" in starts else "")
    setting = (f"{source}, offset {o:+g} deg{knocked}, seed {cfg.get('seed', '?')}, "
               f"{cfg.get('iterations', '?')} iterations")
    fig.suptitle(f"{title}: {setting}" if title else setting, fontsize=13)
    # Cycloversion over pan x tilt, mean and spread over vergence.
    PP, TT, VV = np.meshgrid(pan, tilt, np.linspace(*VERGENCE_RANGE, 10), indexing="ij")
    cs = policy.cycloversion(PP, TT, VV)
    cs_l2, _ = listing_l2(PP[..., 0], TT[..., 0], 0)
    held = {n: "" if policy.learned(n) else " (held at zero)" for n in ("cycloversion", "cyclovergence")}
    _policy_panels(fig, axes[0, 0], axes[0, 1], pan, tilt, cs, cs_l2, "cycloversion" + held["cycloversion"], "Listing",
                   "pan P (deg)", "Cs (deg)", "vergence")
    # Cyclovergence over vergence x tilt (offset added back), spread over pan.
    VV, TT, PP = np.meshgrid(verg, tilt, np.linspace(*PAN_RANGE, 10), indexing="ij")
    cg = policy.cyclovergence(PP, TT, VV) + o
    _, cg_l2 = listing_l2(0, TT[..., 0], VV[..., 0], 0)
    _policy_panels(fig, axes[1, 0], axes[1, 1], verg, tilt, cg, cg_l2,
                   f"cyclovergence + offset ({o:+g} deg){held['cyclovergence']}", "L2", "vergence V (deg)", "Cg + o (deg)", "pan")
    hist = rmse_history(policy)
    ax = axes[0, 2]
    if hist["iteration"]:
        ax.plot(hist["iteration"], hist["cycloversion"], label="cycloversion")
        ax.plot(hist["iteration"], hist["cyclovergence"], label="cyclovergence")
        ax.set_yscale("log")
        ax.axhline(0.5, color="k", ls=":", lw=0.8)
        for name, start in starts.items():
            ax.axvline(start, color="tab:red", lw=0.8, label=f"{name.replace('_', ' ')} at {start}")
        ax.legend()
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x else "0"))
    ax.set(title="RMSE to L2 during training (21^3 grid)", xlabel="iteration", ylabel="deg")
    ax = axes[1, 2]
    visited = np.asarray(policy.visited_states)
    if len(visited):
        ax.hist(visited[:, 2], bins=40, color="grey")
        ax.axvspan(*VERGENCE_RANGE, color="tab:blue", alpha=0.1, label="evaluation grid")
        ax.legend()
    ax.set(title="vergence visited in training", xlabel="V (deg)", ylabel="fixations")
    return fig
