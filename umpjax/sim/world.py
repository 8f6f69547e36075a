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

from umpjax.sim import layouts
from umpjax.sim.neighbors import (
    CELL_LIST_MIN_N,
    k_nearest,
    nearest,
    pairwise_distances,
    spatial_order,
    uses_grid,
)

# Longest rollout accepted (500 times the paper's T = 200): per-step outputs of longer ones
# fill memory without a word.
MAX_HORIZON = 100_000
# What a robot's k observed goals are (`WorldParams.goal_sensing`, docs/design.md §4).
GOAL_SENSING = ("nearest", "free")
# Area fraction (of disks of diameter `min_separation`) above which sequential sampling
# with that many candidates can run out of room; denser requests are refused up front.
_MAX_PACKING_FRACTION = 0.2
# Added to the distance of a goal another robot holds (`free_goals`), in metres.
_HELD_OFFSET = 1e4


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
    goal_sensing: str = "nearest"
    coverage_radius: float = 0.2
    gamma: float = 0.99
    scenario: str = "uniform"
    comm_interval: float = 0.0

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
            self.goal_sensing in GOAL_SENSING,
            f"goal_sensing={self.goal_sensing!r}: allowed: {', '.join(GOAL_SENSING)}",
        )
        _require(
            self.goal_sensing == "nearest" or not uses_grid(self.n_agents),
            f"goal_sensing={self.goal_sensing!r}: ranks every goal for every robot, so it "
            f"takes n_agents < {CELL_LIST_MIN_N} (n_agents={self.n_agents}); use 'nearest'",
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
        steps = self.comm_interval / self.dt if isinstance(self.comm_interval, (int, float)) else -1
        _require(
            steps >= 0 and math.isfinite(steps) and abs(steps - round(steps)) < 1e-6,
            f"comm_interval={self.comm_interval!r}: must be 0 (every step) or a positive "
            f"multiple of dt={self.dt}",
        )
        self._check_scenario()
        fraction = self.n_agents * math.pi * (self.min_separation / 2) ** 2 / self.width**2
        region = self.layout.region
        if fraction / min(region) > _MAX_PACKING_FRACTION:
            max_density = (
                _MAX_PACKING_FRACTION * min(region) / (math.pi * (self.min_separation / 2) ** 2)
            )
            where = (
                "at this density"
                if self.scenario == "uniform"
                else (f"at this density in the scenario {self.scenario!r}")
            )
            raise ValueError(
                f"density={self.density!r}: robots {self.min_separation} m apart cannot be "
                f"sampled {where} (packing fraction {fraction / min(region):.2f} > "
                f"{_MAX_PACKING_FRACTION}); use density <= {max_density:.2f} or a smaller "
                f"min_separation"
            )

    def _check_scenario(self):
        name = self.scenario
        sized = layouts.sized_layout(name) if isinstance(name, str) else None
        if sized:
            layout, size = sized
            _require(
                size.isdigit() and int(size) >= 1 and self.n_agents % int(size) == 0,
                f"scenario={name!r}: the {layouts.LAYOUTS[layout].sized} after '{layout}_' must be "
                f"an integer >= 1 that divides n_agents={self.n_agents}",
            )
            return
        _require(
            name in layouts.LAYOUTS and not layouts.LAYOUTS[name].sized,
            f"scenario={name!r}: unknown; allowed: {layouts.layouts_allowed()}",
        )

    @property
    def layout(self) -> layouts.Layout:
        """The `Layout` of `scenario`."""
        sized = layouts.sized_layout(self.scenario)
        return layouts.LAYOUTS[sized[0] if sized else self.scenario]

    @property
    def cluster_size(self) -> int | None:
        """C of a sized scenario (`clusters_C`), else None."""
        sized = layouts.sized_layout(self.scenario)
        return int(sized[1]) if sized else None

    @property
    def comm_steps(self) -> int:
        """Steps between communication rounds (0: messages cross the graph every step)."""
        return round(self.comm_interval / self.dt)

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

    `ids`, `goal_ids`: (N,) int32, the number of the robot and of the goal each row
    holds, a permutation of 0 … N − 1 by which the sensing breaks ties of distance
    (`neighbors.nearest`); None: the row. `reset` stores a large team in the order of its
    cells with the numbers of its sample, so that the same world gives the same numbers
    in either order.
    """

    positions: jax.Array
    goals: jax.Array
    velocity: jax.Array
    t: jax.Array
    feasible: jax.Array
    ids: jax.Array | None = None
    goal_ids: jax.Array | None = None


class Sensing(NamedTuple):
    """What each robot perceives (§II-B). observation: (N, 2(1+2k)), its goals those of
    `WorldParams.goal_sensing`; neighbors: (N, k) its k nearest other robots, nearest
    first (the graph's in-edges); nearest_goals: (N, k) its k nearest goals, nearest
    first (what the baselines plan with, whatever the sensing)."""

    observation: jax.Array
    neighbors: jax.Array
    nearest_goals: jax.Array


def reset(key: jax.Array, params: WorldParams, width: jax.Array | None = None) -> State:
    """Samples robots and goals of the scenario (each set separated; robot-goal pairs
    unconstrained).

    width: the square's side as a traced value, overriding params.width, so that one
    compiled rollout serves every density of a team size (nothing else uses ρ).

    From `CELL_LIST_MIN_N` robots each set is stored in the order of its cells
    (`neighbors.spatial_order`), each row with the number of its sample (`State.ids`):
    robots near in space are then near in memory, so that the messages of the GNN and
    the reads of the cell list hit the caches (a step at 10⁶ robots 1.2–1.3 times faster,
    docs/design.md §20), and the numbers are those of the sample's order.
    """
    width = params.width if width is None else width
    robot_key, goal_key = jax.random.split(key)
    positions, ok_robots = layouts.place_separated(
        layouts.scenario_candidates(robot_key, params, width, goals=False), params.min_separation
    )
    goals, ok_goals = layouts.place_separated(
        layouts.scenario_candidates(goal_key, params, width, goals=True), params.min_separation
    )
    ids = goal_ids = None
    if uses_grid(params.n_agents):
        ids, goal_ids = spatial_order(positions), spatial_order(goals)
        positions, goals = positions[ids], goals[goal_ids]
    return State(
        positions=positions,
        goals=goals,
        velocity=jnp.zeros_like(positions),
        t=jnp.array(0, jnp.int32),
        feasible=ok_robots & ok_goals,
        ids=ids,
        goal_ids=goal_ids,
    )


def clip_speed(action: jax.Array, max_speed: float) -> jax.Array:
    """Rescales each velocity (N, 2) to norm <= max_speed (eq. 4), keeping its direction.

    The norm of a zero velocity is taken of a stand-in (the double `where`), so its
    gradient is finite there; every value is the plain norm's."""
    moving = jnp.any(action != 0, axis=-1, keepdims=True)
    norm = jnp.linalg.norm(jnp.where(moving, action, 1.0), axis=-1, keepdims=True)
    speed = jnp.where(moving, norm, 0.0)
    return action * jnp.minimum(1.0, max_speed / jnp.maximum(speed, 1e-12))


def step(state: State, action: jax.Array, params: WorldParams) -> State:
    """Single-integrator dynamics x <- x + dt·u with u clipped to u_max (eq. 5)."""
    u = clip_speed(action, params.max_speed)
    return state._replace(positions=state.positions + params.dt * u, velocity=u, t=state.t + 1)


def free_goals(positions: jax.Array, goals: jax.Array, k: int, radius: float) -> jax.Array:
    """(N, k) the k nearest goals of each robot that no other robot holds, nearest first
    (`goal_sensing='free'`, docs/design.md §4). Robot m holds goal j when it is the
    robot nearest to j and closer than `radius` (so a goal shared by two robots stays
    with the nearer one); if fewer than k goals are left to a robot, the nearest held
    ones follow, nearest first."""
    d = pairwise_distances(positions, goals)  # (robots, goals)
    holder = jnp.min(d, axis=0, keepdims=True)  # (1, goals): the nearest robot's distance
    held = (holder < radius) & (holder < d)  # by a robot other than the row's
    # Every distance is below the square's diagonal, far below the offset.
    return k_nearest(jnp.where(held, d + _HELD_OFFSET, d), k)


def sense(state: State, params: WorldParams) -> Sensing:
    """Observations and kNN graph of §II-B: o_i = [v_i, g_(1..k) - x_i, x_(1..k) - x_i]."""
    x = state.positions
    n = params.n_agents
    neighbors = nearest(x, x, params.k, exclude_self=True, ids=state.ids)
    nearest_goals = nearest(state.goals, x, params.k, exclude_self=False, ids=state.goal_ids)
    sensed = (
        nearest_goals
        if params.goal_sensing == "nearest"
        else free_goals(x, state.goals, params.k, params.coverage_radius)
    )
    goal_offsets = state.goals[sensed] - x[:, None, :]
    robot_offsets = x[neighbors] - x[:, None, :]
    observation = jnp.concatenate(
        [state.velocity, goal_offsets.reshape(n, -1), robot_offsets.reshape(n, -1)], axis=1
    )
    return Sensing(observation=observation, neighbors=neighbors, nearest_goals=nearest_goals)


def graphs_tuple(
    observation: jax.Array, neighbors: jax.Array, t: jax.Array | None = None
) -> jraph.GraphsTuple:
    """Batched directed kNN graph: robot i receives from each j in neighbors[i] (S_ij = 1).

    observation: (..., N, F), neighbors: (..., N, k) -> one GraphsTuple holding every
    simulation of the leading dims as its own graph, nodes (B·N, F), edges grouped by
    receiver in ascending order. t: the step of each simulation, int (...,), kept as the
    graphs' `globals` (B, 1) for a network that observes time (graph_filter.with_time); None: no
    globals.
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
        globals=None if t is None else jnp.reshape(t, (batch, 1)).astype(jnp.float32),
        n_node=jnp.full((batch,), n, jnp.int32),
        n_edge=jnp.full((batch,), n * k, jnp.int32),
    )


def observe(
    positions: jax.Array,
    goals: jax.Array,
    velocity: jax.Array,
    params: WorldParams,
    t: jax.Array | None = None,
) -> jraph.GraphsTuple:
    """The GNN's input for a batch of world states, (..., N, 2) each, at steps t (...,)
    (None: 0): one GraphsTuple of their observations on their kNN graphs. Replay buffers
    store world states and call this, which costs less memory than storing observations
    and graphs."""
    n = params.n_agents
    flat = [a.reshape(-1, n, 2) for a in (positions, goals, velocity)]
    steps = jnp.zeros(flat[0].shape[0], jnp.int32) if t is None else jnp.reshape(t, (-1,))
    states = State(*flat, t=steps, feasible=jnp.ones_like(steps, dtype=bool))
    sensing = jax.vmap(lambda s: sense(s, params))(states)
    return graphs_tuple(sensing.observation, sensing.neighbors, states.t)
