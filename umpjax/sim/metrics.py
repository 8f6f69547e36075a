"""Scores of a simulation (§II, docs/design.md §5): coverage, discounted coverage, collisions,
and the per-robot reward of eq. 17 that TD3 learns from; and the registry of the numbers
each evaluated simulation gets (`METRICS`, `register_metric`).

A metric is one `Metric`: its score at every step (of a `Scene`, which computes what the
scores share once a state), how a simulation's steps make its one number, and its column
in the tables. The rollout records every registered score
(`rollout.scores`), `rollout.summarize` makes the numbers, and evaluation's rows, the
paired differences and the tables (`umpjax.reporting.stats`, `umpjax.reporting.tables`)
take the names from here.
"""

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from umpjax.sim.neighbors import count_grid, count_within, counts_within, uses_grid


def coverage(positions: jax.Array, goals: jax.Array, coverage_radius: float) -> jax.Array:
    """c(t) (eq. 7): fraction of goals with some robot strictly closer than R_c.

    positions, goals: (N, 2) -> ().
    """
    return jnp.mean(count_within(positions, goals, coverage_radius, exclude_self=False) > 0)


def robot_collisions(positions: jax.Array, threshold: float) -> jax.Array:
    """p_i(t) (eq. 8): for each robot, how many others are closer than `threshold` (2R).

    positions: (N, 2) -> (N,) int32.
    """
    return count_within(positions, positions, threshold, exclude_self=True)


def pair_collisions(positions: jax.Array, threshold: float) -> jax.Array:
    """Unordered robot pairs closer than `threshold`: how Table I counts. (N, 2) -> ()."""
    return jnp.sum(robot_collisions(positions, threshold)) // 2


def reward(
    positions: jax.Array,
    goals: jax.Array,
    assignment: jax.Array,
    radius: float,
    alpha: float,
    beta: float,
) -> jax.Array:
    """Eq. 17: r_i = exp(−d_i²/β²) − α·p_i(t), d_i = ||x_i − g_σ(i)|| for the LSAP σ, p_i
    the robots closer than 2R (eq. 8).

    positions, goals: (N, 2); assignment: (N,) goal of each robot -> (N,).
    """
    d2 = jnp.sum((positions - goals[assignment]) ** 2, axis=-1)
    return jnp.exp(-d2 / beta**2) - alpha * robot_collisions(positions, 2 * radius)


def discounted_coverage(coverage_over_time: jax.Array, gamma: float) -> jax.Array:
    """C(Π) of eq. 10 for one simulation: Σ_t γ^t c(t) / Σ_t γ^t, t = 0..T.

    coverage_over_time: (..., T+1) -> (...).
    """
    weights = gamma ** jnp.arange(coverage_over_time.shape[-1], dtype=jnp.float32)
    return jnp.sum(coverage_over_time * weights, axis=-1) / jnp.sum(weights)


# The collision radii the tables count, in robot radii R: collisions (2R) and near
# collisions (4R).
COLLISION_RADII = (2, 4)


class Scene:
    """One state as the metrics read it, `positions` (N, 2), `goals` (N, 2) and the world's
    `params`, with what the registered scores share computed once (cached properties,
    traced once where the rollout scores a state): from `CELL_LIST_MIN_N` robots one
    count grid of the robots serves the coverage and both collision counts, which count
    in one pass (three grids and passes cost about twice as much at 10⁶ robots)."""

    def __init__(self, positions: jax.Array, goals: jax.Array, params: Any):
        self.positions, self.goals, self.params = positions, goals, params

    @functools.cached_property
    def _grid(self):
        if not uses_grid(self.positions.shape[0]):
            return None
        radius = max(max(COLLISION_RADII) * self.params.radius, self.params.coverage_radius)
        cover = jnp.concatenate([self.positions, self.goals])
        return count_grid(self.positions, cover, radius)

    @functools.cached_property
    def covered(self) -> jax.Array:
        """(N,) bool: the goals some robot is strictly closer to than R_c (eq. 7)."""
        radii = (self.params.coverage_radius,)
        return counts_within(self.positions, self.goals, radii, False, self._grid)[0] > 0

    @functools.cached_property
    def close_robots(self) -> dict[int, jax.Array]:
        """p_i(t) (eq. 8) at each of `COLLISION_RADII` (in R): (N,) int32 each, the other
        robots closer than that to each robot."""
        radii = tuple(c * self.params.radius for c in COLLISION_RADII)
        counts = counts_within(self.positions, self.positions, radii, True, self._grid)
        return dict(zip(COLLISION_RADII, counts, strict=True))


class Metric(NamedTuple):
    """A number of each evaluated simulation (Table I's columns)."""

    # The name of its score at each step, `Trajectory.steps[series]` (c(t): "coverage").
    series: str
    # (scene) -> (): the score at one step, of a `Scene` (its positions (N, 2), goals
    # (N, 2), world params, and the counts the registered scores share).
    step: Callable[[Scene], jax.Array]
    # (scores over t = 0..T (..., T+1), world params) -> (...): the simulation's number.
    total: Callable[[jax.Array, Any], jax.Array]
    label: str  # its column in the tables
    digits: int  # its decimals there
    paired: bool  # the tables show its paired difference to the reference policy


# Name -> metric, in the order of the tables' columns and of results.json's fields.
METRICS: dict[str, Metric] = {}


def register_metric(name: str, metric: Metric) -> Metric:
    """Adds `metric` as `name` (a results.json field) to `METRICS`."""
    if name in METRICS or metric.series in {m.series for m in METRICS.values()}:
        raise ValueError(f"metric {name!r} (series {metric.series!r}): registered already")
    METRICS[name] = metric
    return metric


def _summed(per_step: jax.Array, params) -> jax.Array:
    return jnp.sum(per_step, axis=-1)


register_metric(
    "discounted_coverage",
    Metric(
        "coverage",
        lambda scene: jnp.mean(scene.covered),
        lambda per_step, params: discounted_coverage(per_step, params.gamma),
        "discounted coverage",
        3,
        True,
    ),
)
register_metric(  # unordered pairs closer than 2R, summed over t = 0..T
    "collisions",
    Metric(
        "collisions",
        lambda scene: jnp.sum(scene.close_robots[2]) // 2,
        _summed,
        "collisions (pair-steps < 2R)",
        2,
        True,
    ),
)
register_metric(  # closer than 4R, likewise
    "near_collisions",
    Metric(
        "near_collisions",
        lambda scene: jnp.sum(scene.close_robots[4]) // 2,
        _summed,
        "near (pair-steps < 4R)",
        2,
        False,
    ),
)
