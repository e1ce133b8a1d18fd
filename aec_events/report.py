"""The report of a run or a sweep: the paper's figures that apply to it (Figs. 3, 5-12) as PNGs
and one self-contained HTML page (docs/report.md).

A run dir holds ``config.json`` with ``checkpoint.pt`` (the whole training state: GASSOMs,
policies, history) and/or ``policy.pt`` (the policies and the history), possibly ``eval.json``;
a sweep dir holds run dirs as its immediate subfolders. The figures' data are pure functions of
what those files hold; the evaluation is metrics' (``evaluate``, ``rmse_history``), the policy
figure plots' (``policies_figure``) and the anaglyphs alignment's (``draw_anaglyph``,
``plot_anaglyphs``). A figure that does not apply is left out with a line saying why.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
from pathlib import Path

import numpy as np

from .checkpoint import CheckpointError, read_checkpoint
from .config import ConfigError, TrainConfig, change_starts
from .controller import POLICIES
from .geometry import PRINCIPAL_POINT, listing_l2
from .input_vectors import PATCH_PX, SCALES
from .metrics import FIT_TERMS, OVER_SEEDS, evaluate, evaluation_grid, over_seeds, rmse_history
from .policy_file import Policy, _net, load_policy, net_means, policy_path
from .pretrained import bars_met

RUN_FILES = ("checkpoint.pt", "policy.pt")
PARTS = ("left pre", "left post", "right pre", "right post")  # input_vectors' order, Eq. 2
L_PRE, L_POST, R_PRE, R_POST = range(4)
BASIS_GRID = 8          # subspaces shown per map axis (evenly spaced over the map)
SPECTRUM_PX = 32        # a component's power spectrum is taken zero-padded to this size
MIN_COHERENCE = 0.3     # a component counts as oriented from this coherence on
VIEW_PX = 220           # the emulated anaglyphs' view: twice the encoder's window
VIEW_FIXATIONS = 3      # anaglyph views: one in each of the schedule's first scenes
CHANGE_UNITS = {"offset_change": "deg", "baseline_change": "mm"}   # of config.CHANGES' values
SWEEP_X = "motor_noise_deg"
# fields that say how a run executes or which repeat it is: never a series of a sweep
NOT_A_SERIES = ("seed", SWEEP_X, "threads", "sensor_worker", "prefetch_fixations", "checkpoint_every")


class ReportError(ValueError):
    pass


# --- what a directory holds ---------------------------------------------------------------------
@dataclasses.dataclass
class Run:
    """A run's files: its config (config.json, else the policy's), its policies, its GASSOMs
    (None without a checkpoint) and its evaluation (eval.json when it is not older than the
    policy file, else ``evaluate``'s on a ``grid`` per axis)."""
    path: Path
    config: dict
    policy: Policy | None
    gassoms: dict | None
    evaluation: dict | None
    evaluation_source: str
    iterations_done: int | None


def has_run_files(path: Path) -> bool:
    return path.is_dir() and any((path / name).is_file() for name in RUN_FILES)


def sweep_members(path: Path) -> list[Path]:
    """The immediate subfolders of ``path`` that are run dirs (config.json or a policy file)."""
    return sorted(d for d in path.iterdir() if d.is_dir()
                  and ((d / "config.json").is_file() or has_run_files(d)))


def load_run(source, grid: int = 100) -> Run:
    """A run dir, or a policy or checkpoint file (a path or a shipped name)."""
    source_path = Path(source)
    if source_path.is_dir():
        if not has_run_files(source_path):
            raise ReportError(f"{source_path}: no checkpoint.pt or policy.pt (yet)")
        checkpoint = source_path / "checkpoint.pt"
        policy_file = source_path / "policy.pt" if (source_path / "policy.pt").is_file() else checkpoint
        config_file = source_path / "config.json"
    else:
        policy_file = checkpoint = policy_path(source)
        config_file = None
    state = read_checkpoint(checkpoint) if checkpoint.is_file() else None
    policy = load_policy(policy_file)
    config = dict(policy.config)
    if config_file is not None and config_file.is_file():
        try:
            config.update(json.loads(config_file.read_text()))
        except json.JSONDecodeError as exc:
            raise ReportError(f"{config_file}: not JSON ({exc})") from None
    config = resolved_config(config)
    evaluation = read_evaluation(source_path / "eval.json", policy_file) if config_file is not None else None
    how = "eval.json"
    if evaluation is None:
        evaluation, how = evaluate(policy, n=grid), f"evaluated here on a {grid}^3 grid"
    done = int(state["iteration"]) if state and "iteration" in state else policy.train_stats.get("iterations")
    return Run(source_path if source_path.exists() else policy_file, config, policy,
               state.get("gassoms") if state else None, evaluation, how, done)


def resolved_config(config: dict) -> dict:
    """A run's config with the fields a file of an older release lacks at the values its run
    had (``TrainConfig.from_dict``), so that runs of two releases compare field by field; as
    it is when it is no config of ours."""
    try:
        return TrainConfig.from_dict(config).to_dict()
    except (ConfigError, TypeError, ValueError):
        return config


def read_evaluation(eval_file: Path, policy_file: Path) -> dict | None:
    """A run's eval.json where it is not older than its policy file and holds what the report
    reads; else None (evaluate anew)."""
    if not eval_file.is_file() or eval_file.stat().st_mtime < policy_file.stat().st_mtime:
        return None
    try:
        evaluation = json.loads(eval_file.read_text())
        numbers = [v for name in POLICIES for v in (evaluation[name]["rmse_deg"],
                   evaluation[name]["zero_torsion_rmse_deg"], *(evaluation[name]["fit"][t] for t in FIT_TERMS))]
    except (json.JSONDecodeError, KeyError, TypeError):
        return None
    return evaluation if all(isinstance(v, (int, float)) for v in numbers) else None


def run_label(run: Run) -> str:
    """Which run made a figure: path, seed, offset, input, encoder, iterations."""
    c = run.config
    done = "" if run.iterations_done in (None, c.get("iterations")) else f"{run.iterations_done} of "
    noise = c.get("motor_noise_deg") or 0
    return (f"{run.path} (seed {c.get('seed', '?')}, offset {float(c.get('offset_deg', 0)):+g} deg, "
            f"input {c.get('input', '?')}, encoder {c.get('encoder', 'dense')}, "
            f"{done}{c.get('iterations', '?')} iterations"
            + (f", motor noise {noise:g} deg" if noise else "")
            + (f", learns {c['learn']} only" if c.get("learn", "both") != "both" else "") + ")")


def _train_config(config: dict) -> TrainConfig:
    try:
        return TrainConfig.from_dict(config)
    except ConfigError as exc:
        raise ReportError(str(exc)) from None


def offset_schedule(config: dict) -> list[tuple[int, float]]:
    """(from iteration, camera offset o in deg) over training: the config's offset_deg, then
    its offset_change's value from where the change takes effect, if any."""
    c = _train_config(config)
    starts = change_starts(c)
    offsets = [(0, float(c.offset_deg))]
    if "offset_change" in starts:
        offsets.append((starts["offset_change"], float(c.offset_change[1])))
    return offsets


def change_markers(config: dict) -> list[tuple[int, str]]:
    """(iteration, label) of each change of the head during training the config names, at the
    iteration where it takes effect."""
    c = _train_config(config)
    return [(start, f"{name.removesuffix('_change')} changed to {getattr(c, name)[1]:g} {CHANGE_UNITS[name]}")
            for name, start in change_starts(c).items()]


# --- Figs. 3, 5, 6: the learned bases --------------------------------------------------------
def basis_components(bases) -> np.ndarray:
    """A GASSOM's bases (400, 2, N) as (N, 2, 4, 10, 10): per subspace and basis vector its
    parts [L pre, L post, R pre, R post] (Eq. 2) as 10 x 10 patches, rows downwards."""
    b = np.asarray(bases, dtype=np.float64)
    if b.ndim != 3 or b.shape[0] != len(PARTS) * PATCH_PX ** 2 or b.shape[1] != 2:
        raise ReportError(f"GASSOM bases must be ({len(PARTS) * PATCH_PX ** 2}, 2, N), got {b.shape}")
    return b.transpose(2, 1, 0).reshape(b.shape[2], 2, len(PARTS), PATCH_PX, PATCH_PX)


def map_subset(n_subspaces: int, per_axis: int = BASIS_GRID) -> np.ndarray:
    """Indices of ``per_axis``^2 subspaces evenly spaced over the square map (all of a smaller
    map), row by row, so the subset keeps the map's layout."""
    side = int(round(np.sqrt(n_subspaces)))
    cells = np.unique(np.round(np.linspace(0, side - 1, min(per_axis, side))).astype(int))
    return (cells[:, None] * side + cells[None, :]).ravel()


def basis_mosaic(components: np.ndarray, indices: np.ndarray, vector: int) -> np.ndarray:
    """One image of basis vector ``vector`` of the subspaces ``indices`` (a square number, map
    order): a 2 x 2 tile each, left | right across, pre over post, each scaled to its largest
    magnitude; NaN between tiles."""
    tiles = components[indices, vector]                                # (k, 4, 10, 10)
    tiles = tiles / np.maximum(np.abs(tiles).max(axis=(1, 2, 3), keepdims=True), 1e-12)
    side = int(round(np.sqrt(len(indices))))
    gap, tile = 1, 2 * PATCH_PX + 1
    quads = np.full((len(indices), tile, tile), np.nan)
    for part, (row, col) in zip((L_PRE, L_POST, R_PRE, R_POST), ((0, 0), (1, 0), (0, 1), (1, 1))):
        quads[:, row * (PATCH_PX + gap):row * (PATCH_PX + gap) + PATCH_PX,
              col * (PATCH_PX + gap):col * (PATCH_PX + gap) + PATCH_PX] = tiles[:, part]
    pad = 3
    padded = np.full((side, side, tile + pad, tile + pad), np.nan)
    padded[:, :, :tile, :tile] = quads.reshape(side, side, tile, tile)
    return padded.transpose(0, 2, 1, 3).reshape(side * (tile + pad), side * (tile + pad))[:-pad, :-pad]


def component_orientations(components: np.ndarray, spectrum_px: int = SPECTRUM_PX):
    """Orientation (deg, in [-90, 90)) and coherence (in [0, 1]) of 10 x 10 components (..., 10, 10).

    The orientation is that of the component's dominant spatial frequency (the normal to its
    stripes): the power-weighted circular mean of the doubled angles of its power spectrum
    (zero mean, zero-padded to ``spectrum_px``), halved. Angles run from image x (right) towards
    y (down), the right-hand sense about the optical axis (docs/conventions.md). The coherence
    is the length of that mean: 1 for a single orientation, 0 for none."""
    c = components - components.mean(axis=(-2, -1), keepdims=True)
    power = np.abs(np.fft.fft2(c, s=(spectrum_px, spectrum_px))) ** 2
    k = np.fft.fftfreq(spectrum_px)
    ky, kx = np.meshgrid(k, k, indexing="ij")
    doubled = np.exp(2j * np.arctan2(ky, kx))
    mean = (power * doubled).sum(axis=(-2, -1))
    total = power.sum(axis=(-2, -1))
    coherence = np.divide(np.abs(mean), total, out=np.zeros_like(total), where=total > 0)
    return wrap_deg(np.degrees(np.angle(mean) / 2)), coherence


def wrap_deg(angle_deg):
    """An orientation difference into [-90, 90)."""
    return (np.asarray(angle_deg) + 90.0) % 180.0 - 90.0


# the component pairs of each difference: left - right (pre and post), pre - post (left and right)
DIFFERENCES = {"left - right": ((L_PRE, R_PRE), (L_POST, R_POST)),
               "pre - post": ((L_PRE, L_POST), (R_PRE, R_POST))}


def orientation_differences(components: np.ndarray, min_coherence: float = MIN_COHERENCE) -> dict:
    """The orientation differences (deg) of every basis vector's component pairs
    (``DIFFERENCES``) where both components are oriented (coherence >= ``min_coherence``), and
    how many pairs there were. Without torsion control, left - right is the camera offset o."""
    theta, coherence = component_orientations(components)
    out = {}
    for name, pairs in DIFFERENCES.items():
        diff = np.stack([wrap_deg(theta[..., a] - theta[..., b]) for a, b in pairs], -1)
        oriented = np.stack([np.minimum(coherence[..., a], coherence[..., b]) >= min_coherence
                             for a, b in pairs], -1)
        out[name] = {"deg": diff[oriented], "pairs": int(diff.size)}
    out["median_coherence"] = float(np.median(coherence))
    return out


# --- Fig. 9: the torsion the policies command --------------------------------------------------
def torsion_actions(policy: Policy, iterations_per_fixation: int) -> dict:
    """The torsion means (deg) the policies command over training and at the end.

    Per snapshot: the averaged policy of that snapshot on the gaze states visited since the one
    before (``visited_states``: the commanded post-saccadic gaze of each fixation), or on the
    21^3 evaluation grid when the run kept none. At the end: the evaluated policy on all of
    them, beside L2's torsion at the same states."""
    visited = np.asarray(policy.visited_states, dtype=np.float64).reshape(-1, 3)
    states_of = "visited" if len(visited) else "grid"
    states = visited if len(visited) else evaluation_grid(21)
    cs_l2, cg_l2 = listing_l2(*states.T, policy.offset_deg)
    out = {"states": states_of, "iteration": [], "final": {"cycloversion": policy.cycloversion(*states.T),
                                                           "cyclovergence": policy.cyclovergence(*states.T)},
           "l2": {"cycloversion": cs_l2, "cyclovergence": cg_l2},
           "cycloversion": [], "cyclovergence": []}
    snaps = policy.snapshots or {}
    iterations = list(snaps.get("iteration", []))
    fixation_end = (np.arange(len(visited)) + 1) * iterations_per_fixation
    previous = 0
    for k, iteration in enumerate(iterations):
        shown = states if states_of == "grid" else visited[(fixation_end > previous) & (fixation_end <= iteration)]
        previous = iteration
        if not len(shown):
            continue
        out["iteration"].append(iteration)
        for name in POLICIES:
            if policy.learned(name):
                net = _net(snaps[name][k], (policy.anchors or {}).get(name, False))
                out[name].append(net_means(net, shown))
            else:
                out[name].append(np.zeros(len(shown)))
    return out


# --- Figs. 11, 12: a sweep -------------------------------------------------------------------
def varying_keys(configs: list[dict]) -> list[str]:
    """The config fields whose values differ between runs, but for the repeat (seed), the
    sweep's x (motor noise) and how runs execute."""
    keys = sorted(set().union(*configs)) if configs else []
    return [k for k in keys if k not in NOT_A_SERIES
            and len({json.dumps(c.get(k), sort_keys=True) for c in configs}) > 1]


def run_row(run: Run) -> dict:
    """A sweep table's row of a run: its setting and its evaluation's headline numbers."""
    c, e = run.config, run.evaluation
    row = {"run": run.path.name, "seed": c.get("seed"), "offset_deg": c.get("offset_deg"),
           SWEEP_X: c.get(SWEEP_X, 0.0), "input": c.get("input"), "encoder": c.get("encoder", "dense"),
           "iterations": run.iterations_done if run.iterations_done is not None else c.get("iterations"),
           "evaluation": run.evaluation_source}
    for name in POLICIES:
        row[f"{name}_rmse_deg"] = e[name]["rmse_deg"]
        row[f"{name}_zero_torsion_rmse_deg"] = e[name]["zero_torsion_rmse_deg"]
        row.update({f"{name}_{t}": e[name]["fit"][t] for t in FIT_TERMS})
    return row


def over_seeds_table(runs: list[Run]) -> str:
    """The runs over their seeds (``metrics.over_seeds``), per value of the fields that vary
    between them (motor noise included), as HTML; empty when no two runs differ by seed alone."""
    keys = varying_keys([r.config for r in runs])
    if len({float(r.config.get(SWEEP_X, 0.0) or 0.0) for r in runs}) > 1:
        keys.append(SWEEP_X)
    rows = []
    for run in runs:
        c, e = run.config, run.evaluation
        rows.append({"seed": c.get("seed"), **{k: _short(c.get(k)) for k in keys},
                     "status": "done" if run.iterations_done in (None, c.get("iterations")) else "unfinished",
                     "cs_rmse_deg": e["cycloversion"]["rmse_deg"], "cs_f": e["cycloversion"]["fit"]["f"],
                     "cg_rmse_deg": e["cyclovergence"]["rmse_deg"], "cg_f": e["cyclovergence"]["fit"]["f"],
                     "bars": "yes" if bars_met(run.path.name, e) else "no"})
    cells = over_seeds(rows, keys)
    if len(cells) == len(rows):
        return ""
    return f"<h2>{html.escape(OVER_SEEDS)}</h2>" + table_html(cells)


def sweep_series(runs: list[Run]) -> dict:
    """{series label: {motor noise: [rows]}}: one series per value of the varying keys."""
    keys = varying_keys([r.config for r in runs])
    series: dict = {}
    for run in runs:
        label = ", ".join(f"{k}={_short(run.config.get(k))}" for k in keys) or "all runs"
        series.setdefault(label, {}).setdefault(float(run.config.get(SWEEP_X, 0.0) or 0.0), []).append(run_row(run))
    return {label: dict(sorted(points.items())) for label, points in series.items()}


def _short(value) -> str:
    """A config value for a legend: a path by its name."""
    if isinstance(value, str) and "/" in value:
        return Path(value).name
    return value if isinstance(value, str) else json.dumps(value)


def series_statistics(points: dict, field: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, mean, sd over seeds) of one field of a series' rows."""
    values = [np.array([row[field] for row in rows], dtype=float) for rows in points.values()]
    return np.array(list(points)), np.array([v.mean() for v in values]), np.array([v.std() for v in values])


# --- figures -------------------------------------------------------------------------------
def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _iteration_axis(ax, markers) -> None:
    from matplotlib.ticker import FuncFormatter, MaxNLocator
    for iteration, label in markers:
        ax.axvline(iteration, color="tab:red", lw=1.2)
        ax.annotate(label, (iteration, 1), xycoords=("data", "axes fraction"), xytext=(3, -12),
                    textcoords="offset points", color="tab:red", fontsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k" if abs(x) >= 1000 else f"{x:g}"))
    ax.set_xlabel("iteration")


def bases_figure(gassoms: dict):
    """Fig. 3: basis vectors of both scales, first and second, of a subset of the map."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(SCALES), 2, figsize=(10, 10.5), layout="constrained", squeeze=False)
    cmap = plt.get_cmap("gray").with_extremes(bad="#b0c4de")
    for i, scale in enumerate(SCALES):
        components = basis_components(gassoms[scale]["bases"])
        indices = map_subset(len(components))
        for vector in (0, 1):
            ax = axes[i, vector]
            ax.imshow(basis_mosaic(components, indices, vector), cmap=cmap, vmin=-1, vmax=1,
                      interpolation="nearest")
            ax.set(xticks=[], yticks=[],
                   title=f"{scale}: {('first', 'second')[vector]} basis vectors, "
                   f"{len(indices)} of {len(components)} subspaces")
    fig.suptitle("each tile: left | right across, pre-saccadic over post-saccadic")
    return fig


def orientation_figure(differences: dict, offsets: list[tuple[int, float]]):
    """Figs. 5-6: histograms of the pre - post and left - right orientation differences, with
    the camera offset(s) ``offsets`` (``offset_schedule``)."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(SCALES), 2, figsize=(11, 7.5), layout="constrained", squeeze=False)
    bins = np.arange(-90, 90.1, 2.5) - 1.25  # a bin centred on 0
    for i, scale in enumerate(SCALES):
        for j, name in enumerate(("pre - post", "left - right")):
            ax, d = axes[i, j], differences[scale][name]
            ax.hist(d["deg"], bins=bins, color="tab:blue" if j else "tab:green")
            if len(d["deg"]):
                ax.axvline(np.median(d["deg"]), color="k", lw=1.2,
                           label=f"median {np.median(d['deg']):+.1f} deg")
            for k, (start, o) in enumerate(offsets if name == "left - right" else []):
                ax.axvline(o, color="tab:red", ls=("--", ":")[k % 2], lw=1.2,
                           label=f"camera offset o = {o:+g} deg" + (f" from iteration {start}" if start else ""))
            if not len(d["deg"]):
                ax.text(0.5, 0.5, "no pair with both components oriented", transform=ax.transAxes,
                        ha="center", color="grey")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8, loc="upper left")
            ax.set(title=f"{scale}: {name} ({len(d['deg'])} of {d['pairs']} pairs oriented)",
                   xlabel=f"orientation {name} (deg)", ylabel="component pairs", xlim=(-90, 90))
    return fig


def rmse_figure(history: dict, markers):
    """Fig. 8: RMSE to L2 of each policy over training, with the zero-torsion RMSE."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), layout="constrained")
    for name, colour in (("cycloversion", "tab:blue"), ("cyclovergence", "tab:orange")):
        ax.plot(history["iteration"], history[name], color=colour, marker=".", label=f"{name}")
        ax.axhline(history["zero_torsion_rmse_deg"][name], color=colour, ls="--", lw=1,
                   label=f"{name}, zero torsion")
    ax.set_yscale("log")
    ax.set(ylabel="RMSE to L2 (deg)", title="RMSE of the evaluated policy had training stopped there")
    ax.legend(fontsize=8)
    _iteration_axis(ax, markers)
    return fig


def actions_figure(actions: dict, offsets: list[tuple[int, float]], markers):
    """Fig. 9: the distribution of the commanded torsion over training (each column sums to
    one; its mean in red) and at the end, beside L2's at the same states; ``offsets``: the
    camera offset o from each iteration on (``offset_schedule``)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), layout="constrained", width_ratios=(3, 1), squeeze=False)
    for i, name in enumerate(POLICIES):
        values = actions[name]
        pooled = np.concatenate([actions["final"][name], actions["l2"][name], *values])
        lo, hi = np.percentile(pooled, [0.5, 99.5]) + np.array([-0.5, 0.5])
        edges = np.linspace(lo, hi, 41)
        ax = axes[i, 0]
        if values:
            density = np.stack([np.histogram(v, edges)[0] / len(v) for v in values], 1)
            its = np.asarray(actions["iteration"], dtype=float)
            left = np.concatenate([[0.0], its[:-1]])
            seen = density[density > 0]
            ax.pcolormesh(np.concatenate([left, its[-1:]]), edges, density, cmap="Greys", shading="flat",
                          vmin=0, vmax=np.percentile(seen, 99) if seen.size else 1.0)
            ax.plot(its - np.diff(np.concatenate([[0.0], its])) / 2, [v.mean() for v in values], color="tab:red",
                    label="mean")
        if name == "cyclovergence":  # -o over the iterations it held
            starts = [it for it, _ in offsets] + [max(actions["iteration"][-1:] + [offsets[-1][0]])]
            for k, (start, o) in enumerate(offsets):
                ax.hlines(-o, starts[k], starts[k + 1], color="k", ls="--", lw=1,
                          label="-o (camera offset)" if k == 0 else None)
        ax.legend(fontsize=8, loc="upper right")
        ax.set(ylabel=f"{name} command (deg)", ylim=(lo, hi), title=f"{name} commanded over training")
        _iteration_axis(ax, markers)
        ax = axes[i, 1]
        ax.hist(actions["final"][name], edges, orientation="horizontal", color="grey", label="learned")
        ax.hist(actions["l2"][name], edges, orientation="horizontal", histtype="step", color="k",
                label="L2" if name == "cyclovergence" else "Listing")
        ax.set(ylim=(lo, hi), xlabel="gaze states", title="evaluated policy")
        ax.legend(fontsize=8)
    return fig


def emulated_views(policy: Policy, fixations: int = VIEW_FIXATIONS, view_px: int = VIEW_PX) -> list[dict]:
    """Post-saccadic views of the run's emulated head (its schedule, seed, textures, motor noise
    and camera offset; intensity frames, whatever the input) at the fixation with the most
    torsion by L2 of each of the schedule's first ``fixations`` scenes, with zero torsion and
    with the learned one."""
    from emulator import render_window

    from .build import build_eyes
    # the head the final policy works with: after any change, and keeping it from then on
    run_config = policy.config_at()
    run_config = dataclasses.replace(run_config, input="frames", encoder="dense", recording=None,
                                     recording_window_s=None, gassom_from=None,
                                     offset_change=None, baseline_change=None)
    head, eyes = build_eyes(run_config)
    shown = [eyes.schedule.next_fixation() for _ in range(fixations * run_config.saccades_per_scene)]
    scene = np.cumsum([f.scene_changed for f in shown]) - 1
    gaze = np.array([f.post_commanded.as_array() for f in shown])
    cs_l2, cg_l2 = listing_l2(*gaze.T, 0.0)
    torsion = np.abs(cs_l2 - cg_l2 / 2) + np.abs(cs_l2 + cg_l2 / 2)  # of both eyes, by L2
    chosen = [np.flatnonzero(scene == k)[np.argmax(torsion[scene == k])] for k in range(scene[-1] + 1)]
    cs_l2, cg_l2 = listing_l2(*gaze.T, run_config.offset_deg)
    views = []
    for k in chosen:
        fixation, state = shown[k], gaze[k]
        cs, cg = float(policy.cycloversion(*state)), float(policy.cyclovergence(*state))
        pair = {}
        for label, torsion in (("zero torsion", (0.0, 0.0)), ("learned torsion", (cs, cg))):
            (R_l, c_l), (R_r, c_r) = head.poses(fixation.post_actual, *torsion)
            pair[label] = (render_window(fixation.scene, R_l, c_l, PRINCIPAL_POINT, view_px),
                           render_window(fixation.scene, R_r, c_r, PRINCIPAL_POINT, view_px))
        views.append({"state": state, "cycloversion": cs, "cyclovergence": cg, "views": pair,
                      "l2": (float(cs_l2[k]), float(cg_l2[k]))})
    return views


def anaglyph_figure(views: list[dict], offset_deg: float):
    """Fig. 10 for an emulated run: anaglyphs and |left - right|, zero torsion over learned."""
    from .alignment import draw_anaglyph
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2 * len(views), figsize=(4.2 * len(views), 5.6), squeeze=False)
    for j, view in enumerate(views):
        for i, (label, (left, right)) in enumerate(view["views"].items()):
            effective = offset_deg + (view["cyclovergence"] if i else 0.0)
            draw_anaglyph(axes[i, 2 * j], axes[i, 2 * j + 1], left, right,
                          f"{label}\nright - left rotation {effective:+.2f} deg")
        P, T, V = view["state"]
        axes[1, 2 * j].set_xlabel(f"P {P:.1f}, T {T:.1f}, V {V:.1f} deg\nCs {view['cycloversion']:+.2f} "
                                  f"(L2 {view['l2'][0]:+.2f})\nCg {view['cyclovergence']:+.2f} "
                                  f"(L2 {view['l2'][1]:+.2f})", fontsize=7)
    fig.suptitle(f"post-saccadic views ({VIEW_PX} px), red = left, cyan = right")
    fig.tight_layout()
    return fig


def noise_rmse_figure(series: dict):
    """Fig. 11: RMSE to L2 against motor noise, mean and sd over seeds, with zero torsion
    (dashed), one colour per series."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8 + 0.2 * len(series)), layout="constrained", squeeze=False)
    for ax, name in zip(axes[0], ("cyclovergence", "cycloversion")):
        first = name == "cyclovergence"  # the legend's entries, once
        for k, (label, points) in enumerate(series.items()):
            colour = f"C{k % 10}"
            x, mean, sd = series_statistics(points, f"{name}_rmse_deg")
            ax.errorbar(x, mean, sd, marker="o", capsize=3, color=colour, label=label if first else None)
            _, zero, _ = series_statistics(points, f"{name}_zero_torsion_rmse_deg")
            ax.plot(x, zero, ls="--", marker="_", ms=16, color=colour,
                    label="zero torsion (dashed)" if first and k == 0 else None)
        ax.set(xlabel="motor noise (deg)", ylabel="RMSE to L2 (deg)", title=name)
        ax.set_ylim(bottom=0)
    fig.legend(loc="outside lower center", fontsize=8)
    return fig


def noise_fit_figure(series: dict):
    """Fig. 12: the fit's a..f against motor noise, mean and sd over seeds, a panel per
    coefficient and policy, one colour per series; dotted: Listing's law."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(FIT_TERMS), figsize=(15, 5.8 + 0.2 * len(series)), layout="constrained",
                             squeeze=False, sharex=True)
    for row, name in enumerate(("cyclovergence", "cycloversion")):
        listing = {"f": 0.5 if name == "cyclovergence" else -0.5}
        for ax, t in zip(axes[row], FIT_TERMS):
            for k, (label, points) in enumerate(series.items()):
                x, mean, sd = series_statistics(points, f"{name}_{t}")
                ax.errorbar(x, mean, sd, marker="o", capsize=3, color=f"C{k % 10}",
                            label=label if row == 0 and t == FIT_TERMS[0] else None)
            ax.axhline(listing.get(t, 0.0), color="k", ls=":", lw=1)
            ax.set_title(f"{name}: {t}", fontsize=10)
            if row == 1:
                ax.set_xlabel("motor noise (deg)")
        axes[row, 0].set_ylabel("coefficient (rad)")
    fig.legend(loc="outside lower center", fontsize=8)
    return fig


# --- the page -------------------------------------------------------------------------------
@dataclasses.dataclass
class Figure:
    """One figure of the report: its PNG, or why it is left out."""
    number: str
    title: str
    caption: str = ""
    png: Path | None = None
    omitted: str | None = None


def save_figure(fig, path: Path) -> Path:
    plt = _pyplot()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _attempt(figures: list, number: str, title: str, out: Path, stem: str, build, caption) -> None:
    """Draw one figure (``build``: a matplotlib figure; ``caption``: text, or a function of no
    argument called after ``build``); one that cannot be drawn (a file or a part of one
    missing or damaged) is left out, saying why."""
    try:
        fig = build()
        text = caption() if callable(caption) else caption
    except (ReportError, CheckpointError, FileNotFoundError, KeyError, ValueError) as exc:
        figures.append(Figure(number, title, omitted=f"{type(exc).__name__}: {exc}"))
        return
    figures.append(Figure(number, title, text, save_figure(fig, out / f"{stem}.png")))


def table_html(rows: list[dict]) -> str:
    """The rows as an HTML table, a column per key of any row (headers wrap at underscores)."""
    if not rows:
        return ""
    keys = list(dict.fromkeys(k for row in rows for k in row))

    def cell(v):
        return f"{v:.3f}" if isinstance(v, float) else html.escape("" if v is None else str(v))
    head = "".join(f"<th>{html.escape(k.replace('_', ' '))}</th>" for k in keys)
    body = "".join("<tr>" + "".join(f"<td>{cell(row.get(k))}</td>" for k in keys) + "</tr>" for row in rows)
    return f"<div class='wide'><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>"


STYLE = """body{font-family:sans-serif;max-width:1250px;margin:1em auto;padding:0 1em;color:#222;background:#fff}
figure{margin:1.5em 0;border-top:1px solid #ccc;padding-top:.8em}img{max-width:100%}
figcaption{font-size:.9em;margin-top:.4em}.omitted{color:#8a4b00;font-size:.9em}
table{border-collapse:collapse;font-size:.75em}td,th{border:1px solid #bbb;padding:2px 5px;text-align:right}
th{background:#eee}.wide{overflow-x:auto}"""


def write_html(path: Path, title: str, intro: str, figures: list[Figure], table: str) -> Path:
    """One page, images inlined as data URIs, no external reference."""
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{STYLE}</style></head><body><h1>{html.escape(title)}</h1><p>{html.escape(intro)}</p>"]
    for f in figures:
        heading = f"Fig. {f.number} (after the paper's): {html.escape(f.title)}"
        if f.png is None:
            parts.append(f"<p class='omitted'>{heading}: not shown: {html.escape(f.omitted or '')}</p>")
            continue
        data = base64.b64encode(f.png.read_bytes()).decode("ascii")
        parts.append(f"<figure id='fig{html.escape(f.number)}'><img alt='{html.escape(f.title)}' "
                     f"src='data:image/png;base64,{data}'><figcaption><b>{heading}.</b> "
                     f"{html.escape(f.caption)} ({html.escape(f.png.name)})</figcaption></figure>")
    if table:
        parts.append(f"<h2>Runs</h2>{table}")
    parts.append("</body></html>")
    path.write_text("\n".join(parts))
    return path


def run_figures(run: Run, out: Path) -> list[Figure]:
    """Figs. 3, 5-6, 7, 8, 9, 10 of one run, as apply."""
    from .plots import policies_figure
    label, policy, config = run_label(run), run.policy, run.config
    last_offset = offset_schedule(config)[-1][1]  # the offset the final policy works with
    figures: list[Figure] = []
    no_gassoms = "the run has no checkpoint.pt (a policy file keeps no GASSOMs)"
    if run.gassoms is None:
        figures += [Figure("3", "learned bases", omitted=no_gassoms),
                    Figure("5-6", "orientation differences of the bases", omitted=no_gassoms)]
    else:
        n = len(basis_components(run.gassoms[SCALES[0]]["bases"]))
        shown = len(map_subset(n))
        _attempt(figures, "3", "learned bases", out, "fig03-bases", lambda: bases_figure(run.gassoms),
                 f"The basis vectors of {shown} of the {n} subspaces of each scale, evenly spaced over "
                 f"the map ({'every one' if shown == n else f'a {int(np.sqrt(shown))} x {int(np.sqrt(shown))} subset'}"
                 f", map order), first (left) and second (right) basis vector; each tile is one basis "
                 f"vector's four 10 x 10 components, left | right across, pre- over post-saccadic, grey "
                 f"scale from -max to +max of that vector. Final code of {label}.")
        differences = {}

        def orientations():
            differences.update({s: orientation_differences(basis_components(run.gassoms[s]["bases"]))
                                for s in SCALES})
            return orientation_figure(differences, offset_schedule(config))
        _attempt(figures, "5-6", "orientation differences of the bases", out, "fig05-06-orientations",
                 orientations, lambda: "Distributions of the orientation differences between the pre- and post-saccadic "
                 "components (left and right pooled) and between the left and right components "
                 "(pre and post pooled) of both basis vectors of every subspace, per scale, at the end "
                 "of training (a checkpoint keeps only its last code). Orientation: the dominant "
                 "orientation of each 10 x 10 component's power spectrum (docs/report.md); pairs "
                 f"with a component of coherence below {MIN_COHERENCE} are left out (median coherence: "
                 + ", ".join(f"{s} {differences[s]['median_coherence']:.2f}" for s in SCALES)
                 + f"). Without torsion control left - right is the camera offset o "
                 f"(dashed); learned cyclovergence brings it to 0. {label}.")
    _attempt(figures, "7", "learned policies against Listing's law", out, "fig07-policies",
             lambda: policies_figure(policy, title=run.path.name),
             "The learned cycloversion (over pan and tilt, spread over vergence) and cyclovergence "
             "(over vergence and tilt, spread over pan) against Listing's law and L2 "
             f"(aec_events.plots.policies_figure). {label}.")
    markers = change_markers(config)
    if not (policy.snapshots and len(policy.snapshots.get("iteration", []))):
        figures.append(Figure("8", "RMSE over training", omitted="the run kept no policy snapshots"))
        figures.append(Figure("9", "torsion commanded over training", omitted="the run kept no policy snapshots"))
    else:
        _attempt(figures, "8", "RMSE over training", out, "fig08-rmse",
                 lambda: rmse_figure(rmse_history(policy), markers),
                 "RMSE to L2 (offset-aware) of each policy on the 21^3 evaluation grid, of the policy "
                 "evaluation would give had training stopped at each snapshot (its last-quarter "
                 "average; aec_events.metrics.rmse_history); dashed: no torsion"
                 + ("; red: " + "; ".join(f"{m[1]} at iteration {m[0]}" for m in markers) if markers else "")
                 + f". {label}.")
        actions = torsion_actions(policy, int(config.get("iterations_per_fixation", 10)))
        where = ("on the gaze states visited since the previous snapshot (history.visited_states)"
                 if actions["states"] == "visited" else "on the 21^3 evaluation grid (the run kept no visited states)")
        _attempt(figures, "9", "torsion commanded over training", out, "fig09-actions",
                 lambda: actions_figure(actions, offset_schedule(config), markers),
                 "Left: the distribution of the torsion means of each snapshot's averaged policy "
                 f"{where}, each column summing to one, its mean in red (exploration noise not "
                 "included); right: the evaluated policy's over all those states, beside Listing's "
                 f"law / L2 at the same states. {label}.")
    recording = config.get("recording")
    if recording:
        from .alignment import plot_anaglyphs

        def recorded():
            if not Path(recording).is_file():
                raise ReportError(f"the run's recording {recording} is not here")
            path = out / "fig10-anaglyphs.png"
            plot_anaglyphs(policy, recording, path)
            return path
        try:
            figures.append(Figure("10", "anaglyphs before and after torsion control",
                                  "Post-saccadic event counts of the first saccades of the recording, "
                                  "red = left, cyan = right, and |left - right|, without torsion control "
                                  "(top) and with the learned torsion (bottom) (aec_events.alignment). "
                                  f"{label}.", recorded()))
        except (ReportError, CheckpointError, ValueError) as exc:
            figures.append(Figure("10", "anaglyphs before and after torsion control", omitted=str(exc)))
    else:
        _attempt(figures, "10", "anaglyphs before and after torsion control", out, "fig10-anaglyphs",
                 lambda: anaglyph_figure(emulated_views(policy), last_offset),
                 f"Post-saccadic {VIEW_PX} x {VIEW_PX} px views of the run's emulated head (its "
                 f"schedule and seed, intensity frames), at the fixation with the most torsion by "
                 f"Listing's law in each of its first {VIEW_FIXATIONS} scenes; red = left, "
                 "cyan = right, grey where they match; top: zero torsion (the right camera rolled by "
                 f"the offset o = {last_offset:+g} deg{', after its change' if config.get('offset_change') else ''}), "
                 "bottom: the learned torsion at the commanded gaze. "
                 f"{label}.")
    return figures


def sweep_figures(runs: list[Run], sweep: Path, out: Path) -> list[Figure]:
    """Figs. 11-12 of the runs of the sweep dir ``sweep``."""
    series = sweep_series(runs)
    noises = sorted({x for points in series.values() for x in points})
    seeds = sorted({r.config.get("seed") for r in runs}, key=str)
    what = (f"{len(runs)} runs of {sweep}; seeds {', '.join(map(str, seeds))}; "
            f"motor noise {', '.join(f'{x:g}' for x in noises)} deg; "
            + ("one series per value of " + ", ".join(varying_keys([r.config for r in runs]))
               if len(series) > 1 else "one series"))
    figures: list[Figure] = []
    _attempt(figures, "11", "RMSE against motor noise", out, "fig11-noise-rmse", lambda: noise_rmse_figure(series),
             "RMSE to L2 of the cyclovergence (left) and cycloversion (right) policies against the "
             "motor noise sigma (config motor_noise_deg); points: mean over seeds, error bars: their "
             f"standard deviation; dashed: no torsion. {what}.")
    _attempt(figures, "12", "fit coefficients against motor noise", out, "fig12-noise-fit",
             lambda: noise_fit_figure(series),
             "The coefficients a..f (rad) of the quadratic fit C = a + b x + c y + d x^2 + e y^2 + f xy "
             "of the evaluation (x = vergence for Cg, pan for Cs; y = tilt) against the motor noise, "
             "a panel per coefficient; mean and standard deviation over seeds; dotted: Listing's law "
             f"(f = +0.5 for Cg, -0.5 for Cs, the rest 0). {what}.")
    return figures


def write_report(source, out: Path | None = None, grid: int = 100) -> Path:
    """The report of a run dir, a sweep dir, or a policy or checkpoint file (path or shipped
    name) under ``out`` (default: SOURCE/report for a directory, ./report-NAME for a file):
    its PNGs and index.html. The path of index.html."""
    path = Path(source)
    if path.is_dir() and not has_run_files(path):
        members = sweep_members(path)
        if not members:
            raise ReportError(f"{path}: neither a run dir (checkpoint.pt or policy.pt) nor a sweep dir "
                              "(subfolders that are run dirs)")
        out = Path(out) if out else path / "report"
        out.mkdir(parents=True, exist_ok=True)
        runs, rows, missing = [], [], []
        for member in members:
            try:
                runs.append(load_run(member, grid))
                rows.append(run_row(runs[-1]))
            except (ReportError, CheckpointError) as exc:  # e.g. a run not started yet
                missing.append({"run": member.name, "evaluation": str(exc)})
        figures = sweep_figures(runs, path, out) if runs else [
            Figure("11-12", "a sweep against motor noise", omitted="no run of the sweep has a policy yet")]
        return write_html(out / "index.html", f"aec-events sweep report: {path}",
                          f"{len(members)} runs in {path}; evaluation of each run: its eval.json, "
                          "else evaluate() here.", figures,
                          (over_seeds_table(runs) if runs else "") + table_html(rows + missing))
    run = load_run(path if path.exists() else source, grid)
    out = Path(out) if out else (path / "report" if path.is_dir() else Path(f"report-{Path(str(source)).stem}"))
    out.mkdir(parents=True, exist_ok=True)
    figures = run_figures(run, out)
    return write_html(out / "index.html", f"aec-events report: {run.path}",
                      f"{run_label(run)}; evaluation: {run.evaluation_source}.", figures,
                      table_html([run_row(run)]))
