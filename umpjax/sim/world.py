"""The simulated world of the paper (§II): N robots, N unlabeled goals, a w × w square.

Everything here is a pure function of arrays and a static, hashable `WorldParams`, so it
can be jitted, vmapped over simulations and scanned over time. A change of N or k
recompiles; a change of seed never does.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jraph

from umpjax.sim.neighbors import (
    CELL_LIST_MIN_N,
    NEIGHBOR_CELLS,
    k_nearest,
    nearest,
    pairwise_distances,
    squared_distances,
    uses_grid,
)

# Random sequential adsorption: each new point draws this many uniform candidates at once
# and keeps the first one that respects the separation.
_SAMPLING_CANDIDATES = 128
# Placed points one bucket of the sampler's hashed grid holds (`_place_separated_hashed`).
_BUCKET_SLOTS = 8
# Candidates the hashed sampler checks before all of them (at the paper's densities the
# first is clear about 95 % of the time).
_FIRST_CANDIDATES = 8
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


class Layout(NamedTuple):
    """A start layout (docs/design.md §3; Jumanji's `Generator`): where the robots and the
    goals of a simulation are sampled. `WorldParams.scenario` names one of `LAYOUTS`."""

    # (key, params, width, goals) -> (N, candidates, 2): the sampling candidates of the
    # robots (goals=False) or of the goals in the square [0, width]².
    candidates: Callable[..., jax.Array]
    # Fractions of the square's area that the robots' and the goals' regions cover: a
    # region's packing fraction is the square's divided by it, which bounds the layout's
    # largest feasible density (`WorldParams`).
    region: tuple[float, float] = (1.0, 1.0)
    # A layout of groups names its group's size after an underscore (`clusters_C`): what
    # the size is called ("cluster size"); None for a layout without one.
    sized: str | None = None


# Start layout name -> its `Layout`, filled by `register_layout` (the built-in ones at the
# end of this module).
LAYOUTS: dict[str, Layout] = {}


def register_layout(name: str, layout: Layout) -> Layout:
    if name in LAYOUTS:
        raise ValueError(f"start layout {name!r}: registered already")
    LAYOUTS[name] = layout
    return layout


def layouts_allowed() -> str:
    """The start layouts, as the one-line error lists them."""
    return ", ".join(
        f"{name}_C (C the {layout.sized}, dividing n_agents)" if layout.sized else name
        for name, layout in LAYOUTS.items()
    )


def _sized_layout(scenario: str) -> tuple[str, str] | None:
    """(layout name, size text) of a name '<layout>_<size>' of a sized layout, else None."""
    for name, layout in LAYOUTS.items():
        if layout.sized and scenario.startswith(f"{name}_"):
            return name, scenario[len(name) + 1 :]
    return None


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
        sized = _sized_layout(name) if isinstance(name, str) else None
        if sized:
            layout, size = sized
            _require(
                size.isdigit() and int(size) >= 1 and self.n_agents % int(size) == 0,
                f"scenario={name!r}: the {LAYOUTS[layout].sized} after '{layout}_' must be "
                f"an integer >= 1 that divides n_agents={self.n_agents}",
            )
            return
        _require(
            name in LAYOUTS and not LAYOUTS[name].sized,
            f"scenario={name!r}: unknown; allowed: {layouts_allowed()}",
        )

    @property
    def layout(self) -> Layout:
        """The `Layout` of `scenario`."""
        sized = _sized_layout(self.scenario)
        return LAYOUTS[sized[0] if sized else self.scenario]

    @property
    def cluster_size(self) -> int | None:
        """C of a sized scenario (`clusters_C`), else None."""
        sized = _sized_layout(self.scenario)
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
    """

    positions: jax.Array
    goals: jax.Array
    velocity: jax.Array
    t: jax.Array
    feasible: jax.Array


class Sensing(NamedTuple):
    """What each robot perceives (§II-B). observation: (N, 2(1+2k)), its goals those of
    `WorldParams.goal_sensing`; neighbors: (N, k) its k nearest other robots, nearest
    first (the graph's in-edges); nearest_goals: (N, k) its k nearest goals, nearest
    first (what the baselines plan with, whatever the sensing)."""

    observation: jax.Array
    neighbors: jax.Array
    nearest_goals: jax.Array


def place_separated(candidates: jax.Array, min_separation: float):
    """Random sequential adsorption over given candidates (n, C, 2): point i is the first of
    its C candidates that clears all points placed before it, a `fori_loop` over points
    without a Python loop or PRNG work inside. Returns (points (n, 2), ok ()), ok False
    if some point found no clear candidate.

    From `CELL_LIST_MIN_N` points a candidate is checked against the points of the 3 × 3
    cells around it on a hashed grid instead of all points placed before it, with the
    same result (docs/design.md §3)."""
    if uses_grid(candidates.shape[0]) and min_separation > 0:
        return _place_separated_hashed(candidates, min_separation)
    return _place_separated_all_pairs(candidates, min_separation)


def _place_separated_all_pairs(candidates: jax.Array, min_separation: float, count=None):
    """count: how many points to place (a traced bound allowed; None: all)."""
    n = candidates.shape[0]

    def place(i, carry):
        points, ok = carry
        d2 = squared_distances(candidates[i], points)
        clear = (d2 >= min_separation**2) | (jnp.arange(n) >= i)[None, :]
        good = jnp.all(clear, axis=1)
        choice = jnp.argmax(good)
        return points.at[i].set(candidates[i, choice]), ok & good[choice]

    init = (jnp.zeros((n, 2), jnp.float32), jnp.array(True))
    return jax.lax.fori_loop(0, n if count is None else count, place, init)


def hash_grid_size(n_points: int) -> int:
    """Buckets per side of the sampler's hashed grid: about 4 buckets a point."""
    return 2 * math.ceil(math.sqrt(n_points))


def _place_separated_hashed(candidates: jax.Array, min_separation: float):
    """`_place_separated_all_pairs` on a hashed grid. Cells have side s(1 + 10⁻³) >= s, so
    every placed point closer than s to a candidate lies in the 3 × 3 cells around the
    candidate's. Cell (i, j) of the unbounded plane is stored in bucket (i mod G, j mod G),
    each bucket holding up to `_BUCKET_SLOTS` placed points (a cell holds at most 4
    points s apart; the rest are points of the cells folded onto it); empty slots are at
    infinity. The squared distances are the all-pairs ones, float for float, so the
    choices are equal; if a bucket ever overflows, the simulation is sampled again on all
    pairs (a `while_loop` that does not run when none overflows). The slots are two flat
    coordinate arrays: under vmap XLA's CPU gathers and scatters of that shape run about
    six times faster than on a (buckets, slots, 2) table. A point that finds its bucket
    full is written to one spare slot past the last bucket (never read): an
    out-of-bounds write dropped by `mode="drop"` made XLA rewrite the whole table at
    every point, and so did a table of counts per bucket: O(N²) in all (62 s at N = 64,000
    against 18 s at 32,000)."""
    n, per_point = candidates.shape[:2]
    size = hash_grid_size(n)
    cell = min_separation * (1 + 1e-3)
    slots = jnp.arange(_BUCKET_SLOTS)
    first_few = min(_FIRST_CANDIDATES, per_point)
    empty = size * size * _BUCKET_SLOTS  # the spare slot past the last bucket's

    def cell_of(points):  # (..., 2) -> (..., 2) int32 cells of the unbounded plane
        return jnp.floor(points / cell).astype(jnp.int32)

    def bucket(ij):  # (..., 2) cells -> (...,) bucket ids
        return jnp.mod(ij[..., 0], size) * size + jnp.mod(ij[..., 1], size)

    def place(i, carry):
        slot_x, slot_y, full, points, ok = carry
        options = candidates[i]  # (C, 2)

        def clear(options):  # (c, 2) -> (c,) bool: no placed point closer than s
            around = bucket(cell_of(options)[:, None, :] + NEIGHBOR_CELLS[None])  # (c, 9)
            near = (around[..., None] * _BUCKET_SLOTS + slots).reshape(len(options), -1)
            dx = options[:, 0:1] - slot_x[near]
            dy = options[:, 1:2] - slot_y[near]
            return jnp.all(dx * dx + dy * dy >= min_separation**2, axis=1)

        # The first candidates first: where one of them is clear, the first clear one is
        # the choice of all C; else all C are checked (a loop of at most one iteration,
        # which under vmap runs only if some simulation needs it).
        first = clear(options[:first_few])
        good = jnp.concatenate([first, jnp.zeros(per_point - first_few, bool)])
        good = jax.lax.while_loop(
            lambda c: c[0], lambda c: (jnp.array(False), clear(options)), (~jnp.any(first), good)
        )[1]
        choice = jnp.argmax(good)
        point = options[choice]
        home = bucket(cell_of(point))
        # A bucket fills its slots in order: the points it holds are its finite slots.
        taken = jnp.sum(jnp.isfinite(slot_x[home * _BUCKET_SLOTS + slots]))
        at = jnp.where(taken < _BUCKET_SLOTS, home * _BUCKET_SLOTS + taken, empty)
        return (
            slot_x.at[at].set(point[0], mode="promise_in_bounds"),
            slot_y.at[at].set(point[1], mode="promise_in_bounds"),
            full | (taken >= _BUCKET_SLOTS),
            points.at[i].set(point),
            ok & good[choice],
        )

    init = (
        jnp.full(empty + 1, jnp.inf, jnp.float32),
        jnp.full(empty + 1, jnp.inf, jnp.float32),
        jnp.array(False),
        jnp.zeros((n, 2), jnp.float32),
        jnp.array(True),
    )
    _, _, overflow, points, ok = jax.lax.fori_loop(0, n, place, init)

    def again(state):
        # Its trip count is in the carry: XLA would otherwise hoist the loop-invariant
        # all-pairs sampler out of this loop and run it always (seen under vmap).
        points, ok = _place_separated_all_pairs(candidates, min_separation, state[2])
        return points, ok, jnp.zeros_like(state[2])

    redo = jnp.where(overflow, n, 0)
    points, ok, _ = jax.lax.while_loop(lambda s: s[2] > 0, again, (points, ok, redo))
    return points, ok


def _in_disk(key: jax.Array, shape: tuple, r0, r1) -> jax.Array:
    """Points area-uniform in the annulus r0 <= r <= r1 about the origin: shape + (2,)."""
    radius_key, angle_key = jax.random.split(key)
    r = jnp.sqrt(jax.random.uniform(radius_key, shape, minval=r0**2, maxval=r1**2))
    angle = jax.random.uniform(angle_key, shape, maxval=2 * jnp.pi)
    return jnp.stack([r * jnp.cos(angle), r * jnp.sin(angle)], axis=-1)


def _in_strip(key: jax.Array, shape: tuple, width, x0: float, x1: float) -> jax.Array:
    """Points uniform in [x0·w, x1·w] × [0, w]: shape + (2,)."""
    unit = jax.random.uniform(key, shape + (2,))
    return width * jnp.stack([x0 + (x1 - x0) * unit[..., 0], unit[..., 1]], axis=-1)


def _cluster_radius(size: int, min_separation: float) -> float:
    """Radius of a cluster of `size` points: 2·s·sqrt(C), a packing fraction of 1/16."""
    return 2.0 * min_separation * math.sqrt(size)


def scenario_candidates(key: jax.Array, params: WorldParams, width, goals: bool) -> jax.Array:
    """The sampling candidates (N, C, 2) of the robots (goals=False) or the goals of
    `params.scenario` in the square [0, width]² (docs/design.md §3)."""
    return params.layout.candidates(key, params, width, goals)


def _candidates_shape(params: WorldParams) -> tuple[int, int]:
    return (params.n_agents, _SAMPLING_CANDIDATES)


def _uniform(key: jax.Array, params: WorldParams, width, goals: bool) -> jax.Array:
    return jax.random.uniform(key, _candidates_shape(params) + (2,), maxval=width)


def _gaussian_uniform(key: jax.Array, params: WorldParams, width, goals: bool) -> jax.Array:
    """Robots normal about the centre (σ = s·sqrt(N) per coordinate), goals uniform."""
    if goals:
        return _uniform(key, params, width, goals)
    spread = params.min_separation * math.sqrt(params.n_agents)
    center = jnp.full((2,), 0.5) * width
    return center + spread * jax.random.normal(key, _candidates_shape(params) + (2,))


def _circle(key: jax.Array, params: WorldParams, width, goals: bool) -> jax.Array:
    """Robots in the annulus 3w/16 .. 5w/16 about the centre, goals uniform."""
    if goals:
        return _uniform(key, params, width, goals)
    center = jnp.full((2,), 0.5) * width
    return center + _in_disk(key, _candidates_shape(params), 3 * width / 16, 5 * width / 16)


def _two_lines(key: jax.Array, params: WorldParams, width, goals: bool) -> jax.Array:
    """Robots in the strip of width w/4 on the left, goals in the one on the right."""
    x0, x1 = (0.75, 1.0) if goals else (0.0, 0.25)
    return _in_strip(key, _candidates_shape(params), width, x0, x1)


def _clusters(key: jax.Array, params: WorldParams, width, goals: bool) -> jax.Array:
    """N / C clusters of C robots (and of C goals), each a disk about a uniform centre."""
    center_key, offset_key = jax.random.split(key)
    size = params.cluster_size
    centers = jax.random.uniform(center_key, (params.n_agents // size, 2), maxval=width)
    offsets = _in_disk(
        offset_key, _candidates_shape(params), 0.0, _cluster_radius(size, params.min_separation)
    )
    return jnp.repeat(centers, size, axis=0)[:, None, :] + offsets


def reset(key: jax.Array, params: WorldParams, width: jax.Array | None = None) -> State:
    """Samples robots and goals of the scenario (each set separated; robot-goal pairs
    unconstrained).

    width: the square's side as a traced value, overriding params.width, so that one
    compiled rollout serves every density of a team size (nothing else uses ρ).
    """
    width = params.width if width is None else width
    robot_key, goal_key = jax.random.split(key)
    positions, ok_robots = place_separated(
        scenario_candidates(robot_key, params, width, goals=False), params.min_separation
    )
    goals, ok_goals = place_separated(
        scenario_candidates(goal_key, params, width, goals=True), params.min_separation
    )
    return State(
        positions=positions,
        goals=goals,
        velocity=jnp.zeros_like(positions),
        t=jnp.array(0, jnp.int32),
        feasible=ok_robots & ok_goals,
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
    neighbors = nearest(x, x, params.k, exclude_self=True)
    nearest_goals = nearest(state.goals, x, params.k, exclude_self=False)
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


# The start layouts of docs/design.md §3, by name: evaluate.py's `--config.scenario`.
register_layout("uniform", Layout(_uniform))
register_layout("gaussian_uniform", Layout(_gaussian_uniform))
register_layout("circle", Layout(_circle, (math.pi * (5**2 - 3**2) / 16**2, 1.0)))
register_layout("two_lines", Layout(_two_lines, (0.25, 0.25)))
register_layout("clusters", Layout(_clusters, sized="cluster size"))
