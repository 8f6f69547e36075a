"""Fig. 2: the training curves of a stage's CSV log (`logs/<stage>.csv`), every numeric
column over epochs with its trailing mean, under the paper's names (`CURVE_TITLES`)."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
from matplotlib.figure import Figure

from umpjax.policies import policy_names
from umpjax.reporting import charts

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
    return charts.save_figure(training_curves_figure(source, window, x, title), path)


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
    return (
        f"{charts.policy_label(name)} training, N = {n_agents}, ρ = {world.get('density', 1.0):g}"
    )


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
    "start_q": "Q of fresh trajectories' first steps, and their return",
    "reward": "reward per robot-step (eq. 9)",
    "actor_lr": "actor learning rate",
    "critic_lr": "critic learning rate",
}


# Columns drawn on another column's panel, dashed, with the label given: TD3's
# Monte-Carlo return beside the critic's Q of the same states (`td3.learner.start_values`).
DRAWN_WITH = {"start_return": ("start_q", "Monte-Carlo return")}


def training_curves_figure(
    source, window: int = 9, x: str = "epoch", title: str | None = None
) -> Figure:
    """Fig. 2: every numeric column of a training log over epochs, one subplot each.

    source: a CSV path (header row, e.g. `epoch,loss,coverage,collisions,...`) or a dict
    {column: values}. Each subplot shows the raw values faintly and their `window`-epoch
    trailing mean (the paper uses 9). A column that never changes gets no panel, only a
    note under the figure ("skipped = 0 throughout"); collisions that span decades are on
    a log scale; a column of `DRAWN_WITH` shares the panel it names. title None:
    `training_title` of a workdir's log.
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
    names = [name for name in columns if name not in constant and name not in DRAWN_WITH]
    if not names:
        raise ValueError(f"plot_training_curves: no column of {source!r} changes over {x!r}")
    rows, cols = charts.grid_shape(len(names))
    fig = charts.new_figure(4.2 * cols, 2.8 * rows)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True)
    for ax, name, color in zip(axes.flat, names, _COLORS * 10):
        values = columns[name]
        ax.plot(steps, values, color=color, alpha=0.3, lw=0.8)
        ax.plot(
            steps, rolling_mean(values, window), color=color, lw=1.8, label=f"{window}-{x} mean"
        )
        for other, (panel, label) in DRAWN_WITH.items():
            if panel == name and other in columns:
                ax.plot(steps, columns[other], color="black", ls="--", lw=1.2, label=label)
                ax.legend(fontsize=7)
        ax.set_title(CURVE_TITLES.get(name, name), fontsize=9)
        ax.grid(alpha=0.3)
        if name == "loss" and np.all(values[np.isfinite(values)] > 0):
            ax.set_yscale("log")
        elif "collisions" in name and np.all(values[np.isfinite(values)] >= 0):
            charts.log_scale_if_decades(ax, values)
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
