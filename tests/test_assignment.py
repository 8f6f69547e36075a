"""Tests of the auction LSAP solver against scipy's linear_sum_assignment (the oracle).

Shapes are kept to a few fixed ones, and the jitted solvers are shared, so that the whole
file compiles a handful of times.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import linear_sum_assignment

from umpjax.solver.assignment import auction

REL_TOL = 1e-4
auction_jit = jax.jit(auction, static_argnames=("max_iters",))


def geometric(rng, batch, n, squared=False, width=10.0):
    """Robots and goals uniform in a width x width square; Euclidean (or squared) cost."""
    robots = rng.uniform(0, width, (batch, n, 2))
    goals = rng.uniform(0, width, (batch, n, 2))
    d = np.linalg.norm(robots[:, :, None] - goals[:, None], axis=-1)
    return (d**2 if squared else d).astype(np.float32)


def total(cost, assignment):
    rows = np.flatnonzero(assignment >= 0)
    return float(cost[rows, assignment[rows]].sum())


def check_square(cost, result):
    """Valid permutation, converged, and cost within the gap bound and 1e-4 of optimum."""
    cost = np.asarray(cost, np.float64)
    a = np.asarray(result.assignment)
    assert sorted(a.tolist()) == list(range(cost.shape[0]))
    assert bool(result.converged)
    r, c = linear_sum_assignment(cost)
    opt = cost[r, c].sum()
    gap = total(cost, a) - opt
    # float32 rounding of the cost itself adds ~n ulp of slack to the bound.
    tol = float(result.gap_bound) + 1e-6 * np.abs(cost).max() * cost.shape[0]
    assert gap <= tol, (gap, float(result.gap_bound))
    assert gap <= REL_TOL * abs(opt) + 1e-5 * np.abs(cost).max()


def check_partial(cost, row_valid, col_valid, result):
    """Rectangular/masked: a partial injection of max cardinality with optimal cost."""
    a = np.asarray(result.assignment)
    n, m = cost.shape
    assert np.all(a[~row_valid] == -1)
    used = a[a >= 0]
    assert len(set(used.tolist())) == len(used)
    assert np.all(col_valid[used])
    sub = np.asarray(cost, np.float64)[np.ix_(row_valid, col_valid)]
    k = min(sub.shape)
    assert len(used) == k
    assert bool(result.converged)
    if k:
        r, c = linear_sum_assignment(sub)
        opt = sub[r, c].sum()
        scale = np.abs(sub).max() + 1e-30
        assert total(np.asarray(cost, np.float64), a) - opt <= REL_TOL * abs(opt) + 1e-5 * scale


@pytest.mark.parametrize("n", [1, 2, 5, 17, 30, 100])
@pytest.mark.parametrize("squared", [False, True])
def test_geometric_against_scipy(n, squared):
    rng = np.random.default_rng(n)
    costs = geometric(rng, 4, n, squared)
    result = auction_jit(costs)
    for b in range(4):
        check_square(costs[b], jax.tree.map(lambda x: x[b], result))


def hard_cases(n=16):
    """A batch of (n, n) degenerate problems: ties, equal costs, duplicates, scales."""
    rng = np.random.default_rng(0)
    cases = {
        "all_equal": np.ones((n, n)),
        "zeros": np.zeros((n, n)),
        "integer_ties": rng.integers(0, 3, (n, n)).astype(float),
        "duplicate_goals": np.repeat(geometric(rng, 1, n // 4)[0][:, :1], 1, 1),
        "clustered": None,
        "scale_1e-3": 1e-3 * geometric(rng, 1, n)[0],
        "scale_1e4": 1e4 * geometric(rng, 1, n)[0],
        "negative": -geometric(rng, 1, n)[0] - 100.0,
        "rank_one": np.outer(np.arange(n), np.arange(n)).astype(float),
    }
    goals = rng.uniform(0, 10, (n // 4, 2)).repeat(4, axis=0)  # 4 identical copies each
    robots = rng.uniform(0, 10, (n, 2))
    cases["duplicate_goals"] = np.linalg.norm(robots[:, None] - goals[None], axis=-1)
    centers = rng.uniform(0, 10, (2, 2))
    robots = centers[rng.integers(0, 2, n)] + 1e-3 * rng.normal(size=(n, 2))
    goals = centers[rng.integers(0, 2, n)] + 1e-3 * rng.normal(size=(n, 2))
    cases["clustered"] = np.linalg.norm(robots[:, None] - goals[None], axis=-1) ** 2
    return list(cases), np.stack([cases[k] for k in cases]).astype(np.float32)


def test_hard_cases():
    names, costs = hard_cases()
    result = auction_jit(costs)
    for b, name in enumerate(names):
        one = jax.tree.map(lambda x: x[b], result)
        a = np.asarray(one.assignment)
        assert sorted(a.tolist()) == list(range(costs.shape[1])), name
        assert bool(one.converged), name
        r, c = linear_sum_assignment(costs[b].astype(np.float64))
        opt = costs[b].astype(np.float64)[r, c].sum()
        scale = np.abs(costs[b]).max() + 1e-30
        gap = total(costs[b].astype(np.float64), a) - opt
        assert gap <= REL_TOL * abs(opt) + 1e-5 * scale, (name, gap, opt)
        assert gap <= float(one.gap_bound) + 1e-6 * scale * costs.shape[1], name


def test_float64_input_and_unbatched():
    cost = geometric(np.random.default_rng(3), 1, 17)[0].astype(np.float64)
    check_square(cost, auction_jit(cost))


@pytest.mark.parametrize("shape", [(4, 3), (3, 4), (13, 12)])
def test_rectangular(shape):
    rng = np.random.default_rng(sum(shape))
    cost = rng.uniform(0, 10, shape).astype(np.float32)
    result = auction_jit(cost)
    check_partial(cost, np.ones(shape[0], bool), np.ones(shape[1], bool), result)


@pytest.mark.parametrize("shape", [(4, 3), (13, 12)])
def test_rectangular_masked_batch(shape):
    rng = np.random.default_rng(7)
    b = 64
    cost = rng.uniform(0, 10, (b, *shape)).astype(np.float32)
    row_valid = rng.random((b, shape[0])) < 0.7
    col_valid = rng.random((b, shape[1])) < 0.7
    result = auction_jit(cost, row_valid=row_valid, col_valid=col_valid)
    for i in range(b):
        check_partial(cost[i], row_valid[i], col_valid[i], jax.tree.map(lambda x: x[i], result))


HYP_SIZE = 12


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, HYP_SIZE),
    m=st.integers(1, HYP_SIZE),
    seed=st.integers(0, 2**31 - 1),
    integer=st.booleans(),
    log_scale=st.floats(-3, 4),
)
def test_hypothesis_masked(n, m, seed, integer, log_scale):
    """Random (n, m) problems embedded in a fixed 12 x 12 shape with masks."""
    rng = np.random.default_rng(seed)
    cost = np.full((HYP_SIZE, HYP_SIZE), 1e3, np.float32)  # junk outside the masks
    sub = rng.integers(0, 5, (n, m)) if integer else rng.uniform(0, 1, (n, m))
    rows = np.sort(rng.choice(HYP_SIZE, n, replace=False))
    cols = np.sort(rng.choice(HYP_SIZE, m, replace=False))
    cost[np.ix_(rows, cols)] = sub * 10.0**log_scale
    row_valid = np.isin(np.arange(HYP_SIZE), rows)
    col_valid = np.isin(np.arange(HYP_SIZE), cols)
    result = auction_jit(cost, row_valid=row_valid, col_valid=col_valid)
    check_partial(cost, row_valid, col_valid, result)


def test_warm_start_same_optimum_fewer_bids():
    rng = np.random.default_rng(11)
    n = 100
    robots = rng.uniform(0, 10, (n, 2))
    goals = rng.uniform(0, 10, (n, 2))

    def cost(r):
        return np.linalg.norm(r[:, None] - goals[None], axis=-1).astype(np.float32)

    cold = auction_jit(cost(robots))
    moved = robots + 0.05 * rng.normal(size=robots.shape) / np.sqrt(2)
    warm = auction_jit(cost(moved), init_prices=cold.prices, init_assignment=cold.assignment)
    recold = auction_jit(cost(moved))
    check_square(cost(moved), warm)
    assert int(warm.iterations) < int(recold.iterations) // 2


def test_max_iters_not_converged_still_permutation():
    costs = geometric(np.random.default_rng(5), 4, 30)
    result = auction_jit(costs, max_iters=5)
    assert not np.any(np.asarray(result.converged))
    assert np.all(np.isinf(np.asarray(result.gap_bound)))
    for a in np.asarray(result.assignment):
        assert sorted(a.tolist()) == list(range(30))


def test_batched_matches_per_problem():
    costs = geometric(np.random.default_rng(9), 6, 17).reshape(2, 3, 17, 17)
    result = auction_jit(costs)
    assert result.assignment.shape == (2, 3, 17)
    assert result.converged.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            one = auction_jit(costs[i, j])
            np.testing.assert_array_equal(one.assignment, result.assignment[i, j])


def test_inside_scan_and_vmap():
    costs = jnp.asarray(geometric(np.random.default_rng(13), 6, 17))

    @jax.jit
    def rollout(costs):
        def step(carry, cost):
            prices, assignment = carry
            r = auction(cost, init_prices=prices, init_assignment=assignment)
            return (r.prices, r.assignment), r

        init = (jnp.zeros(17), jnp.full(17, -1, jnp.int32))
        return jax.lax.scan(step, init, costs)[1]

    scanned = rollout(costs)
    vmapped = jax.jit(jax.vmap(lambda c: auction(c)))(costs)
    for b in range(6):
        check_square(costs[b], jax.tree.map(lambda x: x[b], scanned))
        check_square(costs[b], jax.tree.map(lambda x: x[b], vmapped))
