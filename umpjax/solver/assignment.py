"""Batched auction solver for the linear sum assignment problem (LSAP), in pure JAX.

Minimizes total cost over (partial) permutations with Bertsekas' Gauss-Seidel auction:
one unassigned row ("person") bids per round for its best column ("object"), raising
that column's price by the gap between its best and second-best value plus eps. With
eps-complementary slackness (every assigned row is within eps of its best value) the
final assignment costs at most n * eps more than the optimum. Eps-scaling runs a few
phases with geometrically decreasing eps from a cold start; a warm start reuses the
previous prices and the pairs that still satisfy eps-complementary slackness.

Everything is jit-able, vmap-able and usable inside `lax.scan` (no host callbacks); the
number of bidding rounds is capped, so the solver always terminates.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

# Cost normalization: valid costs are mapped affinely onto [0, 1], so the eps constants
# below are relative to the cost range and float32 behaves the same at every scale.
_DEFAULT_EPS_FINAL = 1e-6  # relative to the cost range; the gap bound is n * this
_DEFAULT_EPS_START = 0.1  # relative to the cost range, cold start
_EPS_FACTOR = 8.0  # eps shrinks by this factor per phase
# Dummy cost of padded rows/columns (normalized units). Any value > 1 + n * eps makes an
# eps-optimal padded solution use as many valid pairs as possible (see `_pad_square`).
_DUMMY_COST = 2.0
# A bid must raise a price by a few ulp, or float32 rounding swallows it and the
# auction stalls; 2**-21 of the price is about 4 ulp.
_ULP_GUARD = 2.0**-21


class AuctionResult(NamedTuple):
    """Output of `auction`; leading dims `...` are the batch dims of the cost."""

    assignment: jax.Array  # (..., n_rows) int32: column of each row, -1 if unassigned
    prices: jax.Array  # (..., n_cols) float32 column prices, for a warm start
    converged: jax.Array  # (...,) bool: all assignable rows assigned, final phase done
    iterations: jax.Array  # (...,) int32 bidding rounds in which this problem bid
    gap_bound: jax.Array  # (...,) float32 bound on cost - optimum; inf if not converged


class _BidState(NamedTuple):
    """Bidding state of a batch of B square problems of size N (normalized units)."""

    prices: jax.Array  # (B, N) float32 column prices
    assign: jax.Array  # (B, N) int32 column of each row, -1 if unassigned
    bids: jax.Array  # (B,) int32 bids made by each problem
    rounds: jax.Array  # () int32 bidding rounds of the batch (each problem bids <= 1)


def _normalize(x, lo, inv):
    """x (B, ...) in normalized units, (x - lo) * inv, for lo and inv of shape (B,).

    The square fast path never materializes a normalized cost matrix: every consumer
    (a bidder's row, the fused eps-CS reductions) normalizes on the fly, the same way.
    """
    shape = (-1,) + (1,) * (x.ndim - 1)
    return (x - lo.reshape(shape)) * inv.reshape(shape)


def _maybe(pred, f, x):
    """`f(x) if pred else x`, computing f only when needed.

    A while_loop of at most one iteration rather than lax.cond: under vmap, cond becomes
    a select that evaluates f for every lane, whereas a batched while_loop runs its body
    only if some lane's pred holds (and keeps x in the others).
    """
    return lax.while_loop(lambda c: c[0], lambda c: (jnp.zeros((), bool), f(c[1])), (pred, x))[1]


def _owners(assign: jax.Array) -> jax.Array:
    """(B, N) assign (-1: none) -> (B, N) owner of each column, -1 if none.

    Duplicate claims go to the highest row index. A scatter-max over (B, N): O(N) per
    problem, several times faster than a dense (N, N) comparison at N = 100.
    """
    b, n = assign.shape
    rows = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (b, n))
    target = jnp.where(assign >= 0, assign, n)  # out of range: dropped
    return (
        jnp.full((b, n), -1, jnp.int32)
        .at[jnp.arange(b, dtype=jnp.int32)[:, None], target]
        .max(rows, mode="drop")
    )


def _cs_slack(cost, lo, inv, prices, assign):
    """(B, N) eps-CS slack of each row: max_j(-cost[i, j] - p[j]) - (own value), >= 0.

    cost (B, N, N) raw, normalized by (lo, inv) inside the reduction; prices (B, N) and
    the slack are in normalized units.
    """
    n = cost.shape[-1]
    value = -_normalize(cost, lo, inv) - prices[:, None, :]
    own = jnp.take_along_axis(value, jnp.clip(assign, 0, n - 1)[..., None], axis=-1)[..., 0]
    return jnp.max(value, axis=-1) - own


def _keep_cs_pairs(cost, lo, inv, prices, assign, eps, unique):
    """Unassign rows that violate eps-complementary slackness (and duplicate claimants).

    cost (B, N, N), prices (B, N), assign (B, N) (-1 allowed), eps (B,). A kept row i
    satisfies -cost[i, a(i)] - p[a(i)] >= max_j(-cost[i, j] - p[j]) - eps. unique
    (static): assign is known to be injective (as after bidding), so the duplicate check
    is skipped. Returns (assign, sum of the kept rows' slack (B,)): when every row is
    kept, that sum is the duality-gap bound of the assignment at these prices.
    """
    n = cost.shape[-1]
    slack = _cs_slack(cost, lo, inv, prices, assign)
    assign = jnp.where((assign >= 0) & (slack <= eps[:, None]), assign, -1)
    if not unique:
        owner = jnp.take_along_axis(_owners(assign), jnp.clip(assign, 0, n - 1), axis=-1)
        assign = jnp.where(owner == jnp.arange(n), assign, -1)
    return assign, jnp.sum(jnp.where(assign >= 0, slack, 0.0), axis=-1)


def _bid_until_assigned(cost, lo, inv, state: _BidState, eps, max_rounds) -> _BidState:
    """Gauss-Seidel bidding at fixed eps until every row is assigned or the cap is hit.

    cost (B, N, N) raw (normalized by lo, inv row by row), eps (B,). Each round, in every
    problem with an unassigned row, its first unassigned row i bids for its best column
    j1 (value w1 = -cost[i, j1] - p[j1], second-best value w2): p[j1] rises by
    w1 - w2 + eps, i.e. to -cost[i, j1] - w2 + eps, and the previous owner of j1 becomes
    unassigned. Only the row fetch is a gather; the rest is a short chain of dense
    reductions and selects over (B, N), since scatters, argmax (a variadic reduce) and
    long chains of small kernels are slow on XLA CPU.
    """
    n = cost.shape[-1]
    idx = jnp.arange(n, dtype=jnp.int32)

    def cond(s: _BidState):
        return jnp.any(s.assign < 0) & (s.rounds < max_rounds)

    def body(s: _BidState):
        i = jnp.min(jnp.where(s.assign < 0, idx, n), axis=-1)  # (B,), n if none
        bidder = i < n
        row = jnp.take_along_axis(cost, jnp.minimum(i, n - 1)[:, None, None], axis=1)[:, 0]
        row = _normalize(row, lo, inv)
        value = -row - s.prices
        w1 = jnp.max(value, axis=-1)
        top = value == w1[:, None]
        j1 = jnp.min(jnp.where(top, idx, n), axis=-1)
        if n > 1:  # a tie for the best column means a zero gap; else mask the best out
            w2 = jnp.where(
                jnp.sum(top, axis=-1) > 1, w1, jnp.max(jnp.where(top, -jnp.inf, value), axis=-1)
            )
        else:  # a single column has no second-best; the bid is then just eps
            w2 = w1
        won = (idx == j1[:, None]) & bidder[:, None]
        # The price must rise by a few ulp at least, or rounding swallows the bid.
        raised = jnp.maximum(-row - (w2 - eps)[:, None], s.prices + jnp.abs(s.prices) * _ULP_GUARD)
        displaced = (s.assign == j1[:, None]) & bidder[:, None]
        return _BidState(
            prices=jnp.where(won, raised, s.prices),
            assign=jnp.where((idx == i[:, None]), j1[:, None], jnp.where(displaced, -1, s.assign)),
            bids=s.bids + bidder,
            rounds=s.rounds + 1,
        )

    return lax.while_loop(cond, body, state)


def _complete(assign):
    """Pair the k-th unassigned row with the k-th unowned column: a valid permutation.

    assign (B, N) injective. O(N log N) per problem (a sort of the free columns first).
    """
    n = assign.shape[-1]
    idx = jnp.arange(n, dtype=jnp.int32)
    free_row = assign < 0
    row_rank = jnp.cumsum(free_row, axis=-1, dtype=jnp.int32) - 1
    free_cols = jnp.sort(jnp.where(_owners(assign) < 0, idx, n + idx), axis=-1)
    fill = jnp.take_along_axis(free_cols, jnp.clip(row_rank, 0, n - 1), axis=-1)
    return jnp.where(free_row, fill, assign)


def _auction_square(cost, lo, inv, prices, assign, eps_start, eps_final, max_rounds):
    """Eps-scaling auction on a batch of square problems.

    cost (B, N, N) float32, in normalized units once mapped by (x - lo) * inv with lo,
    inv (B,); prices (B, N) normalized; assign (B, N) int32 (-1 allowed, duplicates
    dropped); eps_start >= eps_final > 0 of shape (B,), normalized; max_rounds () int32.
    All problems run the same number of phases (the largest needed); a problem whose eps
    reached eps_final early repeats its final phase, which costs no bids since all its
    pairs still satisfy eps-CS. A warm start whose pairs all satisfy eps_final-CS costs
    two fused passes over the costs (here one, plus the range) and no bidding round.
    Returns (assign (B, N) permutations, prices (B, N), converged (B,), bids (B,),
    gap bound (B,)).
    """
    n_phases = 1 + jnp.max(
        jnp.ceil(jnp.log(eps_start / eps_final) / jnp.log(_EPS_FACTOR) - 1e-3)
    ).astype(jnp.int32)

    def eps_of(phase):
        eps = jnp.maximum(eps_start / _EPS_FACTOR ** phase.astype(jnp.float32), eps_final)
        return jnp.where(phase >= n_phases - 1, eps_final, eps)

    def keep(prices, assign, phase, unique):
        assign, gap = _keep_cs_pairs(cost, lo, inv, prices, assign, eps_of(phase), unique)
        # dirty: the gap of the final assignment must be recomputed (rows to bid for).
        return assign, gap, jnp.any(assign < 0, axis=-1)

    def cond(carry):
        phase, s, _, _ = carry
        return (phase < n_phases) & (s.rounds < max_rounds)

    def body(carry):
        phase, s, gap, dirty = carry
        bids = s.bids
        s = _bid_until_assigned(cost, lo, inv, s, eps_of(phase), max_rounds)
        dirty = dirty | (s.bids > bids)
        next_phase = phase + jnp.all(s.assign >= 0).astype(jnp.int32)
        assign, gap, dirty = _maybe(
            (next_phase > phase) & (next_phase < n_phases),
            lambda x: keep(s.prices, x[0], next_phase, unique=True),
            (s.assign, gap, dirty),
        )
        return next_phase, s._replace(assign=assign), gap, dirty

    b = assign.shape[0]
    phase = jnp.int32(0)
    assign, gap, dirty = keep(prices, assign, phase, unique=False)
    init = (phase, _BidState(prices, assign, jnp.zeros((b,), jnp.int32), jnp.int32(0)), gap, dirty)
    phase, s, gap, dirty = lax.while_loop(cond, body, init)
    done = jnp.all(s.assign >= 0, axis=-1)
    converged = (phase == n_phases) | ((phase == n_phases - 1) & done)
    # Duality: for any prices, cost(a) - optimum <= sum_i slack_i (<= N * eps_final).
    # Unless bids came after the last eps-CS check, that check's sum is the bound.
    gap = _maybe(
        jnp.any(dirty & converged),
        lambda g: jnp.where(
            dirty, jnp.sum(_cs_slack(cost, lo, inv, s.prices, s.assign), axis=-1), g
        ),
        gap,
    )
    assign = _maybe(jnp.any(~done), _complete, s.assign)
    return assign, s.prices, converged, s.bids, jnp.where(converged, gap, jnp.inf)


def _units(lo, hi, eps_final, eps_start, warm):
    """Affine normalization of valid costs in [lo, hi] onto [0, 1], and eps in its units.

    Elementwise (one problem or a batch). Returns (lo, scale, eps_start, eps_final).
    """
    scale = jnp.where(jnp.isfinite(hi - lo) & (hi > lo), hi - lo, 1.0)
    lo = jnp.where(jnp.isfinite(lo), lo, 0.0)
    eps_f = _DEFAULT_EPS_FINAL if eps_final is None else eps_final / scale
    eps_f = jnp.maximum(eps_f, 1e-9)
    if eps_start is None:  # cold: a few phases; warm: prices are already near-optimal
        eps_s = eps_f if warm else _DEFAULT_EPS_START
    else:
        eps_s = eps_start / scale
    return lo, scale, jnp.maximum(eps_s, eps_f), jnp.broadcast_to(eps_f, scale.shape)


def _pad_square(cost, row_valid, col_valid, init_prices, init_assignment, eps_final, eps_start):
    """Normalize and pad one (n, m) problem to a square one; see `auction` for args.

    Returns (square (N, N), prices (N,), assign (N,), eps_start (), eps_final (),
    scale ()) in normalized units, N = max(n, m): valid costs are mapped onto [0, 1].
    """
    n, m = cost.shape
    size = max(n, m)
    valid = row_valid[:, None] & col_valid[None, :]
    lo, scale, eps_s, eps_f = _units(
        jnp.min(jnp.where(valid, cost, jnp.inf)),
        jnp.max(jnp.where(valid, cost, -jnp.inf)),
        eps_final,
        eps_start,
        init_prices is not None,
    )
    # Every dummy or invalid entry costs _DUMMY_COST > 1 + N * eps. Swapping an
    # (invalid row, valid col) and a (valid row, invalid col) pair for a valid pair and a
    # dummy pair lowers the cost by more than N * eps, so an eps-optimal padded solution
    # is a maximum-cardinality matching of valid pairs with minimum cost.
    square = jnp.full((size, size), _DUMMY_COST, jnp.float32)
    square = square.at[:n, :m].set(jnp.where(valid, (cost - lo) / scale, _DUMMY_COST))

    prices = jnp.zeros((size,), jnp.float32)
    if init_prices is not None:
        prices = prices.at[:m].set(init_prices / scale)
    assign = jnp.full((size,), -1, jnp.int32)
    if init_assignment is not None:
        assign = assign.at[:n].set(_valid_columns(init_assignment, m))
    return square, prices, assign, eps_s, eps_f, scale


def _valid_columns(assign, m):
    return jnp.where((assign >= 0) & (assign < m), assign, -1)


def _unpad(assign, prices, converged, bids, gap, scale, row_valid, col_valid):
    """Map one square solution back to its (n, m) problem; see `AuctionResult`."""
    n, m = row_valid.shape[0], col_valid.shape[0]
    assign = assign[:n]
    valid_col = col_valid[jnp.clip(assign, 0, m - 1)]
    assign = jnp.where(row_valid & (assign < m) & valid_col, assign, -1)
    return AuctionResult(assign, prices[:m] * scale, converged, bids, gap * scale)


@jax.jit
def _auction_flat(
    cost, row_valid, col_valid, init_prices, init_assignment, eps_final, eps_start, max_rounds
):
    """Flattened batch (B, n, m) -> AuctionResult with leading dim B.

    row_valid, col_valid: (B, n), (B, m) bool, or None for all valid. A square problem
    without masks (the rollout's case) is solved as it is: no padded copy, no masks, and
    the normalization is applied on the fly, so a warm start whose pairs all still
    satisfy eps-CS costs two fused passes over the costs and no bidding round.
    """
    b, n, m = cost.shape
    if row_valid is None and col_valid is None and n == m:
        lo, scale, eps_s, eps_f = _units(
            jnp.min(cost, axis=(1, 2)),
            jnp.max(cost, axis=(1, 2)),
            eps_final,
            eps_start,
            init_prices is not None,
        )
        prices = (
            jnp.zeros((b, n), jnp.float32) if init_prices is None else init_prices / scale[:, None]
        )
        assign = (
            jnp.full((b, n), -1, jnp.int32)
            if init_assignment is None
            else _valid_columns(init_assignment, m)
        )
        assign, prices, converged, bids, gap = _auction_square(
            cost, lo, 1.0 / scale, prices, assign, eps_s, eps_f, max_rounds
        )
        return AuctionResult(assign, prices * scale[:, None], converged, bids, gap * scale)

    row_valid = jnp.ones((b, n), bool) if row_valid is None else row_valid
    col_valid = jnp.ones((b, m), bool) if col_valid is None else col_valid
    square, prices, assign, eps_s, eps_f, scale = jax.vmap(_pad_square)(
        cost, row_valid, col_valid, init_prices, init_assignment, eps_final, eps_start
    )
    assign, prices, converged, bids, gap = _auction_square(
        square,
        jnp.zeros((b,), jnp.float32),
        jnp.ones((b,), jnp.float32),
        prices,
        assign,
        eps_s,
        eps_f,
        max_rounds,
    )
    return jax.vmap(_unpad)(assign, prices, converged, bids, gap, scale, row_valid, col_valid)


def auction(
    cost,
    *,
    row_valid=None,
    col_valid=None,
    init_prices=None,
    init_assignment=None,
    eps_final=None,
    eps_start=None,
    max_iters=None,
) -> AuctionResult:
    """Minimum-cost assignment of rows to columns by eps-scaling auction.

    Args:
      cost: (n, m) or (..., n, m) float; total cost is minimized.
      row_valid: optional (..., n) bool; invalid rows get -1.
      col_valid: optional (..., m) bool; invalid columns are never assigned.
        min(#valid rows, #valid cols) rows are assigned, to distinct valid columns, with
        minimum total cost; rows left over get -1.
      init_prices: optional (..., m) prices of a previous solve (warm start).
      init_assignment: optional (..., n) int assignment of a previous solve; pairs that
        still satisfy eps_final-complementary slackness are kept.
      eps_final: final eps, in cost units; the result costs at most n * eps_final more
        than the optimum (reported as `gap_bound`). Default 1e-6 * the valid cost range.
      eps_start: first-phase eps, in cost units. Default 0.1 * the cost range cold, and
        eps_final when warm-started with `init_prices`.
      max_iters: cap on bidding rounds (default 1000 + 200 * max(n, m)). A batch is
        solved in one loop where each round lets every unfinished problem bid once, so
        the cap counts rounds of the whole batch; it guarantees termination.

    Returns:
      AuctionResult; `assignment` is always a valid partial injection, even when
      `converged` is False (unfinished rows are then completed arbitrarily).
    """
    cost = jnp.asarray(cost, jnp.float32)
    *batch, n, m = cost.shape
    flat = (-1, n, m)
    cost = cost.reshape(flat)
    b = cost.shape[0]

    def per_problem(x, last, fill, dtype):
        if x is None:
            return jnp.full((b, last), fill, dtype)
        return jnp.broadcast_to(jnp.asarray(x, dtype), (*batch, last)).reshape(b, last)

    def per_batch(x):
        return (
            None if x is None else jnp.broadcast_to(jnp.asarray(x, jnp.float32), batch).reshape(b)
        )

    if max_iters is None:
        max_iters = 1000 + 200 * max(n, m)

    result = _auction_flat(
        cost,
        None if row_valid is None else per_problem(row_valid, n, True, bool),
        None if col_valid is None else per_problem(col_valid, m, True, bool),
        None if init_prices is None else per_problem(init_prices, m, 0.0, jnp.float32),
        None if init_assignment is None else per_problem(init_assignment, n, -1, jnp.int32),
        per_batch(eps_final),
        per_batch(eps_start),
        jnp.asarray(max_iters, jnp.int32),
    )
    return AuctionResult(*(x.reshape(*batch, *x.shape[1:]) for x in result))
