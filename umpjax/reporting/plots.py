"""The pictures of the paper: coverage over time (Figs. 3–5), a heatmap over (N, ρ) (Fig. 6),
training curves (Fig. 2), and an animation of one rollout.

Figures are built with matplotlib's object API on an Agg canvas (no pyplot, no display,
no global figure state), so this module is safe in scripts, tests and threads.
Inputs are NumPy arrays (or anything `np.asarray` takes); every function writes `path`.

Policies are keyed by their names (`lsap`, `gnn_apg`, ...): every legend and panel title
shows the paper's label (`LSAP`, `GNN (APG)`, `policy_names.paper_label`), and each policy
has one colour in every figure (`policy_color`). Collision axes whose values span decades
are drawn on a symmetric log scale (linear below one collision, so zeros stay on it).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from umpjax.policies import policy_names
from umpjax.storage import workdirs

# (mean (T+1,), std (T+1,), 95 % interval of the mean (2, T+1)) of c(t) over simulations
Curve = tuple[np.ndarray, np.ndarray, np.ndarray]

_MIN_ROBOT_PIXELS = 5  # animations draw robots at least this wide
_COLORS = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:gray",
    "tab:olive",
    "tab:cyan",
)


# One colour per policy in every figure: the baselines and the learned stages fixed, any
# other name (hop2, ...) a colour of its own from the rest of the palette.
_POLICY_COLORS = {
    "lsap": "tab:gray",
    "capt": "tab:orange",
    "hop0": "tab:red",
    "hop1": "tab:purple",
    "gnn_il": "tab:cyan",
    "gnn_td3": "tab:blue",
    "gnn_apg": "tab:green",
    "gnn": "tab:olive",
}
_OTHER_COLORS = ("tab:brown", "tab:pink", "black", "gold", "navy")
# A collision axis goes to a log scale when its largest count is this many times its
# smallest (or than 1, for smaller ones).
_DECADES = 100.0
# Animations: the communication edges are drawn up to this many robots; above it a frame
# would be mostly edges, and finding them costs O(N²) per frame.
EDGES_MAX_N = 1000
# Animations draw at most this many robot-frames (robots × frames): larger teams get a
# larger stride, so that a GIF of 10,000 robots takes seconds, not minutes.
MAX_ROBOT_FRAMES = 100_000


def policy_label(name: str) -> str:
    """The paper's label of a policy name ('gnn_apg' -> 'GNN (APG)'), else the name."""
    return policy_names.paper_label(name) or ("GNN" if name == "gnn" else name)


def policy_color(name: str) -> str:
    """The colour of a policy, the same in every figure."""
    if name in _POLICY_COLORS:
        return _POLICY_COLORS[name]
    return _OTHER_COLORS[sum(map(ord, name)) % len(_OTHER_COLORS)]


def _log_scale_if_decades(ax, values) -> None:
    """A symmetric log axis (linear below 1) when the non-negative counts `values` span
    decades: the largest is `_DECADES` times the smallest (or times 1 for smaller ones)."""
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if values.size and values.max() >= _DECADES * max(values.min(), 1.0):
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0)


def _figure(width: float, height: float, layout: str | None = None) -> Figure:
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str, dpi: int = 120) -> str:
    """Writes `fig` to `path` (its folder created if missing), atomically
    (`workdirs.staged`); returns `path`."""
    with workdirs.staged(os.path.dirname(os.path.abspath(path))) as staging:
        fig.savefig(os.path.join(staging, os.path.basename(path)), dpi=dpi, bbox_inches="tight")
    return path


def _grid_shape(count: int) -> tuple[int, int]:
    cols = 2 if count == 4 else min(count, 3)
    return math.ceil(count / cols), cols


# What the bands of every c(t) figure are, under the figure.
BANDS = (
    "line: mean over the simulations; dark band: its 95 % bootstrap interval; "
    "light band: ±1 standard deviation of the simulations"
)


def _draw_curves(ax, curves: Mapping[str, Curve], dt: float, colors: Sequence[str]):
    """Each curve: the mean, a faint ±std band (the spread of the simulations) and a
    darker band, the 95 % interval of the mean (`BANDS`)."""
    for color, (name, (mean, std, ci95)) in zip(colors, curves.items()):
        mean, std, ci95 = (np.asarray(a, float) for a in (mean, std, ci95))
        time = dt * np.arange(mean.shape[-1])
        ax.plot(time, mean, color=color, label=name, lw=1.6)
        ax.fill_between(
            time, np.clip(mean - std, 0, 1), np.clip(mean + std, 0, 1), color=color, alpha=0.1, lw=0
        )
        ax.fill_between(time, ci95[0], ci95[1], color=color, alpha=0.35, lw=0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("coverage c(t)")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)


def plot_coverage(
    curves: Mapping[str, Curve],
    dt: float,
    path: str,
    title: str | None = None,
    labels: Mapping[str, str] | None = None,
) -> str:
    """Fig. 3: c(t) of several policies, mean line, ±std band and 95 % interval band each.

    curves: {policy name: (mean (T+1,), std (T+1,), ci95 (2, T+1))}; dt: seconds per step;
    labels: {policy name: its legend entry} (default: the paper's name).
    """
    labels = labels or {}
    fig = _figure(6, 4)
    ax = fig.add_subplot()
    _draw_curves(
        ax,
        {labels.get(name, policy_label(name)): curve for name, curve in curves.items()},
        dt,
        map(policy_color, curves),
    )
    ax.legend(loc="lower right", title="discounted coverage" if labels else None)
    if title:
        ax.set_title(title)
    fig.text(0.5, 0.0, BANDS, ha="center", va="top", fontsize=7)
    return save_figure(fig, path)


def plot_coverage_by(
    panels: Mapping[str, Mapping[str, Curve]],
    dt: float,
    path: str,
    title: str | None = None,
    legend_title: str | None = None,
) -> str:
    """Figs. 4 and 5: one panel per policy, one c(t) curve per team size (or density).

    panels: {policy name: {curve label ("N=50"): (mean, std, ci95)}}.
    """
    rows, cols = _grid_shape(len(panels))
    fig = _figure(4.2 * cols, 3.3 * rows)
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    for ax, (name, curves) in zip(axes.flat, panels.items()):
        _draw_curves(ax, curves, dt, _sequential(len(curves), legend_title))
        ax.set_title(policy_label(name))
        ax.legend(loc="lower right", fontsize="small", title=legend_title, title_fontsize="small")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.text(0.5, 0.0, BANDS, ha="center", va="top", fontsize=7)
    return save_figure(fig, path)


def _sequential(count: int, axis: str | None) -> list:
    """`count` colours of one family, never a policy's: light to dark in the order of the
    axis, blues for team sizes and purples for densities; Dark2's for start layouts."""
    if axis == "start layout":
        return [matplotlib.colormaps["Dark2"](i % 8) for i in range(count)]
    cmap = matplotlib.colormaps["Purples" if axis and "density" in axis else "Blues"]
    return [cmap(0.35 + 0.65 * i / max(count - 1, 1)) for i in range(count)]


def plot_heatmap(
    grid,
    ns: Sequence[int],
    densities: Sequence[float],
    path: str,
    title: str | None = None,
    label: str = "discounted coverage",
    fmt: str = ".2f",
) -> str:
    """Fig. 6: a value over team size N (columns) and density ρ (rows), cells annotated.

    grid: (len(densities), len(ns)) array, or {policy name: such an array} for one panel
    each on a shared colour scale. NaN cells are left blank.
    """
    panels = dict(grid) if isinstance(grid, Mapping) else {title or "": grid}
    panels = {name: np.asarray(values, float) for name, values in panels.items()}
    for name, values in panels.items():
        if values.shape != (len(densities), len(ns)):
            raise ValueError(
                f"plot_heatmap: panel {name!r} has shape {values.shape}, "
                f"expected (len(densities), len(ns)) = "
                f"{(len(densities), len(ns))}"
            )
    finite = np.concatenate([v[np.isfinite(v)] for v in panels.values()] + [np.zeros(0)])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if vmax <= vmin:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    rows, cols = _grid_shape(len(panels))
    panel_w = max(3.0, 0.75 * len(ns) + 1.3)
    panel_h = max(2.4, 0.5 * len(densities) + 1.3)
    fig = _figure(panel_w * cols + 1.0, panel_h * rows + 0.4, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    image = None
    for index, (ax, (name, values)) in enumerate(zip(axes.flat, panels.items())):
        image = ax.imshow(
            values, origin="lower", cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto"
        )
        ax.set_xticks(range(len(ns)), [str(n) for n in ns])
        ax.set_yticks(range(len(densities)), [f"{d:g}" for d in densities])
        if index // cols == rows - 1 or index + cols >= len(panels):
            ax.set_xlabel("robots N")
        if index % cols == 0:
            ax.set_ylabel("density ρ (robots/m²)")
        if name:
            ax.set_title(policy_label(name))
        middle = (vmin + vmax) / 2
        for (r, c), value in np.ndenumerate(values):
            if np.isfinite(value):
                ax.text(
                    c,
                    r,
                    format(value, fmt),
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="black" if value > middle else "white",
                )
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    if title and len(panels) > 1:
        fig.suptitle(title)
    fig.colorbar(image, ax=list(axes.flat)[: len(panels)], label=label, shrink=0.9)
    return save_figure(fig, path)


def plot_paired_heatmap(
    deltas: Mapping[str, tuple[np.ndarray, np.ndarray]],
    ns: Sequence[int],
    densities: Sequence[float],
    path: str,
    reference: str,
    label: str = "discounted coverage",
) -> str:
    """A paired difference over team size N (columns) and density ρ (rows): one panel per
    policy, each cell its mean difference to `reference` on the same worlds and its 95 %
    bootstrap interval, on a diverging scale centred at zero; a cell whose interval lies
    wholly on one side of zero is labelled in bold.

    deltas: {policy name: (mean (len(densities), len(ns)), interval (2, len(densities),
    len(ns)))}; NaN cells are left blank.
    """
    shape = (len(densities), len(ns))
    for name, (mean, interval) in deltas.items():
        if np.shape(mean) != shape or np.shape(interval) != (2, *shape):
            raise ValueError(
                f"plot_paired_heatmap: panel {name!r} has shapes {np.shape(mean)} and "
                f"{np.shape(interval)}, expected {shape} and {(2, *shape)}"
            )
    finite = np.concatenate([np.abs(m[np.isfinite(m)]) for m, _ in deltas.values()] + [[1e-3]])
    bound = float(finite.max())
    panel_w, panel_h = 1.25 * len(ns) + 1.5, 0.75 * len(densities) + 1.3
    fig = _figure(panel_w * len(deltas) + 1.2, panel_h + 0.9, layout="constrained")
    axes = fig.subplots(1, len(deltas), squeeze=False)[0]
    image = None
    for ax, (name, (mean, interval)) in zip(axes, deltas.items()):
        image = ax.imshow(mean, origin="lower", cmap="RdBu", vmin=-bound, vmax=bound, aspect="auto")
        ax.set_xticks(range(len(ns)), [str(n) for n in ns])
        ax.set_yticks(range(len(densities)), [f"{d:g}" for d in densities])
        ax.set_xlabel("robots N")
        ax.set_ylabel("density ρ (robots/m²)")
        ax.set_title(f"{policy_label(name)} − {policy_label(reference)}")
        for (r, c), value in np.ndenumerate(mean):
            if not np.isfinite(value):
                continue
            low, high = interval[0][r, c], interval[1][r, c]
            ax.text(
                c,
                r,
                f"{value:+.3f}\n[{low:+.3f}, {high:+.3f}]",
                ha="center",
                va="center",
                fontsize=7,
                fontweight="bold" if low > 0 or high < 0 else "normal",
                color="white" if abs(value) > 0.6 * bound else "black",
            )
    fig.colorbar(image, ax=list(axes), label=f"Δ {label}", shrink=0.9)
    fig.suptitle(
        f"{label}: mean paired difference to {policy_label(reference)} on the same worlds "
        f"[95 % bootstrap interval]; bold: the interval excludes 0",
        fontsize=9,
    )
    return save_figure(fig, path)


def plot_delay(rows: Mapping[str, Sequence[dict]], path: str, title: str | None = None) -> str:
    """Discounted coverage and collisions against the communication interval Δ.

    rows: {policy: results.json rows of its cells, one per Δ}; mean ± std over simulations
    (error bars) and, for rows that have it, the 95 % interval of the mean (a band).
    """
    fig = _figure(9, 3.6)
    axes = fig.subplots(1, 2)
    for name, cells in rows.items():
        delay = [r["comm_interval"] for r in cells]
        for ax, metric in zip(axes, ("discounted_coverage", "collisions")):
            mean = np.array([r[metric] for r in cells])
            std = np.array([r[metric + "_std"] for r in cells])
            color = policy_color(name)
            ax.errorbar(
                delay, mean, yerr=std, color=color, label=policy_label(name), marker="o", capsize=3
            )
            if all(metric + "_ci95" in r for r in cells):
                ci95 = np.array([r[metric + "_ci95"] for r in cells])
                ax.fill_between(delay, ci95[:, 0], ci95[:, 1], color=color, alpha=0.3, lw=0)
    for ax, name in zip(axes, ("discounted coverage", "collisions per simulation")):
        ax.set_xlabel("communication interval Δ (s)")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    _log_scale_if_decades(axes[1], [r["collisions"] for cells in rows.values() for r in cells])
    axes[0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_scenarios(samples: Mapping[str, tuple], path: str, title: str | None = None) -> str:
    """One sample of each start layout: {scenario: (robots (N, 2), goals (N, 2), w)}, the
    square [0, w]² outlined."""
    rows, cols = _grid_shape(len(samples))
    fig = _figure(3.4 * cols, 3.4 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, (name, (robots, goals, width)) in zip(axes.flat, samples.items()):
        ax.plot([0, width, width, 0, 0], [0, 0, width, width, 0], color="0.6", lw=0.8)
        ax.scatter(*np.asarray(goals).T, s=6, marker="x", color="tab:red", label="goals")
        ax.scatter(*np.asarray(robots).T, s=6, color="tab:blue", label="robots at t = 0")
        ax.set_title(name)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(samples) :]:
        ax.set_visible(False)
    axes.flat[0].legend(loc="upper right", fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def read_columns(csv_path: str) -> dict[str, np.ndarray]:
    """A CSV with a header row -> {column: float array}; non-numeric columns are dropped
    and empty cells read as NaN."""
    with open(csv_path, newline="") as f:
        records = list(csv.DictReader(f))
    columns = {}
    for name in records[0].keys() if records else ():
        try:
            columns[name] = np.array(
                [float(r[name]) if r[name] not in ("", None) else np.nan for r in records]
            )
        except ValueError:
            continue
    return columns


def rolling_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last `window` finite values (fewer at the start)."""
    values = np.asarray(values, float)
    finite = np.isfinite(values)
    sums = np.cumsum(np.where(finite, values, 0.0))
    counts = np.cumsum(finite)

    def shifted(a):
        return np.concatenate([np.zeros(window), a[:-window]])[: len(a)]

    count = counts - shifted(counts)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (sums - shifted(sums)) / count, np.nan)


def plot_training_curves(
    source, path: str, window: int = 9, x: str = "epoch", title: str | None = None
) -> str:
    """`training_curves_figure` written to `path`; returns `path`."""
    return save_figure(training_curves_figure(source, window, x, title), path)


def training_title(csv_path) -> str | None:
    """'GNN (APG) training, N = 50, ρ = 1' for a workdir's `logs/<stage>.csv` (the team
    size and density from the workdir's config.json), None for another file."""
    stage = os.path.splitext(os.path.basename(csv_path))[0]
    config_path = os.path.join(os.path.dirname(os.path.dirname(csv_path)), "config.json")
    name = f"gnn_{stage}"
    if not (policy_names.is_learned(name) and os.path.exists(config_path)):
        return None
    with open(config_path) as f:
        config = json.load(f)
    world = config.get("world", {})
    n_agents = config.get(stage, {}).get("n_agents") or world.get("n_agents")
    return f"{policy_label(name)} training, N = {n_agents}, ρ = {world.get('density', 1.0):g}"


# The training logs' columns under the paper's names, with their units.
CURVE_TITLES = {
    "loss": "imitation loss (mean squared action error, m²/s²)",
    "expert_prob": "expert's share of the rollout actions (β)",
    "discounted_coverage": "discounted coverage (eq. 10)",
    "coverage": "final coverage c(T)",
    "collisions": "collisions per simulation (pair-steps < 2R)",
    "collisions_per_agent": "collisions per robot (pair-steps < 2R, / N)",
    "near_collisions": "near collisions per simulation (pair-steps < 4R)",
    "cost": "APG window cost (coverage + collision terms)",
    "coverage_cost": "APG coverage term (m)",
    "collision_cost": "APG collision term (hinge below d_safe)",
    "grad_norm": "gradient norm before clipping",
    "skipped": "windows skipped (non-finite gradients)",
    "critic_loss": "critic loss (TD error², eq. 11)",
    "actor_loss": "actor loss (−Q)",
    "bc_loss": "behaviour-cloning term (TD3+BC, m²/s²)",
    "q": "Q of the replayed actions",
    "reward": "reward per robot-step (eq. 9)",
    "actor_lr": "actor learning rate",
    "critic_lr": "critic learning rate",
}


def training_curves_figure(
    source, window: int = 9, x: str = "epoch", title: str | None = None
) -> Figure:
    """Fig. 2: every numeric column of a training log over epochs, one subplot each.

    source: a CSV path (header row, e.g. `epoch,loss,coverage,collisions,...`) or a dict
    {column: values}. Each subplot shows the raw values faintly and their `window`-epoch
    trailing mean (the paper uses 9). A column that never changes gets no panel, only a
    note under the figure ("skipped = 0 throughout"); collisions that span decades are on
    a log scale. title None: `training_title` of a workdir's log.
    """
    columns = (
        read_columns(source)
        if isinstance(source, (str, os.PathLike))
        else {name: np.asarray(values, float) for name, values in source.items()}
    )
    if not columns:
        raise ValueError(f"plot_training_curves: no numeric columns in {source!r}")
    if title is None and isinstance(source, (str, os.PathLike)):
        title = training_title(source)
    steps = columns.pop(x, None)
    if steps is None:
        steps = np.arange(len(next(iter(columns.values()))))
    constant = {
        name: values[np.isfinite(values)][0]
        for name, values in columns.items()
        if np.isfinite(values).any() and np.ptp(values[np.isfinite(values)]) == 0
    }
    names = [name for name in columns if name not in constant]
    if not names:
        raise ValueError(f"plot_training_curves: no column of {source!r} changes over {x!r}")
    rows, cols = _grid_shape(len(names))
    fig = _figure(4.2 * cols, 2.8 * rows)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True)
    for ax, name, color in zip(axes.flat, names, _COLORS * 10):
        values = columns[name]
        ax.plot(steps, values, color=color, alpha=0.3, lw=0.8)
        ax.plot(
            steps, rolling_mean(values, window), color=color, lw=1.8, label=f"{window}-{x} mean"
        )
        ax.set_title(CURVE_TITLES.get(name, name), fontsize=9)
        ax.grid(alpha=0.3)
        if name == "loss" and np.all(values[np.isfinite(values)] > 0):
            ax.set_yscale("log")
        elif "collisions" in name and np.all(values[np.isfinite(values)] >= 0):
            _log_scale_if_decades(ax, values)
    for index in range(len(names), rows * cols):  # the panel above an empty one has the x axis
        axes.flat[index].set_visible(False)
        axes.flat[index - cols].tick_params(labelbottom=True)
        axes.flat[index - cols].set_xlabel(x)
    for ax in axes[-1]:
        ax.set_xlabel(x)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if constant:
        note = ", ".join(
            f"{CURVE_TITLES.get(name, name)} = {value:g}" for name, value in constant.items()
        )
        fig.text(0.5, 0.0, f"{note} throughout (not drawn)", ha="center", va="top", fontsize=8)
    return fig


def _knn_segments(x: np.ndarray, k: int) -> np.ndarray:
    """(N, 2) -> (N·k, 2, 2) segments from each robot to its k nearest other robots."""
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    neighbors = np.argsort(d, axis=1)[:, :k]
    return np.stack([np.repeat(x, k, axis=0), x[neighbors.reshape(-1)]], axis=1)


def _within(a: np.ndarray, b: np.ndarray, radius: float, same: bool) -> np.ndarray:
    """(len(a),) bool: some point of `b` is closer than `radius` to the point of `a`
    (`same`: a is b, a point not counting itself). A hashed grid of cells of side
    `radius`: each point is compared with the points of the 3 × 3 cells around it only,
    so a frame of 10,000 robots costs milliseconds, not the seconds of all pairs."""
    cells_a, cells_b = np.floor(a / radius).astype(np.int64), np.floor(b / radius).astype(np.int64)
    lowest = np.minimum(cells_a.min(axis=0), cells_b.min(axis=0)) - 1
    cells_a, cells_b = cells_a - lowest, cells_b - lowest
    side = int(max(cells_a.max(), cells_b.max())) + 2
    keys_b = cells_b[:, 0] * side + cells_b[:, 1]
    order = np.argsort(keys_b, kind="stable")
    sorted_keys = keys_b[order]
    hit = np.zeros(len(a), bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            keys = (cells_a[:, 0] + dx) * side + cells_a[:, 1] + dy
            low = np.searchsorted(sorted_keys, keys, "left")
            counts = np.searchsorted(sorted_keys, keys, "right") - low
            rows = np.repeat(np.arange(len(a)), counts)
            offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
            cols = order[np.repeat(low, counts) + offsets]
            close = np.sum((a[rows] - b[cols]) ** 2, axis=1) < radius**2
            if same:
                close &= rows != cols
            hit[rows[close]] = True
    return hit


def _scale_bar(ax, width: float) -> None:
    """A 1 m bar (or a tenth of the square, rounded, when 1 m would not fit) at the lower
    left of `ax`."""
    length = 1.0 if width >= 2.5 else float(f"{width / 10:.1g}")
    x0, y0 = 0.04 * width, 0.04 * width
    ax.plot([x0, x0 + length], [y0, y0], color="black", lw=2, solid_capstyle="butt")
    ax.text(
        x0 + length / 2, y0 + 0.015 * width, f"{length:g} m", ha="center", va="bottom", fontsize=7
    )


_ROBOT, _COLLIDING = [0.12, 0.47, 0.71, 1.0], [0.84, 0.15, 0.16, 1.0]
_GOAL, _COVERED = [0.6, 0.6, 0.6, 1.0], [0.17, 0.63, 0.17, 1.0]


def _gif_legend(fig, edges: bool, radius: float, coverage_radius: float) -> None:
    def disk(color):
        return Line2D([], [], ls="", marker="o", ms=5, mfc=color, mec="none")

    def cross(color):
        return Line2D([], [], ls="", marker="x", ms=5, mew=1.2, color=color)

    handles = [disk(_ROBOT), disk(_COLLIDING), cross(_GOAL), cross(_COVERED)]
    labels = [
        f"robot (R = {radius:g} m)",
        "colliding (< 2R)",
        "goal",
        f"covered goal (a robot within {coverage_radius:g} m)",
    ]
    if edges:
        handles.append(Line2D([], [], color="0.5", lw=0.8))
        labels.append("k-NN edges")
    fig.legend(
        handles,
        labels,
        loc="lower center",
        bbox_to_anchor=(0.5, 0.02),
        ncol=3,
        fontsize=8,
        frameon=False,
    )


def animate_rollout(
    positions,
    goals,
    radius: float,
    coverage_radius: float,
    width: float,
    k: int,
    path: str,
    fps: int = 10,
    stride: int = 4,
    dpi: int = 120,
    dt: float = 0.1,
    title: str | None = None,
) -> str:
    """A GIF of one simulation: robots as disks of radius R (at least a few pixels wide;
    red while closer than 2R to another), goals as crosses (green while covered), the kNN
    communication edges of each frame as faint lines (up to `EDGES_MAX_N` robots), axes in
    metres with a 1 m scale bar, the time in the title and a legend below that states R
    and the coverage radius.

    positions: (T+1, N, 2); goals: (N, 2). Every `stride`-th state is drawn (plus the
    last), so a 200-step rollout is about 50 frames; a larger team gets a larger stride,
    at most `MAX_ROBOT_FRAMES` robot-frames in all. What is left out is said under the
    legend.
    """
    from matplotlib.animation import PillowWriter

    positions, goals = np.asarray(positions, float), np.asarray(goals, float)
    n = goals.shape[0]
    requested, stride = stride, max(1, stride, math.ceil(positions.shape[0] * n / MAX_ROBOT_FRAMES))
    frames = list(range(0, positions.shape[0], stride))
    if frames[-1] != positions.shape[0] - 1:
        frames.append(positions.shape[0] - 1)
    draw_edges = n <= EDGES_MAX_N

    fig = _figure(5.2, 5.9)
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.17, top=0.93)
    ax = fig.add_subplot()
    ax.set_xlim(0, width)
    ax.set_ylim(0, width)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    _scale_bar(ax, width)
    _gif_legend(fig, draw_edges, radius, coverage_radius)
    left_out = [f"one frame every {stride} steps (N = {n})"] if stride > requested else []
    if not draw_edges:
        left_out.append(f"edges not drawn above N = {EDGES_MAX_N}")
    if left_out:
        fig.text(0.5, 0.005, "; ".join(left_out), ha="center", va="bottom", fontsize=6)
    # A robot of radius R is only a pixel or two wide in a 10 m square: draw it at least
    # _MIN_ROBOT_PIXELS across, so that it stays visible (collisions still use 2R).
    pixels_per_metre = 0.86 * 5.2 * dpi / width
    diameter = max(2 * radius, _MIN_ROBOT_PIXELS / pixels_per_metre)
    edges = LineCollection(np.zeros((0, 2, 2)), colors="0.5", linewidths=0.4, alpha=0.35)
    ax.add_collection(edges)
    goal_marks = ax.scatter(
        goals[:, 0], goals[:, 1], marker="x", s=12, linewidths=0.7, c=np.full(n, "0.6")
    )
    robots = EllipseCollection(
        np.full(n, diameter),
        np.full(n, diameter),
        np.zeros(n),
        units="xy",
        offsets=positions[0],
        offset_transform=ax.transData,
        facecolors="tab:blue",
        edgecolors="none",
    )
    ax.add_collection(robots)

    writer = PillowWriter(fps=fps)
    # Drawn beside `path` and moved there whole: a failure or an interrupt while the frames
    # are drawn or written leaves no truncated GIF (and an earlier one as it was).
    with (
        workdirs.staged(os.path.dirname(os.path.abspath(path))) as staging,
        writer.saving(fig, os.path.join(staging, os.path.basename(path)), dpi),
    ):
        for t in frames:
            x = positions[t]
            colliding = _within(x, x, 2 * radius, same=True)
            covered = _within(goals, x, coverage_radius, same=False)
            if draw_edges:
                edges.set_segments(_knn_segments(x, k))
            robots.set_offsets(x)
            robots.set_facecolors(np.where(colliding[:, None], [_COLLIDING], [_ROBOT]))
            goal_marks.set_color(np.where(covered[:, None], [_COVERED], [_GOAL]))
            ax.set_title(
                f"{title + ' · ' if title else ''}t = {t * dt:.1f} s · "
                f"covered {covered.mean():.0%} · colliding {colliding.sum()}",
                fontsize=9,
            )
            writer.grab_frame()
    return path
