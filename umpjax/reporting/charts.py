"""The charts of the paper: coverage over time (Figs. 3–5), a heatmap over (N, ρ) (Fig. 6),
its paired Δ map, the delay plot and the start layouts, each drawn from arrays.

Figures are built with matplotlib's object API on an Agg canvas (no pyplot, no display,
no global figure state), so this module is safe in scripts, tests and threads.
Inputs are NumPy arrays (or anything `np.asarray` takes); every function writes `path`.

Policies are keyed by their names (`lsap`, `gnn_apg`, ...): every legend and panel title
shows the paper's label (`LSAP`, `GNN (APG)`, `policy_names.paper_label`), and each policy
has one colour in every figure (`policy_color`). Collision axes whose values span decades
are drawn on a symmetric log scale (linear below one collision, so zeros stay on it).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from umpjax.policies import policy_names
from umpjax.storage import workdirs

# (mean (T+1,), std (T+1,), 95 % interval of the mean (2, T+1)) of c(t) over simulations
Curve = tuple[np.ndarray, np.ndarray, np.ndarray]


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


def policy_label(name: str) -> str:
    """The paper's label of a policy name ('gnn_apg' -> 'GNN (APG)'), else the name."""
    return policy_names.paper_label(name) or ("GNN" if name == "gnn" else name)


def policy_color(name: str) -> str:
    """The colour of a policy, the same in every figure."""
    if name in _POLICY_COLORS:
        return _POLICY_COLORS[name]
    return _OTHER_COLORS[sum(map(ord, name)) % len(_OTHER_COLORS)]


def log_scale_if_decades(ax, values) -> None:
    """A symmetric log axis (linear below 1) when the non-negative counts `values` span
    decades: the largest is `_DECADES` times the smallest (or times 1 for smaller ones)."""
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if values.size and values.max() >= _DECADES * max(values.min(), 1.0):
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0)


def new_figure(width: float, height: float, layout: str | None = None) -> Figure:
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str, dpi: int = 120) -> str:
    """Writes `fig` to `path` (its folder created if missing), atomically
    (`workdirs.staged`); returns `path`."""
    with workdirs.staged(os.path.dirname(os.path.abspath(path))) as staging:
        fig.savefig(os.path.join(staging, os.path.basename(path)), dpi=dpi, bbox_inches="tight")
    return path


def grid_shape(count: int) -> tuple[int, int]:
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
    fig = new_figure(6, 4)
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
    rows, cols = grid_shape(len(panels))
    fig = new_figure(4.2 * cols, 3.3 * rows)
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
    paper: Mapping[str, np.ndarray] | None = None,
) -> str:
    """Fig. 6: a value over team size N (columns) and density ρ (rows), cells annotated.

    grid: (len(densities), len(ns)) array, or {policy name: such an array} for one panel
    each on a shared colour scale. NaN cells are left blank. paper: {panel name: such an
    array} of the paper's values, NaN in the cells where it has none; each one the paper
    has is written under ours, "paper 0.76".
    """
    panels = dict(grid) if isinstance(grid, Mapping) else {title or "": grid}
    panels = {name: np.asarray(values, float) for name, values in panels.items()}
    paper = {name: np.asarray(values, float) for name, values in (paper or {}).items()}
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
    rows, cols = grid_shape(len(panels))
    panel_w = max(3.0, 0.75 * len(ns) + 1.3)
    panel_h = max(2.4, 0.5 * len(densities) + 1.3)
    fig = new_figure(panel_w * cols + 1.0, panel_h * rows + 0.4, layout="constrained")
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
        theirs = paper.get(name, np.full_like(values, np.nan))
        for (r, c), value in np.ndenumerate(values):
            if np.isfinite(value):
                ax.text(
                    c,
                    r,
                    format(value, fmt)
                    + (f"\npaper {theirs[r, c]:{fmt}}" if np.isfinite(theirs[r, c]) else ""),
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
    fig = new_figure(panel_w * len(deltas) + 1.2, panel_h + 0.9, layout="constrained")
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
    (error bars) and, for rows that have it, the 95 % interval of the mean (a band). A
    row with the paper's numbers (`paper_discounted_coverage`, `paper_collisions`: Table
    I's, at Δ = 0 in the paper's world) has them beside it, a star labelled as the paper's.
    """
    fig = new_figure(9, 3.6)
    axes = fig.subplots(1, 2)
    for name, cells in rows.items():
        delay = [r["comm_interval"] for r in cells]
        for ax, metric in zip(axes, ("discounted_coverage", "collisions")):
            mean = np.array([r[metric] for r in cells])
            std = np.array([r[metric + "_std"] for r in cells])
            color = policy_color(name)
            shown = policy_label(name) if metric == "discounted_coverage" else "_nolegend_"
            ax.errorbar(delay, mean, yerr=std, color=color, label=shown, marker="o", capsize=3)
            if all(metric + "_ci95" in r for r in cells):
                ci95 = np.array([r[metric + "_ci95"] for r in cells])
                ax.fill_between(delay, ci95[:, 0], ci95[:, 1], color=color, alpha=0.3, lw=0)
            for r in cells:
                if "paper_" + metric in r:
                    ax.plot(
                        r["comm_interval"],
                        r["paper_" + metric],
                        marker="*",
                        ms=12,
                        ls="none",
                        color=color,
                        markeredgecolor="black",
                        label=f"{policy_label(name)}, paper (Table I): {r['paper_' + metric]:.2f}",
                    )
    for ax, name in zip(axes, ("discounted coverage", "collisions per simulation")):
        ax.set_xlabel("communication interval Δ (s)")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    log_scale_if_decades(
        axes[1],
        [
            r[k]
            for cells in rows.values()
            for r in cells
            for k in ("collisions", "paper_collisions")
            if k in r
        ],
    )
    for ax in axes:  # the collisions' legend: the paper's numbers, where it has any
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_scenarios(samples: Mapping[str, tuple], path: str, title: str | None = None) -> str:
    """One sample of each start layout: {scenario: (robots (N, 2), goals (N, 2), w)}, the
    square [0, w]² outlined."""
    rows, cols = grid_shape(len(samples))
    fig = new_figure(3.4 * cols, 3.4 * rows)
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
