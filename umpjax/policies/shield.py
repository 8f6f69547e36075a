"""The safety shield (not in the paper): a filter between a learned actor and the world that
keeps each robot from closing on the robots it observes faster than half the free gap.

Robot i observes the offsets r_ij = x_j − x_i of its k nearest robots (the last 2k
entries of o_i, §II-B). For each, with d = ‖r_ij‖ and n = r_ij / d, the speed at which i
may approach j within one step is

    a_ij = max(0, d − d_min) / (2 Δt),        d_min = 2R + margin,

and the part of u_i along n beyond it is removed: u_i ← u_i − max(0, u_i·n − a_ij) n.
When i and j observe each other, each takes at most half of the gap, so their distance
after the step stays ≥ d_min: no pair closer than 2R, the collision of Table I. Removing
a component never lengthens u_i (‖u − e n‖ ≤ ‖u‖ for 0 ≤ e ≤ u·n), so the speed limit
of eq. 4 holds; motion away from or across a neighbour is untouched. The k half-planes
are applied in turn, `passes` times (a later one can give back a little of an earlier
one's cut where two conflict); then, where a conflict left some u_i·n above its a_ij,
u_i is scaled down by the smallest a_ij / (u_i·n) among them, so that every observed
robot's bound holds exactly (u = 0 meets them all, as a_ij ≥ 0). The filter reads only
o_i, so it is as decentralized as the actor, and it is piecewise linear, so APG
differentiates through it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Shield(NamedTuple):
    """A shield's geometry: `distance` d_min = 2R + margin (m), `dt` the step Δt (s)."""

    distance: float
    dt: float
    passes: int = 2


def robot_offsets(observation: jax.Array) -> jax.Array:
    """The offsets x_j − x_i of the k observed robots: (..., 2(1+2k)) -> (..., k, 2)."""
    k = (observation.shape[-1] - 2) // 4
    return observation[..., -2 * k :].reshape(*observation.shape[:-1], k, 2)


def filter_action(shield: Shield, action: jax.Array, observation: jax.Array) -> jax.Array:
    """The shielded velocities: action (..., 2), observation (..., 2(1+2k)) of the same
    robots -> (..., 2)."""
    offsets = robot_offsets(observation)
    distance = jnp.linalg.norm(offsets, axis=-1)  # (..., k)
    normal = offsets / jnp.maximum(distance, 1e-12)[..., None]
    allowed = jnp.maximum(distance - shield.distance, 0.0) / (2.0 * shield.dt)
    for _ in range(shield.passes):
        for j in range(offsets.shape[-2]):
            toward = jnp.sum(action * normal[..., j, :], axis=-1)
            excess = jnp.maximum(toward - allowed[..., j], 0.0)
            action = action - excess[..., None] * normal[..., j, :]
    toward = jnp.sum(action[..., None, :] * normal, axis=-1)  # (..., k)
    over = toward > allowed
    ratio = jnp.where(over, allowed / jnp.where(over, toward, 1.0), 1.0)
    return action * jnp.min(ratio, axis=-1, keepdims=True)


def maybe_filter(shield: Shield | None, action: jax.Array, observation: jax.Array):
    """`filter_action`, or `action` as it is without a shield."""
    return action if shield is None else filter_action(shield, action, observation)
