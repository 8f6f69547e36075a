"""The animation of one simulation (`animate_rollout`): robots, goals, collisions, coverage
and the communication edges frame by frame, as a GIF (`write_gif`: of an evaluation's
cell or a training's rollout)."""

from __future__ import annotations

import math
import os

import numpy as np
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.lines import Line2D

from umpjax.reporting import charts
from umpjax.sim.world import WorldParams
from umpjax.storage import workdirs

_MIN_ROBOT_PIXELS = 5  # animations draw robots at least this wide
# Animations: the communication edges are drawn up to this many robots; above it a frame
# would be mostly edges, and finding them costs O(N²) per frame.
EDGES_MAX_N = 1000
# Animations draw at most this many robot-frames (robots × frames): larger teams get a
# larger stride, so that a GIF of 10,000 robots takes seconds, not minutes.
MAX_ROBOT_FRAMES = 100_000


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


def _gif_figure(
    width: float, radius: float, coverage_radius: float, edges: bool, left_out: list[str]
):
    """(figure, axes) of an animation: the square [0, width]² in metres with its scale
    bar, the legend below, and under it what the frames leave out."""
    fig = charts.new_figure(5.2, 5.9)
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.17, top=0.93)
    ax = fig.add_subplot()
    ax.set_xlim(0, width)
    ax.set_ylim(0, width)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    _scale_bar(ax, width)
    _gif_legend(fig, edges, radius, coverage_radius)
    if left_out:
        fig.text(0.5, 0.005, "; ".join(left_out), ha="center", va="bottom", fontsize=6)
    return fig, ax


def _gif_artists(ax, first: np.ndarray, goals: np.ndarray, radius: float, width: float, dpi: int):
    """(edges, goal marks, robots): what every frame of an animation redraws, the robots
    at `first`, their positions (N, 2) of the first frame."""
    n = goals.shape[0]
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
        offsets=first,
        offset_transform=ax.transData,
        facecolors="tab:blue",
        edgecolors="none",
    )
    ax.add_collection(robots)
    return edges, goal_marks, robots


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
    left_out = [f"one frame every {stride} steps (N = {n})"] if stride > requested else []
    if not draw_edges:
        left_out.append(f"edges not drawn above N = {EDGES_MAX_N}")
    fig, ax = _gif_figure(width, radius, coverage_radius, draw_edges, left_out)
    edges, goal_marks, robots = _gif_artists(ax, positions[0], goals, radius, width, dpi)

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


def write_gif(
    name: str, params: WorldParams, positions: np.ndarray, goals: np.ndarray, workdir: str
) -> str:
    """One recorded simulation of a cell as `rollout_<name>.gif`.

    positions: `(T+1, N, 2)`; goals: `(N, 2)`.
    """
    return animate_rollout(
        positions,
        goals,
        params.radius,
        params.coverage_radius,
        params.width,
        params.k,
        os.path.join(workdir, f"rollout_{name}.gif"),
        dt=params.dt,
        title=f"{charts.policy_label(name)} · N={params.n_agents} · ρ={params.density:g}",
    )
