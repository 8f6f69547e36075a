"""The simulated world of the paper (§II): N robots, N unlabeled goals, a w × w square.

Everything here is a pure function of arrays and a static, hashable `WorldParams`, so it
can be jitted, vmapped over simulations and scanned over time. A change of N or k
recompiles; a change of seed never does.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jraph

# Random sequential adsorption: each new point draws this many uniform candidates at once
# and keeps the first one that respects the separation.
_SAMPLING_CANDIDATES = 128
# Longest rollout accepted (500 times the paper's T = 200): per-step outputs of longer ones
# fill memory without a word.
MAX_HORIZON = 100_000
# Area fraction (of disks of diameter `min_separation`) above which sequential sampling
# with that many candidates can run out of room; denser requests are refused up front.
_MAX_PACKING_FRACTION = 0.2


@dataclasses.dataclass(frozen=True)
class WorldParams:
    """Static settings of the world (docs/design.md §3). Hashable: a valid static jit argument."""

    n_agents: int = 100
    density: float = 1.0
    radius: float = 0.05
    min_separation: float = 0.2
    dt: float = 0.1
    max_speed: float = 0.5
    horizon: int = 200
    k: int = 3
    coverage_radius: float = 0.2
    gamma: float = 0.99

    def __post_init__(self):
        _require(
            isinstance(self.n_agents, int) and self.n_agents >= 2,
            f"n_agents={self.n_agents!r}: must be an integer >= 2",
        )
        _require(
            isinstance(self.k, int) and 1 <= self.k < self.n_agents,
            f"k={self.k!r}: must be an integer with 1 <= k < n_agents={self.n_agents}",
        )
        _require(
            isinstance(self.horizon, int) and 1 <= self.horizon <= MAX_HORIZON,
            f"horizon={self.horizon!r}: must be an integer between 1 and {MAX_HORIZON}",
        )
        for name in ("density", "radius", "dt", "max_speed", "coverage_radius"):
            value = getattr(self, name)
            _require(
                isinstance(value, (int, float)) and value > 0 and math.isfinite(value),
                f"{name}={value!r}: must be a positive finite number",
            )
        _require(self.min_separation >= 0, f"min_separation={self.min_separation!r}: must be >= 0")
        _require(0 < self.gamma <= 1, f"gamma={self.gamma!r}: must be in (0, 1]")
        fraction = self.n_agents * math.pi * (self.min_separation / 2) ** 2 / self.width**2
        if fraction > _MAX_PACKING_FRACTION:
            max_density = _MAX_PACKING_FRACTION / (math.pi * (self.min_separation / 2) ** 2)
            raise ValueError(
                f"density={self.density!r}: robots {self.min_separation} m apart cannot be "
                f"sampled at this density (packing fraction {fraction:.2f} > "
                f"{_MAX_PACKING_FRACTION}); use density <= {max_density:.2f} or a smaller "
                f"min_separation"
            )

    @property
    def width(self) -> float:
        """Side w of the square, w = sqrt(N / ρ)."""
        return math.sqrt(self.n_agents / self.density)

    @property
    def obs_dim(self) -> int:
        """2(1 + 2k): own velocity, k goals, k robots."""
        return 2 * (1 + 2 * self.k)

    def replace(self, **changes) -> WorldParams:
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_config(cls, config) -> WorldParams:
        """Builds params from any mapping that has (a subset of) the field names."""
        names = {f.name for f in dataclasses.fields(cls)}
        values = {name: config[name] for name in names if name in config}
        for name in ("n_agents", "horizon", "k"):
            if name in values and isinstance(values[name], float) and values[name].is_integer():
                values[name] = int(values[name])
        return cls(**values)


def _require(ok: bool, message: str):
    if not ok:
        raise ValueError(message)


class State(NamedTuple):
    """One simulation. positions, goals, velocity: (N, 2); t: () int32.

    `feasible` records that sampling kept the separation; evaluation refuses a batch
    where it is False rather than report numbers from overlapping starts.
    """

    positions: jax.Array
    goals: jax.Array
    velocity: jax.Array
    t: jax.Array
    feasible: jax.Array


class Sensing(NamedTuple):
    """What each robot perceives (§II-B). observation: (N, 2(1+2k));
    neighbors: (N, k) its k nearest other robots, nearest first (the graph's in-edges);
    nearest_goals: (N, k) its k nearest goals, nearest first."""

    observation: jax.Array
    neighbors: jax.Array
    nearest_goals: jax.Array


def sample_separated(key: jax.Array, n: int, width: float, min_separation: float):
    """n points uniform in [0, width]², pairwise at least `min_separation` apart.

    Random sequential adsorption without a Python loop: a `fori_loop` over points, each
    drawing a block of candidates and keeping the first that clears all earlier points.
    Returns (points (n, 2), ok ()), ok False if some point found no room.
    """
    # All candidates drawn up front: no PRNG work inside the loop, which compiles faster.
    candidates = jax.random.uniform(key, (n, _SAMPLING_CANDIDATES, 2), maxval=width)

    def place(i, carry):
        points, ok = carry
        d2 = squared_distances(candidates[i], points)
        clear = (d2 >= min_separation**2) | (jnp.arange(n) >= i)[None, :]
        good = jnp.all(clear, axis=1)
        choice = jnp.argmax(good)
        return points.at[i].set(candidates[i, choice]), ok & good[choice]

    init = (jnp.zeros((n, 2), jnp.float32), jnp.array(True))
    return jax.lax.fori_loop(0, n, place, init)


def reset(key: jax.Array, params: WorldParams, width: jax.Array | None = None) -> State:
    """Samples robots and goals (each set separated; robot-goal pairs unconstrained).

    width: the square's side as a traced value, overriding params.width, so that one
    compiled rollout serves every density of a team size (nothing else uses ρ).
    """
    width = params.width if width is None else width
    robot_key, goal_key = jax.random.split(key)
    positions, ok_robots = sample_separated(
        robot_key, params.n_agents, width, params.min_separation
    )
    goals, ok_goals = sample_separated(goal_key, params.n_agents, width, params.min_separation)
    return State(
        positions=positions,
        goals=goals,
        velocity=jnp.zeros_like(positions),
        t=jnp.array(0, jnp.int32),
        feasible=ok_robots & ok_goals,
    )


def clip_speed(action: jax.Array, max_speed: float) -> jax.Array:
    """Rescales each velocity (N, 2) to norm <= max_speed (eq. 4), keeping its direction."""
    speed = jnp.linalg.norm(action, axis=-1, keepdims=True)
    return action * jnp.minimum(1.0, max_speed / jnp.maximum(speed, 1e-12))


def step(state: State, action: jax.Array, params: WorldParams) -> State:
    """Single-integrator dynamics x <- x + dt·u with u clipped to u_max (eq. 5)."""
    u = clip_speed(action, params.max_speed)
    return state._replace(positions=state.positions + params.dt * u, velocity=u, t=state.t + 1)


def squared_distances(a: jax.Array, b: jax.Array) -> jax.Array:
    """(..., n, 2), (..., m, 2) -> (..., n, m) squared Euclidean distances.

    Written per coordinate: XLA on CPU fuses this into one loop, while a reduction over a
    trailing axis of size 2 runs about ten times slower.
    """
    dx = a[..., :, None, 0] - b[..., None, :, 0]
    dy = a[..., :, None, 1] - b[..., None, :, 1]
    return dx * dx + dy * dy


def pairwise_distances(a: jax.Array, b: jax.Array) -> jax.Array:
    """(n, 2), (m, 2) -> (n, m) Euclidean distances."""
    return jnp.sqrt(squared_distances(a, b))


def k_nearest(distances: jax.Array, k: int) -> jax.Array:
    """(n, m) -> (n, k) column indices of the k smallest entries of each row, nearest first
    (ties to the lower index).

    k rounds of a row minimum, then the first column holding it: on XLA's CPU backend two
    plain reductions beat `argmin` (a variadic reduction) and `lax.top_k` severalfold.
    """
    columns = jnp.arange(distances.shape[1])
    picked = []
    for _ in range(k):
        nearest = jnp.min(distances, axis=1, keepdims=True)
        j = jnp.min(jnp.where(distances == nearest, columns, distances.shape[1]), axis=1)
        picked.append(j)
        distances = jnp.where(columns == j[:, None], jnp.inf, distances)
    return jnp.stack(picked, axis=1).astype(jnp.int32)


def sense(state: State, params: WorldParams) -> Sensing:
    """Observations and kNN graph of §II-B: o_i = [v_i, g_(1..k) - x_i, x_(1..k) - x_i]."""
    x = state.positions
    n = params.n_agents
    robot_d = pairwise_distances(x, x) + jnp.where(jnp.eye(n, dtype=bool), jnp.inf, 0.0)
    neighbors = k_nearest(robot_d, params.k)
    nearest_goals = k_nearest(pairwise_distances(x, state.goals), params.k)
    goal_offsets = state.goals[nearest_goals] - x[:, None, :]
    robot_offsets = x[neighbors] - x[:, None, :]
    observation = jnp.concatenate(
        [state.velocity, goal_offsets.reshape(n, -1), robot_offsets.reshape(n, -1)], axis=1
    )
    return Sensing(observation=observation, neighbors=neighbors, nearest_goals=nearest_goals)


def graphs_tuple(observation: jax.Array, neighbors: jax.Array) -> jraph.GraphsTuple:
    """Batched directed kNN graph: robot i receives from each j in neighbors[i] (S_ij = 1).

    observation: (..., N, F), neighbors: (..., N, k) -> one GraphsTuple holding every
    simulation of the leading dims as its own graph, nodes (B·N, F), edges grouped by
    receiver in ascending order.
    """
    n, k = neighbors.shape[-2:]
    nodes = observation.reshape(-1, observation.shape[-1])
    nbrs = neighbors.reshape(-1, n, k)
    batch = nbrs.shape[0]
    offsets = (jnp.arange(batch, dtype=jnp.int32) * n)[:, None, None]
    senders = (nbrs + offsets).reshape(-1)
    receivers = jnp.repeat(jnp.arange(batch * n, dtype=jnp.int32), k)
    return jraph.GraphsTuple(
        nodes=nodes,
        edges=None,
        senders=senders,
        receivers=receivers,
        globals=None,
        n_node=jnp.full((batch,), n, jnp.int32),
        n_edge=jnp.full((batch,), n * k, jnp.int32),
    )


def observe(
    positions: jax.Array, goals: jax.Array, velocity: jax.Array, params: WorldParams
) -> jraph.GraphsTuple:
    """The GNN's input for a batch of world states, (..., N, 2) each: one GraphsTuple of
    their observations on their kNN graphs. Replay buffers store world states and call this,
    which costs less memory than storing observations and graphs."""
    n = params.n_agents
    flat = [a.reshape(-1, n, 2) for a in (positions, goals, velocity)]
    t0 = jnp.zeros(flat[0].shape[0], jnp.int32)
    states = State(*flat, t=t0, feasible=jnp.ones_like(t0, dtype=bool))
    sensing = jax.vmap(lambda s: sense(s, params))(states)
    return graphs_tuple(sensing.observation, sensing.neighbors)
