"""The cell list (docs/design.md §20) answers exactly what all-pairs answers: the k nearest
(nearest first, ties to the lower index) and counts within a radius, on random layouts and
adversarial ones (points on cell boundaries, ties, many points in one cell, queries far
from every point)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from umpjax.sim import neighbors as nb

K, RADII = 3, (0.1, 0.2, 0.5)


def _all_pairs(points, queries, exclude_self):
    d = nb.pairwise_distances(queries, points)
    if exclude_self:
        d = d + jnp.where(jnp.eye(points.shape[0], dtype=bool), jnp.inf, 0.0)
    return nb.k_nearest(d, K), [jnp.sum(d < r, axis=1, dtype=jnp.int32) for r in RADII]


def _cell_list(points, queries, exclude_self):
    cover = points if exclude_self else jnp.concatenate([points, queries])
    nearest = nb.grid_k_nearest(points, queries, K, exclude_self, nb.build_grid(points, cover))
    # Each radius alone on a grid at the k-nearest grid's occupancy and at the counts'
    # own (smaller cells), each of side >= the radius; and all radii in one pass on the
    # counts' grid of the largest.
    counts = [
        nb.grid_counts_within(
            points, queries, (r,), exclude_self, nb.build_grid(points, cover, r, occupancy)
        )[0]
        for r in RADII
        for occupancy in (3.0, nb._COUNT_OCCUPANCY)
    ]
    together = nb.count_grid(points, cover, max(RADII))
    return nearest, counts + list(
        nb.grid_counts_within(points, queries, RADII, exclude_self, together)
    )


_ALL_PAIRS = jax.jit(_all_pairs, static_argnums=2)
_CELL_LIST = jax.jit(_cell_list, static_argnums=2)


def _on_cell_boundaries(rng):
    """Points on the lattice of the grid's own cell corners (and a ulp either side)."""
    points = rng.uniform(0, 12, (300, 2)).astype(np.float32)
    grid = nb.build_grid(jnp.asarray(points), jnp.asarray(points))
    lo, cell = np.asarray(grid.lo), np.float32(grid.cell)
    lattice = lo + cell * rng.integers(0, grid.size + 1, (300, 2)).astype(np.float32)
    wiggle = rng.choice([-1, 0, 0, 1], (300, 2))
    lattice = np.nextafter(lattice, lattice + wiggle).astype(np.float32)
    return np.concatenate([points[:2], lattice])  # keep the bounding box, then the lattice


def _layouts():
    rng = np.random.default_rng(0)
    uniform = rng.uniform(0, 20, (400, 2)).astype(np.float32)
    one_cell = np.concatenate(  # 300 points within 0.3 m, two far away stretch the grid
        [rng.uniform(5, 5.3, (300, 2)), [[0.0, 0.0], [40.0, 40.0]]]
    ).astype(np.float32)
    duplicates = np.repeat(rng.uniform(0, 5, (60, 2)), 5, axis=0).astype(np.float32)
    integer_lattice = np.stack(np.meshgrid(np.arange(20), np.arange(15)), -1).reshape(-1, 2)
    return {
        "uniform": (uniform, rng.uniform(0, 20, (350, 2)).astype(np.float32)),
        "cell_boundaries": (_on_cell_boundaries(rng), _on_cell_boundaries(rng)),
        "one_cell": (one_cell, rng.uniform(4.9, 5.4, (302, 2)).astype(np.float32)),
        "duplicates": (duplicates, duplicates[::-1].copy()),
        "integer_lattice": (integer_lattice.astype(np.float32) * 0.1,) * 2,
        # far from every point: most rows need the all-points fallback (more than one pass)
        "far_queries": (uniform, rng.uniform(60, 80, (200, 2)).astype(np.float32)),
    }


@pytest.mark.parametrize("layout", list(_layouts()))
@pytest.mark.parametrize("exclude_self", [True, False])
def test_cell_list_equals_all_pairs_exactly(layout, exclude_self):
    points, queries = _layouts()[layout]
    if exclude_self:
        queries = points
    expected = _ALL_PAIRS(jnp.asarray(points), jnp.asarray(queries), exclude_self)
    got = _CELL_LIST(jnp.asarray(points), jnp.asarray(queries), exclude_self)
    np.testing.assert_array_equal(got[0], expected[0])
    expected_counts = [e for e in expected[1] for _ in range(2)] + list(expected[1])
    assert len(got[1]) == len(expected_counts)
    for g, e in zip(got[1], expected_counts, strict=True):
        np.testing.assert_array_equal(g, e)


def test_cell_order_is_the_stable_argsort():
    """One sort of 64-bit keys gives `argsort(stable=True)`'s permutation, ties (many
    points to a cell) in index order, as int32 under jit and vmap, with x64 off."""
    rng = np.random.default_rng(3)
    ids = jnp.asarray(np.concatenate([rng.integers(0, 50, 5000), [0, 2**30, 49, 0]]), jnp.int32)
    got = jax.jit(nb.cell_order)(ids)
    assert got.dtype == jnp.int32 and not jax.config.jax_enable_x64
    np.testing.assert_array_equal(got, np.argsort(np.asarray(ids), kind="stable"))
    batch = jnp.stack([ids, ids[::-1]])
    np.testing.assert_array_equal(
        jax.jit(jax.vmap(nb.cell_order))(batch)[1], np.argsort(np.asarray(ids[::-1]), kind="stable")
    )


def test_the_dispatch_uses_the_cell_list_from_the_threshold_and_agrees_with_all_pairs():
    n = nb.CELL_LIST_MIN_N
    assert nb.uses_grid(n) and not nb.uses_grid(n - 1)
    rng = np.random.default_rng(1)
    robots = jnp.asarray(rng.uniform(0, np.sqrt(n), (n, 2)).astype(np.float32))
    goals = jnp.asarray(rng.uniform(0, np.sqrt(n), (n, 2)).astype(np.float32))
    got = jax.jit(
        lambda x, g: (
            nb.nearest(x, x, K, True),
            nb.nearest(g, x, K, False),
            nb.count_within(x, x, 0.2, True),
            nb.count_within(x, g, 0.2, False),
        )
    )(robots, goals)
    d_rr = nb.pairwise_distances(robots, robots) + jnp.where(jnp.eye(n, dtype=bool), jnp.inf, 0)
    d_rg = nb.pairwise_distances(goals, robots)
    np.testing.assert_array_equal(got[0], nb.k_nearest(d_rr, K))
    np.testing.assert_array_equal(got[1], nb.k_nearest(nb.pairwise_distances(robots, goals), K))
    np.testing.assert_array_equal(got[2], jnp.sum(d_rr < 0.2, axis=1))
    np.testing.assert_array_equal(got[3], jnp.sum(d_rg < 0.2, axis=1))


def _passes_layout(rng):
    """Points in [0, 64]² on a 16 × 16 grid (cells of side 4): a dense block (exact in
    the 3 × 3 cells), a lattice of spacing 6 (k-th neighbour between one and two sides:
    the middle pass, 4-way ties), one of spacing 10 (beyond two sides: the fallback,
    ties too); queries: some of each, the centres of the lattices' squares (ties at
    3√2 and 5√2) and a band far from every point (more than one fallback iteration)."""
    dense = rng.uniform(0, 16, (720, 2))
    middle = np.stack(np.meshgrid(4 + 6 * np.arange(10), 40 + 6 * np.arange(4)), -1)
    far = np.stack(np.meshgrid(30 + 10 * np.arange(4), 2 + 10 * np.arange(2)), -1)
    corners = [[0.0, 0.0], [64.0, 64.0]]
    points = np.concatenate([dense, middle.reshape(-1, 2), far.reshape(-1, 2), corners])
    queries = np.concatenate(
        [
            rng.uniform(0, 16, (100, 2)),
            (middle[:-1, :-1] + 3).reshape(-1, 2),
            (far[:-1, :-1] + 5).reshape(-1, 2),
            rng.uniform([20, 27], [64, 29], (80, 2)),
            corners,
        ]
    )
    return points.astype(np.float32), queries.astype(np.float32)


@pytest.mark.parametrize("exclude_self", [True, False])
def test_rows_of_the_middle_pass_and_the_fallback_equal_all_pairs_ties_included(exclude_self):
    points, queries = (jnp.asarray(a) for a in _passes_layout(np.random.default_rng(2)))
    if exclude_self:
        queries = points
    cover = points if exclude_self else jnp.concatenate([points, queries])
    grid = nb.build_grid(points, cover)
    assert grid.size == 16 and np.isclose(grid.cell, 4.0)
    got, middle, fallback = jax.jit(nb.k_nearest_passes, static_argnums=(2, 3))(
        points, queries, K, exclude_self, grid
    )
    d = nb.pairwise_distances(queries, points)
    if exclude_self:
        d = d + jnp.where(jnp.eye(points.shape[0], dtype=bool), jnp.inf, 0.0)
    np.testing.assert_array_equal(got, nb.k_nearest(d, K))
    # Both passes ran (without exclude_self, more than one iteration of each), on rows
    # with ties at the k-th distance (the lower index chosen).
    middle, fallback = np.asarray(middle), np.asarray(fallback)
    kth = np.sort(np.asarray(d), axis=1)[:, K - 1 : K + 1]
    tied = kth[:, 0] == kth[:, 1]
    assert not np.any(fallback & ~middle)
    assert np.sum(middle & ~fallback) >= 30 and np.any(tied & middle & ~fallback)
    assert np.any(tied & fallback)
    if not exclude_self:
        assert np.sum(middle) > nb._MIDDLE_ROWS and np.sum(fallback) > nb._FALLBACK_ROWS


def _nearest_by_id(points, queries, ids, exclude_self):
    """The oracle: each row's k smallest (distance, id) pairs, as indices."""
    d = np.array(nb.pairwise_distances(queries, points))
    if exclude_self:
        np.fill_diagonal(d, np.inf)
    return np.stack([np.lexsort((ids, row))[:K] for row in d])


@pytest.mark.parametrize("exclude_self", [True, False])
def test_ties_go_to_the_lower_id_on_both_paths_and_in_every_pass(exclude_self):
    """With ids (a permutation), the answers are those of the points in id order: the
    cell list's three passes (the ties of `_passes_layout` at the k-th distance) and the
    all-pairs path below the threshold."""
    rng = np.random.default_rng(4)
    points, queries = _passes_layout(rng)
    queries = points if exclude_self else queries
    ids = rng.permutation(points.shape[0]).astype(np.int32)
    expected = _nearest_by_id(points, queries, ids, exclude_self)
    by_index = _nearest_by_id(points, queries, np.arange(len(ids)), exclude_self)
    assert not np.array_equal(expected, by_index)
    p, q, i = jnp.asarray(points), jnp.asarray(queries), jnp.asarray(ids)
    cover = p if exclude_self else jnp.concatenate([p, q])
    got = jax.jit(nb.grid_k_nearest, static_argnums=(2, 3))(
        p, q, K, exclude_self, nb.build_grid(p, cover, ids=i)
    )
    np.testing.assert_array_equal(got, expected)
    assert not nb.uses_grid(points.shape[0])
    all_pairs = jax.jit(nb.nearest, static_argnums=(2, 3))(p, q, K, exclude_self, i)
    np.testing.assert_array_equal(all_pairs, expected)
