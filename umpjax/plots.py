"""The pictures of the paper: coverage over time (Figs. 3–5), a heatmap over (N, ρ) (Fig. 6),
training curves (Fig. 2), and an animation of one rollout.

Figures are built with matplotlib's object API on an Agg canvas (no pyplot, no display,
no global figure state), so this module is safe in scripts, tests and threads.
Inputs are NumPy arrays (or anything `np.asarray` takes); every function writes `path`.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure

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


def _figure(width: float, height: float, layout: str | None = None) -> Figure:
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str, dpi: int = 120) -> str:
    """Writes `fig` to `path` (its folder created if missing); returns `path`."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path


def _grid_shape(count: int) -> tuple[int, int]:
    cols = 2 if count == 4 else min(count, 3)
    return math.ceil(count / cols), cols


def _draw_curves(ax, curves: Mapping[str, Curve], dt: float):
    """Each curve: the mean, a faint ±std band (the spread of the simulations) and a
    darker band, the 95 % interval of the mean."""
    for color, (label, (mean, std, ci95)) in zip(_COLORS * 10, curves.items()):
        mean, std, ci95 = (np.asarray(a, float) for a in (mean, std, ci95))
        time = dt * np.arange(mean.shape[-1])
        ax.plot(time, mean, color=color, label=label, lw=1.6)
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
    curves: Mapping[str, Curve], dt: float, path: str, title: str | None = None
) -> str:
    """Fig. 3: c(t) of several policies, mean line, ±std band and 95 % interval band each.

    curves: {label: (mean (T+1,), std (T+1,), ci95 (2, T+1))}; dt: seconds per step.
    """
    fig = _figure(6, 4)
    ax = fig.add_subplot()
    _draw_curves(ax, curves, dt)
    ax.legend(loc="lower right")
    if title:
        ax.set_title(title)
    return save_figure(fig, path)


def plot_coverage_by(
    panels: Mapping[str, Mapping[str, Curve]],
    dt: float,
    path: str,
    title: str | None = None,
    legend_title: str | None = None,
) -> str:
    """Figs. 4 and 5: one panel per policy, one c(t) curve per team size (or density).

    panels: {panel title (policy): {curve label ("N=50"): (mean, std, ci95)}}.
    """
    rows, cols = _grid_shape(len(panels))
    fig = _figure(4.2 * cols, 3.3 * rows)
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    for ax, (name, curves) in zip(axes.flat, panels.items()):
        _draw_curves(ax, curves, dt)
        ax.set_title(name)
        ax.legend(loc="lower right", fontsize="small", title=legend_title, title_fontsize="small")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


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

    grid: (len(densities), len(ns)) array, or {panel title: such an array} for one panel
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
            ax.set_title(name)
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


def plot_delay(rows: Mapping[str, Sequence[dict]], path: str, title: str | None = None) -> str:
    """Discounted coverage and collisions against the communication interval Δ.

    rows: {policy: results.json rows of its cells, one per Δ}; mean ± std over simulations
    (error bars) and, for rows that have it, the 95 % interval of the mean (a band).
    """
    fig = _figure(9, 3.6)
    axes = fig.subplots(1, 2)
    for color, (name, cells) in zip(_COLORS * 10, rows.items()):
        delay = [r["comm_interval"] for r in cells]
        for ax, metric in zip(axes, ("discounted_coverage", "collisions")):
            mean = np.array([r[metric] for r in cells])
            std = np.array([r[metric + "_std"] for r in cells])
            ax.errorbar(delay, mean, yerr=std, color=color, label=name, marker="o", capsize=3)
            if all(metric + "_ci95" in r for r in cells):
                ci95 = np.array([r[metric + "_ci95"] for r in cells])
                ax.fill_between(delay, ci95[:, 0], ci95[:, 1], color=color, alpha=0.3, lw=0)
    for ax, label in zip(axes, ("discounted coverage", "collisions per simulation")):
        ax.set_xlabel("communication interval Δ (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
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
        ax.scatter(*np.asarray(robots).T, s=6, color="tab:blue", label="robots")
        ax.set_title(name)
        ax.set_aspect("equal")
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


def training_curves_figure(
    source, window: int = 9, x: str = "epoch", title: str | None = None
) -> Figure:
    """Fig. 2: every numeric column of a training log over epochs, one subplot each.

    source: a CSV path (header row, e.g. `epoch,loss,coverage,collisions,...`) or a dict
    {column: values}. Each subplot shows the raw values faintly and their `window`-epoch
    trailing mean (the paper uses 9).
    """
    columns = (
        read_columns(source)
        if isinstance(source, (str, os.PathLike))
        else {name: np.asarray(values, float) for name, values in source.items()}
    )
    if not columns:
        raise ValueError(f"plot_training_curves: no numeric columns in {source!r}")
    steps = columns.pop(x, None)
    if steps is None:
        steps = np.arange(len(next(iter(columns.values()))))
    names = list(columns)
    if not names:
        raise ValueError(f"plot_training_curves: only the x column {x!r} in {source!r}")
    rows, cols = _grid_shape(len(names))
    fig = _figure(4.2 * cols, 2.8 * rows)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True)
    for ax, name, color in zip(axes.flat, names, _COLORS * 10):
        values = columns[name]
        ax.plot(steps, values, color=color, alpha=0.3, lw=0.8)
        ax.plot(
            steps, rolling_mean(values, window), color=color, lw=1.8, label=f"{window}-{x} mean"
        )
        ax.set_title(name)
        ax.grid(alpha=0.3)
        if name == "loss" and np.all(values[np.isfinite(values)] > 0):
            ax.set_yscale("log")
    for ax in list(axes.flat)[len(names) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel(x)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def _knn_segments(x: np.ndarray, k: int) -> np.ndarray:
    """(N, 2) -> (N·k, 2, 2) segments from each robot to its k nearest other robots."""
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    neighbors = np.argsort(d, axis=1)[:, :k]
    return np.stack([np.repeat(x, k, axis=0), x[neighbors.reshape(-1)]], axis=1)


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
    dpi: int = 80,
    dt: float = 0.1,
    title: str | None = None,
) -> str:
    """A GIF of one simulation: robots as disks of radius R (at least a few pixels wide;
    red while closer than 2R to another), goals as crosses (green while covered), the kNN
    communication edges of each frame as faint lines, and the time in the title.

    positions: (T+1, N, 2); goals: (N, 2). Every `stride`-th state is drawn (plus the
    last), so a 200-step rollout is about 50 frames.
    """
    from matplotlib.animation import PillowWriter

    positions, goals = np.asarray(positions, float), np.asarray(goals, float)
    frames = list(range(0, positions.shape[0], max(1, stride)))
    if frames[-1] != positions.shape[0] - 1:
        frames.append(positions.shape[0] - 1)

    fig = _figure(5, 5)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.93)
    ax = fig.add_subplot()
    ax.set_xlim(0, width)
    ax.set_ylim(0, width)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    n = goals.shape[0]
    # A robot of radius R is only a pixel or two wide in a 10 m square: draw it at least
    # _MIN_ROBOT_PIXELS across, so that it stays visible (collisions still use 2R).
    pixels_per_metre = 0.96 * 5 * dpi / width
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
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with writer.saving(fig, path, dpi):
        for t in frames:
            x = positions[t]
            d = np.linalg.norm(x[:, None] - x[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            colliding = d.min(axis=1) < 2 * radius
            covered = (
                np.linalg.norm(goals[:, None] - x[None], axis=-1).min(axis=1) < coverage_radius
            )
            edges.set_segments(_knn_segments(x, k))
            robots.set_offsets(x)
            robots.set_facecolors(
                np.where(colliding[:, None], [[0.84, 0.15, 0.16, 1.0]], [[0.12, 0.47, 0.71, 1.0]])
            )
            goal_marks.set_color(
                np.where(covered[:, None], [[0.17, 0.63, 0.17, 1.0]], [[0.6, 0.6, 0.6, 1.0]])
            )
            ax.set_title(
                f"{title + ' · ' if title else ''}t = {t * dt:.1f} s · "
                f"covered {covered.mean():.0%} · colliding {colliding.sum()}",
                fontsize=9,
            )
            writer.grab_frame()
    return path
