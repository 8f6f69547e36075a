"""Scores of a simulation (§II, docs/design.md §5): coverage, discounted coverage, collisions,
and the per-robot reward of eq. 17 that TD3 learns from."""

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
