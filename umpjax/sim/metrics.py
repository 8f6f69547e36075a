"""Scores of a simulation (§II, docs/design.md §5): coverage, discounted coverage, collisions,
and the per-robot reward of eq. 17 that TD3 learns from; and the registry of the numbers
each evaluated simulation gets (`METRICS`, `register_metric`).

A metric is one `Metric`: its score at every step, how a simulation's steps make its one
number, and its column in the tables. The rollout records every registered score
(`rollout.scores`), `rollout.summarize` makes the numbers, and evaluation's rows, the
paired differences and the tables (`umpjax.reporting.stats`, `umpjax.reporting.tables`)
take the names from here.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from umpjax.sim.neighbors import count_within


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


class Metric(NamedTuple):
    """A number of each evaluated simulation (Table I's columns)."""

    # The name of its score at each step, `Trajectory.steps[series]` (c(t): "coverage").
    series: str
    # (positions (N, 2), goals (N, 2), world params) -> (): the score at one step.
    step: Callable[[jax.Array, jax.Array, Any], jax.Array]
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
        lambda positions, goals, params: coverage(positions, goals, params.coverage_radius),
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
        lambda positions, goals, params: pair_collisions(positions, 2 * params.radius),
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
        lambda positions, goals, params: pair_collisions(positions, 4 * params.radius),
        _summed,
        "near (pair-steps < 4R)",
        2,
        False,
    ),
)
