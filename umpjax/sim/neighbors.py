"""Neighbour search: all-pairs for small teams, an exact cell list for large ones
(docs/design.md §20).

The world asks two questions of point sets, every step: the k nearest points of each
query (sensing, §4) and how many points lie closer than a radius (collisions and
coverage, §5). All-pairs answers cost N² time and memory; at N = 10,000 one N × N float32
matrix is 400 MB per simulation. Above `CELL_LIST_MIN_N` robots the world answers them
on a uniform grid instead: the points are sorted by cell (`cell_order`), and each query
looks at the 3 × 3 cells around its own, three runs of three cells in the cell order, one
point of each run per iteration of a loop that runs as many times as the longest run
holds points. The queries are visited in the order of their cells too, and the points
are read from a copy in cell order, so that neighbouring queries read neighbouring
memory: at 10⁶ robots, visited in the order of their indices (random in space), nearly
every read missed the caches. The answers equal the all-pairs ones exactly, ties included
(nearest first, ties to the lower index):

- a count within r uses cells of side >= r, so every point closer than r is in the block;
- a k-nearest answer is accepted where its k-th distance is below the cell side (every
  point outside the block is at least that far); the rows where it is not (about 0.5 %
  of them at the grid's occupancy of 3, more in a sparse corner) search the 5 × 5 cells
  around their own, a few rows at a time, accepted where the k-th distance is below two
  cell sides; the rows still open (a far-away set) are recomputed against all points.
  Both loops do not run at all when no row needs them.

Nothing has a capacity: a grid with all points in one cell is slow, never wrong.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# Teams of at least this many robots use the cell list; smaller ones all-pairs, which is
# faster there (measured on the 2-core CPU: docs/design.md §20).
CELL_LIST_MIN_N = 1000
# Mean points per cell of the grid (its side is chosen from the point count).
_OCCUPANCY = 3.0
# The same for a count within a radius (collisions, coverage), whose radius is a small
# fraction of the side at `_OCCUPANCY`: smaller cells leave fewer points outside the
# radius to read, more cells cost more to count and sum (10⁶ points: the three scores
# of a step 360 ms at 0.3, 466 ms at 0.5 and 843 ms at 3; docs/experiments.md).
_COUNT_OCCUPANCY = 0.3
# Relative slack on the cell side against rounding of the cell assignment.
_SLACK = 1e-3
# Rows of a k-nearest answer searched per iteration of the middle pass (the 5 × 5 block).
_MIDDLE_ROWS = 64
# Rows of a k-nearest answer recomputed against all points per iteration of the fallback.
_FALLBACK_ROWS = 64
_NO_INDEX = jnp.iinfo(jnp.int32).max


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


def _self_mask(n: int) -> jax.Array:
    return jnp.where(jnp.eye(n, dtype=bool), jnp.inf, 0.0)


# --------------------------------------------------------------------------- the cell list


class Grid(NamedTuple):
    """Points sorted into a size × size grid of square cells of side `cell` from `lo`."""

    lo: jax.Array  # (2,)
    cell: jax.Array  # ()
    order: jax.Array  # (N,) point indices sorted by cell
    starts: jax.Array  # (size², ) position in `order` of each cell's first point
    counts: jax.Array  # (size², ) points per cell
    size: int  # static
    sorted_points: jax.Array  # (N, 2) points[order]
    sorted_ids: jax.Array | None  # (N,) the points' ids in cell order; None: their indices

    def slot_ids(self) -> jax.Array:
        """(N,) the id of the point at each place of the cell order."""
        return self.order if self.sorted_ids is None else self.sorted_ids


def grid_size(n_points: int, occupancy: float = _OCCUPANCY) -> int:
    """Cells per side for n points: about `occupancy` points per cell on average."""
    return max(1, int(math.sqrt(n_points / occupancy)))


def _cell_of(x: jax.Array, grid: Grid) -> jax.Array:
    """(..., 2) -> (..., 2) int32 cell coordinates, clipped to the grid."""
    ij = jnp.floor((x - grid.lo) / grid.cell).astype(jnp.int32)
    return jnp.clip(ij, 0, grid.size - 1)


def build_grid(
    points: jax.Array,
    cover: jax.Array,
    min_cell: float = 0.0,
    occupancy: float = _OCCUPANCY,
    ids: jax.Array | None = None,
) -> Grid:
    """The grid of `points` (N, 2) over the bounding square of `cover` (M, 2): every point
    and query that will use it, about `occupancy` points per cell where they are spread
    over the square. Cells have side >= min_cell (a count radius). ids: (N,) the points'
    ids (`nearest`), None: their indices."""
    size = grid_size(points.shape[0], occupancy)
    lo = jnp.min(cover, axis=0)
    extent = jnp.max(jnp.max(cover, axis=0) - lo)
    cell = jnp.maximum(extent / size * (1 + 1e-6), max(min_cell * (1 + _SLACK), 1e-6))
    empty = Grid(lo, cell, None, None, None, size, None, None)
    cells = _cell_id(points, empty)
    order = cell_order(cells)
    counts = jnp.zeros(size * size, jnp.int32).at[cells].add(1)
    return empty._replace(
        order=order,
        starts=jnp.cumsum(counts) - counts,
        counts=counts,
        sorted_points=points[order],
        sorted_ids=None if ids is None else ids[order],
    )


def spatial_order(points: jax.Array) -> jax.Array:
    """(N,) int32: the points' indices in the order of their cells (`build_grid` over the
    points' own square, cells in row-major order): points near in space near in the order."""
    return build_grid(points, points).order


def cell_order(ids: jax.Array) -> jax.Array:
    """(M,) int32: `jnp.argsort(ids, stable=True)` for ids >= 0, as one sort of 64-bit
    keys (id · 2³² + index).

    XLA's CPU backend sorts one array of numbers with its own fast sort, and an argsort
    (the keys and their indices, two arrays) with a comparison function it calls per
    pair: at 10⁶ cell ids, 74 ms against 370–510 ms. The keys are distinct, so their
    order is the stable one."""
    with jax.enable_x64(True):
        keys = (ids.astype(jnp.int64) << 32) | jnp.arange(ids.shape[0], dtype=jnp.int64)
        return (jax.lax.sort(keys, is_stable=False) & 0xFFFFFFFF).astype(jnp.int32)


def _cell_id(x: jax.Array, grid: Grid) -> jax.Array:
    """(M, 2) -> (M,) int32 row-major id of each point's cell."""
    ij = _cell_of(x, grid)
    return ij[:, 0] * grid.size + ij[:, 1]


def _query_order(grid: Grid, queries: jax.Array, are_points: bool) -> jax.Array:
    """(M,) the queries' indices sorted by cell (the grid's `order` when they are its
    points)."""
    if are_points:
        return grid.order
    return cell_order(_cell_id(queries, grid))


def _scatter(values: jax.Array, places: jax.Array) -> jax.Array:
    """out[places[j]] = values[j], for `places` a permutation of 0 … N − 1."""
    return jnp.zeros_like(values).at[places].set(values, unique_indices=True)


def _unsort(values: jax.Array, order: jax.Array) -> jax.Array:
    """values[j] is the answer of query order[j] -> the answers in query order."""
    return _scatter(values, order)


def _block(reach: int) -> np.ndarray:
    """(c, 2) offsets of the (2·reach + 1)² cells around a cell. NumPy, not jnp: a jnp
    constant at import would start the XLA backend before jax.distributed.initialize can
    run (umpjax.runtime.devices)."""
    steps = range(-reach, reach + 1)
    return np.array([(dx, dy) for dx in steps for dy in steps], np.int32)


# The 3 × 3 cells around a cell (the start sampler's hashed grid reads them).
NEIGHBOR_CELLS = _block(1)
# The middle pass's reach: every point outside the (2·reach + 1)² cells around a query's
# own is at least `reach` cell sides from it. 2 (5 × 5 cells) resolves every row of a
# uniform set (docs/experiments.md, "A million robots": no row of 10⁶ at density 1 is
# left for the fallback); 3 (7 × 7) would cost twice the cells per row.
_MIDDLE_REACH = 2


def _scan_block(grid: Grid, queries: jax.Array, visit, init, reach: int = 1):
    """Folds `visit(acc, index (M, c), valid (M, c), distance (M, c))` over the grid's
    points in the (2·reach + 1)² cells around each query's own (by default its 3 × 3).

    The block is c = 2·reach + 1 runs of cells: consecutive cells of a grid row have
    consecutive ids, so their points are one run of the cell order. Each iteration reads
    one point of each run, and the loop runs as many times as the longest run holds
    points: at the grid's occupancy of 3 a run of three cells holds 9 points on average,
    which a loop over single cells (c = 9, as many iterations as the fullest cell holds,
    about 13 at 10⁶ points) reads 117 slots for."""
    n, size = grid.order.shape[0], grid.size
    ij = _cell_of(queries, grid)
    rows = ij[:, :1] + np.arange(-reach, reach + 1)[None]  # (M, c)
    row = jnp.clip(rows, 0, size - 1) * size
    first = row + jnp.maximum(ij[:, 1:] - reach, 0)
    last = row + jnp.minimum(ij[:, 1:] + reach, size - 1)
    start = grid.starts[first]
    count = jnp.where((rows >= 0) & (rows < size), grid.starts[last] + grid.counts[last] - start, 0)

    def body(slot, acc):
        at = jnp.minimum(start + slot, n - 1)
        index = grid.slot_ids()[at]
        p = grid.sorted_points[at]  # (M, c, 2)
        dx = queries[:, None, 0] - p[..., 0]
        dy = queries[:, None, 1] - p[..., 1]
        return visit(acc, index, slot < count, jnp.sqrt(dx * dx + dy * dy))

    return jax.lax.fori_loop(0, jnp.max(count), body, init)


def _insert(nearest, distance: jax.Array, index: jax.Array):
    """`nearest`, the k smallest (distance, index) pairs of each row in lexicographic
    order (a tuple of k distances (M,) and one of k indices (M,)), with the pair
    (distance, index) (M,) inserted: one compare-and-swap per place, every row at once.
    Pairs (inf, `_NO_INDEX`) are empty places."""
    ds, js = list(nearest[0]), list(nearest[1])
    for place in range(len(ds)):
        before = (distance < ds[place]) | ((distance == ds[place]) & (index < js[place]))
        ds[place], distance = (
            jnp.where(before, distance, ds[place]),
            jnp.where(before, ds[place], distance),
        )
        js[place], index = jnp.where(before, index, js[place]), jnp.where(before, js[place], index)
    return tuple(ds), tuple(js)


def grid_k_nearest(
    points: jax.Array, queries: jax.Array, k: int, exclude_self: bool, grid: Grid
) -> jax.Array:
    """(M, k) indices of the k nearest points of each query, nearest first, ties to the
    lower id (the grid's ids, `nearest`): `k_nearest` of the all-pairs distances, exactly.
    exclude_self: queries are the points themselves, and a point is not its own neighbour.

    Three passes, each exact where it accepts a row: the 3 × 3 cells around every query
    (accepted where the k-th distance is below one cell side), the 5 × 5 cells around
    the rows it left, `_MIDDLE_ROWS` of them per iteration (below two sides), and all
    points for the rows still open, `_FALLBACK_ROWS` per iteration."""
    return k_nearest_passes(points, queries, k, exclude_self, grid)[0]


def k_nearest_passes(
    points: jax.Array, queries: jax.Array, k: int, exclude_self: bool, grid: Grid
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`grid_k_nearest`'s answer (M, k), and which rows (M,) bool went to its middle
    pass and which to the all-points fallback (for tests and benchmarks). The passes
    rank and return the grid's ids, which the answer maps back to indices."""
    m, n = queries.shape[0], points.shape[0]
    ids = grid.sorted_ids
    # With ids: the index of each id, and the points in the order of their ids.
    index_of = None if ids is None else _scatter(grid.order, ids)
    by_id = points if ids is None else _scatter(grid.sorted_points, ids)
    # The passes see the queries in cell order: row j is query order[j].
    order = _query_order(grid, queries, exclude_self)
    queries = queries[order]

    def in_block(rows, at, reach):
        """(R, k) distances and indices of the k nearest points to `at` (R, 2), the
        queries of rows `rows` (R,), in the (2·reach + 1)² cells around each's own."""
        own = grid.slot_ids()[jnp.minimum(rows, m - 1)][:, None]  # with exclude_self

        def visit(nearest, index, valid, distance):
            valid = valid & (index != own) if exclude_self else valid
            distance, index = (
                jnp.where(valid, distance, jnp.inf),
                jnp.where(valid, index, _NO_INDEX),
            )
            for run in range(index.shape[1]):
                nearest = _insert(nearest, distance[:, run], index[:, run])
            return nearest

        r = rows.shape[0]
        empty = ((jnp.full(r, jnp.inf),) * k, (jnp.full(r, _NO_INDEX, jnp.int32),) * k)
        distances, indices = _scan_block(grid, at, visit, empty, reach)
        return jnp.stack(distances, axis=1), jnp.stack(indices, axis=1)

    distance, index = in_block(jnp.arange(m), queries, 1)
    exact = distance[:, k - 1] < grid.cell * (1 - _SLACK)

    # The middle pass: the open rows, listed once (padded with m to whole iterations).
    middle = ~exact
    padded = -(-m // _MIDDLE_ROWS) * _MIDDLE_ROWS
    open_rows = jnp.nonzero(middle, size=padded, fill_value=m)[0].astype(jnp.int32)
    n_open = jnp.sum(middle)

    def widen(state):
        start, index, exact = state
        todo = jax.lax.dynamic_slice(open_rows, (start,), (_MIDDLE_ROWS,))
        d, i = in_block(todo, queries[jnp.minimum(todo, m - 1)], _MIDDLE_REACH)
        done = jnp.where(d[:, k - 1] < _MIDDLE_REACH * grid.cell * (1 - _SLACK), todo, m)
        index = index.at[done].set(i, mode="drop")
        return start + _MIDDLE_ROWS, index, exact.at[done].set(True, mode="drop")

    _, index, exact = jax.lax.while_loop(
        lambda s: s[0] < n_open, widen, (jnp.int32(0), index, exact)
    )
    fallback = ~exact

    def recompute(state):
        index, exact = state
        todo = jnp.nonzero(~exact, size=_FALLBACK_ROWS, fill_value=m)[0]
        d = pairwise_distances(queries[jnp.minimum(todo, m - 1)], by_id)
        if exclude_self:
            own = grid.slot_ids()[jnp.minimum(todo, m - 1)]
            d = d + jnp.where(jnp.arange(n)[None, :] == own[:, None], jnp.inf, 0.0)
        index = index.at[todo].set(k_nearest(d, k), mode="drop")
        return index, exact.at[todo].set(True, mode="drop")

    index, _ = jax.lax.while_loop(lambda s: ~jnp.all(s[1]), recompute, (index, exact))
    index = index if index_of is None else index_of[index]
    return _unsort(index, order), _unsort(middle, order), _unsort(fallback, order)


def count_grid(points: jax.Array, cover: jax.Array, radius: float) -> Grid:
    """The grid of `points` that `grid_counts_within` counts on for radii up to `radius`:
    cells of side >= radius, about `_COUNT_OCCUPANCY` points a cell; cover as in
    `build_grid`."""
    return build_grid(points, cover, radius, _COUNT_OCCUPANCY)


def grid_counts_within(
    points: jax.Array, queries: jax.Array, radii: tuple[float, ...], exclude_self: bool, grid: Grid
) -> tuple[jax.Array, ...]:
    """(M,) int32 for each radius: points strictly closer than it to each query, in one
    pass over the grid (its cells must have side >= every radius, `count_grid`)."""
    order = _query_order(grid, queries, exclude_self)
    own = order[:, None]

    def visit(counts, index, valid, distance):
        valid = valid & (index != own) if exclude_self else valid
        return tuple(
            count + jnp.sum(valid & (distance < r), axis=1, dtype=jnp.int32)
            for count, r in zip(counts, radii, strict=True)
        )

    init = tuple(jnp.zeros(queries.shape[0], jnp.int32) for _ in radii)
    counts = _scan_block(grid, queries[order], visit, init)
    return tuple(_unsort(count, order) for count in counts)


# --------------------------------------------------------------------------- the dispatch


def uses_grid(n_points: int) -> bool:
    return n_points >= CELL_LIST_MIN_N


def nearest(
    points: jax.Array,
    queries: jax.Array,
    k: int,
    exclude_self: bool,
    ids: jax.Array | None = None,
) -> jax.Array:
    """(M, k) indices of the k nearest points of each query, nearest first, ties to the
    lower id; exclude_self: queries are the points, none its own neighbour. ids: (N,) a
    permutation of 0 … N − 1, each point's id (`world.State.ids`); None: the indices.
    The answers of points stored in any order with their ids are then the same."""
    if not uses_grid(points.shape[0]):
        d = pairwise_distances(queries, points)
        d = d + _self_mask(points.shape[0]) if exclude_self else d
        if ids is None:
            return k_nearest(d, k)
        index_of = _scatter(jnp.arange(ids.shape[0], dtype=ids.dtype), ids)
        return index_of[k_nearest(d[:, index_of], k)]
    cover = jnp.concatenate([points, queries]) if not exclude_self else points
    return grid_k_nearest(points, queries, k, exclude_self, build_grid(points, cover, ids=ids))


def counts_within(
    points: jax.Array,
    queries: jax.Array,
    radii: tuple[float, ...],
    exclude_self: bool,
    grid: Grid | None = None,
) -> tuple[jax.Array, ...]:
    """(M,) int32 for each radius: points strictly closer than it to each query;
    exclude_self as in `nearest`. grid: a `count_grid` of the points whose cover holds the
    queries and whose cells are >= every radius, to share between counts (None: built
    here); only read from `CELL_LIST_MIN_N` points."""
    if not uses_grid(points.shape[0]):
        d = pairwise_distances(queries, points)
        others = ~jnp.eye(points.shape[0], dtype=bool)
        closer = [d < r if not exclude_self else (d < r) & others for r in radii]
        return tuple(jnp.sum(close, axis=1, dtype=jnp.int32) for close in closer)
    if grid is None:
        cover = jnp.concatenate([points, queries]) if not exclude_self else points
        grid = count_grid(points, cover, max(radii))
    return grid_counts_within(points, queries, radii, exclude_self, grid)


def count_within(
    points: jax.Array, queries: jax.Array, radius: float, exclude_self: bool
) -> jax.Array:
    """(M,) int32: points strictly closer than `radius` to each query; exclude_self as in
    `nearest`."""
    return counts_within(points, queries, (radius,), exclude_self)[0]
