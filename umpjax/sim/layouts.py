"""The start layouts of a world (docs/design.md §3): where the robots and the goals of a
simulation are sampled. Each `Layout` is a generator of sampling candidates, registered by
name (`register_layout`, `LAYOUTS`: `WorldParams.scenario`), and `place_separated` keeps
the separation of the points it picks from them (random sequential adsorption, on a
hashed grid from `CELL_LIST_MIN_N` points). Generators take the world's `WorldParams`
(`umpjax.sim.world`, which imports this module) as `params`."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from umpjax.sim.neighbors import NEIGHBOR_CELLS, squared_distances, uses_grid

# Random sequential adsorption: each new point draws this many uniform candidates at once
# and keeps the first one that respects the separation.
_SAMPLING_CANDIDATES = 128
# Placed points one bucket of the sampler's hashed grid holds (`_place_separated_hashed`).
_BUCKET_SLOTS = 8
# Candidates the hashed sampler checks before all of them (at the paper's densities the
# first is clear about 95 % of the time).
_FIRST_CANDIDATES = 8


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
    """Adds `layout` to `LAYOUTS` under `name` (a `WorldParams.scenario`) and returns it;
    ValueError for a name registered already."""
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


def sized_layout(scenario: str) -> tuple[str, str] | None:
    """(layout name, size text) of a name '<layout>_<size>' of a sized layout, else None."""
    for name, layout in LAYOUTS.items():
        if layout.sized and scenario.startswith(f"{name}_"):
            return name, scenario[len(name) + 1 :]
    return None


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


def sampler_block(n_points: int) -> int:
    """Points the hashed sampler places at once (`_place_separated_hashed`): a power of two
    near √n / 8, so that a block's points, random in the square, come closer than the
    separation to each other in about one block of a thousand or fewer at density 1."""
    return 2 ** max(0, int(math.log2(math.sqrt(n_points) / 8)))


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
    against 18 s at 32,000).

    The points are placed `sampler_block` at a time: each takes the first of its first
    candidates that clears the points of the blocks before, and where every point of the
    block found one and none came closer than s to an earlier point of the block, these
    are the choices of one point at a time (an earlier candidate of a point is refused
    by the blocks before, which stay). A block where either fails is placed again one
    point at a time (a loop that does not run for the others). At 10⁶ points a loop
    iteration per point cost 7-11 s a set, the blocks about 5."""
    n, per_point = candidates.shape[:2]
    size = hash_grid_size(n)
    cell = min_separation * (1 + 1e-3)
    slots = jnp.arange(_BUCKET_SLOTS)
    first_few = min(_FIRST_CANDIDATES, per_point)
    empty = size * size * _BUCKET_SLOTS  # the spare slot past the last bucket's
    block = sampler_block(n)

    def cell_of(points):  # (..., 2) -> (..., 2) int32 cells of the unbounded plane
        return jnp.floor(points / cell).astype(jnp.int32)

    def bucket(ij):  # (..., 2) cells -> (...,) bucket ids
        return jnp.mod(ij[..., 0], size) * size + jnp.mod(ij[..., 1], size)

    def clear(options, slot_x, slot_y):  # (..., c, 2) -> (..., c): no placed point closer than s
        around = bucket(cell_of(options)[..., None, :] + NEIGHBOR_CELLS)  # (..., c, 9)
        near = (around[..., None] * _BUCKET_SLOTS + slots).reshape(*options.shape[:-1], -1)
        dx = options[..., 0:1] - slot_x[near]
        dy = options[..., 1:2] - slot_y[near]
        return jnp.all(dx * dx + dy * dy >= min_separation**2, axis=-1)

    def place(i, carry):
        slot_x, slot_y, full, points, ok = carry
        options = candidates[i]  # (C, 2)
        # The first candidates first: where one of them is clear, the first clear one is
        # the choice of all C; else all C are checked (a loop of at most one iteration,
        # which under vmap runs only if some simulation needs it).
        first = clear(options[:first_few], slot_x, slot_y)
        good = jnp.concatenate([first, jnp.zeros(per_point - first_few, bool)])
        good = jax.lax.while_loop(
            lambda c: c[0],
            lambda c: (jnp.array(False), clear(options, slot_x, slot_y)),
            (~jnp.any(first), good),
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

    def place_block(b, carry):
        slot_x, slot_y, full, points, ok = carry
        rows = b * block + jnp.arange(block)
        options = candidates[rows, :first_few]  # (B, f, 2)
        good = clear(options, slot_x, slot_y)  # (B, f)
        chosen = options[jnp.arange(block), jnp.argmax(good, axis=1)]  # (B, 2)
        dx = chosen[:, None, 0] - chosen[None, :, 0]  # a point minus the earlier ones
        dy = chosen[:, None, 1] - chosen[None, :, 1]
        earlier = jnp.tri(block, k=-1, dtype=bool)
        close = jnp.any(earlier & (dx * dx + dy * dy < min_separation**2))
        one_by_one = close | ~jnp.all(jnp.any(good, axis=1))
        # The points of a block that share a bucket fill its slots in their order.
        home = bucket(cell_of(chosen))
        before = jnp.sum(earlier & (home[:, None] == home[None, :]), axis=1)
        taken = jnp.sum(jnp.isfinite(slot_x[home[:, None] * _BUCKET_SLOTS + slots]), axis=1)
        taken = taken + before
        at = jnp.where(one_by_one | (taken >= _BUCKET_SLOTS), empty, home * _BUCKET_SLOTS + taken)
        carry = (
            slot_x.at[at].set(chosen[:, 0], mode="promise_in_bounds"),
            slot_y.at[at].set(chosen[:, 1], mode="promise_in_bounds"),
            full | (~one_by_one & jnp.any(taken >= _BUCKET_SLOTS)),
            points.at[rows].set(chosen, unique_indices=True),
            ok,
        )
        start = b * block
        return jax.lax.fori_loop(start, jnp.where(one_by_one, start + block, start), place, carry)

    init = (
        jnp.full(empty + 1, jnp.inf, jnp.float32),
        jnp.full(empty + 1, jnp.inf, jnp.float32),
        jnp.array(False),
        jnp.zeros((n, 2), jnp.float32),
        jnp.array(True),
    )
    blocks = n // block
    carry = jax.lax.fori_loop(0, blocks, place_block, init)
    _, _, overflow, points, ok = jax.lax.fori_loop(blocks * block, n, place, carry)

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


def scenario_candidates(key: jax.Array, params, width, goals: bool) -> jax.Array:
    """The sampling candidates (N, C, 2) of the robots (goals=False) or the goals of
    `params.scenario` in the square [0, width]² (docs/design.md §3)."""
    return params.layout.candidates(key, params, width, goals)


def _candidates_shape(params) -> tuple[int, int]:
    return (params.n_agents, _SAMPLING_CANDIDATES)


def _uniform(key: jax.Array, params, width, goals: bool) -> jax.Array:
    return jax.random.uniform(key, _candidates_shape(params) + (2,), maxval=width)


def _gaussian_uniform(key: jax.Array, params, width, goals: bool) -> jax.Array:
    """Robots normal about the centre (σ = s·sqrt(N) per coordinate), goals uniform."""
    if goals:
        return _uniform(key, params, width, goals)
    spread = params.min_separation * math.sqrt(params.n_agents)
    center = jnp.full((2,), 0.5) * width
    return center + spread * jax.random.normal(key, _candidates_shape(params) + (2,))


def _circle(key: jax.Array, params, width, goals: bool) -> jax.Array:
    """Robots in the annulus 3w/16 .. 5w/16 about the centre, goals uniform."""
    if goals:
        return _uniform(key, params, width, goals)
    center = jnp.full((2,), 0.5) * width
    return center + _in_disk(key, _candidates_shape(params), 3 * width / 16, 5 * width / 16)


def _two_lines(key: jax.Array, params, width, goals: bool) -> jax.Array:
    """Robots in the strip of width w/4 on the left, goals in the one on the right."""
    x0, x1 = (0.75, 1.0) if goals else (0.0, 0.25)
    return _in_strip(key, _candidates_shape(params), width, x0, x1)


def _clusters(key: jax.Array, params, width, goals: bool) -> jax.Array:
    """N / C clusters of C robots (and of C goals), each a disk about a uniform centre."""
    center_key, offset_key = jax.random.split(key)
    size = params.cluster_size
    centers = jax.random.uniform(center_key, (params.n_agents // size, 2), maxval=width)
    offsets = _in_disk(
        offset_key, _candidates_shape(params), 0.0, _cluster_radius(size, params.min_separation)
    )
    return jnp.repeat(centers, size, axis=0)[:, None, :] + offsets


# The start layouts of docs/design.md §3, by name: evaluate.py's `--config.scenario`.
register_layout("uniform", Layout(_uniform))
register_layout("gaussian_uniform", Layout(_gaussian_uniform))
register_layout("circle", Layout(_circle, (math.pi * (5**2 - 3**2) / 16**2, 1.0)))
register_layout("two_lines", Layout(_two_lines, (0.25, 0.25)))
register_layout("clusters", Layout(_clusters, sized="cluster size"))
