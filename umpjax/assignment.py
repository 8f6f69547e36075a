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


def _owners(assign: jax.Array) -> jax.Array:
    """(..., N) assign -> (..., N) owner; duplicate claims go to the highest row index."""
    n = assign.shape[-1]
    rows = jnp.arange(n, dtype=jnp.int32)
    hit = assign[..., :, None] == rows
    return jnp.max(jnp.where(hit, rows[:, None], -1), axis=-2)


def _cs_slack(cost, prices, assign):
    """(B, N) eps-CS slack of each row: max_j(-cost[i, j] - p[j]) - (own value), >= 0."""
    n = cost.shape[-1]
    value = -cost - prices[:, None, :]
    own = jnp.take_along_axis(value, jnp.clip(assign, 0, n - 1)[..., None], axis=-1)[..., 0]
    return jnp.max(value, axis=-1) - own


def _keep_cs_pairs(cost, prices, assign, eps):
    """Unassign rows that violate eps-complementary slackness, and duplicate claimants.

    cost (B, N, N), prices (B, N), assign (B, N) (may hold duplicates or -1), eps (B,).
    A kept row i satisfies -cost[i, a(i)] - p[a(i)] >= max_j(-cost[i, j] - p[j]) - eps.
    """
    n = cost.shape[-1]
    keep = (assign >= 0) & (_cs_slack(cost, prices, assign) <= eps[:, None])
    assign = jnp.where(keep, assign, -1)
    owner = jnp.take_along_axis(_owners(assign), jnp.clip(assign, 0, n - 1), axis=-1)
    return jnp.where(owner == jnp.arange(n), assign, -1)


def _bid_until_assigned(cost, state: _BidState, eps, max_rounds) -> _BidState:
    """Gauss-Seidel bidding at fixed eps until every row is assigned or the cap is hit.

    cost (B, N, N), eps (B,). Each round, in every problem with an unassigned row, its
    first unassigned row i bids for its best column j1 (value w1 = -cost[i, j1] - p[j1],
    second-best value w2): p[j1] rises by w1 - w2 + eps, i.e. to -cost[i, j1] - w2 + eps,
    and the previous owner of j1 becomes unassigned. Only the row fetch is a gather; the
    rest is a short chain of dense reductions and selects over (B, N), since scatters,
    argmax (a variadic reduce) and long chains of small kernels are slow on XLA CPU.
    """
    n = cost.shape[-1]
    idx = jnp.arange(n, dtype=jnp.int32)

    def cond(s: _BidState):
        return jnp.any(s.assign < 0) & (s.rounds < max_rounds)

    def body(s: _BidState):
        i = jnp.min(jnp.where(s.assign < 0, idx, n), axis=-1)  # (B,), n if none
        bidder = i < n
        row = jnp.take_along_axis(cost, jnp.minimum(i, n - 1)[:, None, None], axis=1)[:, 0]
        value = -row - s.prices
        w1 = jnp.max(value, axis=-1)
        top = value == w1[:, None]
        j1 = jnp.min(jnp.where(top, idx, n), axis=-1)
        if n > 1:  # a tie for the best column means a zero gap; else mask the best out
            w2 = jnp.where(jnp.sum(top, axis=-1) > 1, w1,
                           jnp.max(jnp.where(top, -jnp.inf, value), axis=-1))
        else:  # a single column has no second-best; the bid is then just eps
            w2 = w1
        won = (idx == j1[:, None]) & bidder[:, None]
        # The price must rise by a few ulp at least, or rounding swallows the bid.
        raised = jnp.maximum(-row - (w2 - eps)[:, None],
                             s.prices + jnp.abs(s.prices) * _ULP_GUARD)
        displaced = (s.assign == j1[:, None]) & bidder[:, None]
        return _BidState(
            prices=jnp.where(won, raised, s.prices),
            assign=jnp.where((idx == i[:, None]), j1[:, None],
                             jnp.where(displaced, -1, s.assign)),
            bids=s.bids + bidder,
            rounds=s.rounds + 1,
        )

    return lax.while_loop(cond, body, state)


def _complete(assign):
    """Pair the k-th unassigned row with the k-th unowned column: a valid permutation."""
    free_row, free_col = assign < 0, _owners(assign) < 0
    row_rank = jnp.cumsum(free_row, axis=-1) - 1
    col_rank = jnp.cumsum(free_col, axis=-1) - 1
    match = (free_row[..., :, None] & free_col[..., None, :]
             & (row_rank[..., :, None] == col_rank[..., None, :]))
    return jnp.where(free_row, jnp.argmax(match, axis=-1).astype(jnp.int32), assign)


def _auction_square(cost, prices, assign, eps_start, eps_final, max_rounds):
    """Eps-scaling auction on a batch of normalized square problems.

    cost (B, N, N) float32 in normalized units, prices (B, N), assign (B, N) int32 (-1
    allowed), eps_start >= eps_final > 0 of shape (B,), max_rounds () int32. All problems
    run the same number of phases (the largest needed); a problem whose eps reached
    eps_final early repeats its final phase, which costs no bids since all its pairs
    still satisfy eps-CS. Returns (assign (B, N) permutations, prices (B, N),
    converged (B,), bids (B,), gap bound (B,)).
    """
    n_phases = 1 + jnp.max(jnp.ceil(
        jnp.log(eps_start / eps_final) / jnp.log(_EPS_FACTOR) - 1e-3)).astype(jnp.int32)

    def cond(carry):
        phase, s = carry
        return (phase < n_phases) & (s.rounds < max_rounds)

    def body(carry):
        phase, s = carry
        eps = jnp.maximum(eps_start / _EPS_FACTOR ** phase.astype(jnp.float32), eps_final)
        eps = jnp.where(phase == n_phases - 1, eps_final, eps)
        s = s._replace(assign=_keep_cs_pairs(cost, s.prices, s.assign, eps))
        s = _bid_until_assigned(cost, s, eps, max_rounds)
        return phase + jnp.all(s.assign >= 0).astype(jnp.int32), s

    b = assign.shape[0]
    init = _BidState(prices, assign, jnp.zeros((b,), jnp.int32), jnp.int32(0))
    phase, s = lax.while_loop(cond, body, (jnp.int32(0), init))
    done = jnp.all(s.assign >= 0, axis=-1)
    converged = (phase == n_phases) | ((phase == n_phases - 1) & done)
    # Duality: for any prices, cost(a) - optimum <= sum_i slack_i (<= N * eps_final).
    gap = jnp.sum(_cs_slack(cost, s.prices, s.assign), axis=-1)
    return _complete(s.assign), s.prices, converged, s.bids, jnp.where(converged, gap, jnp.inf)


def _pad_square(cost, row_valid, col_valid, init_prices, init_assignment, eps_final,
                eps_start):
    """Normalize and pad one (n, m) problem to a square one; see `auction` for args.

    Returns (square (N, N), prices (N,), assign (N,), eps_start (), eps_final (),
    scale ()) in normalized units, N = max(n, m): valid costs are mapped onto [0, 1].
    """
    n, m = cost.shape
    size = max(n, m)
    valid = row_valid[:, None] & col_valid[None, :]
    lo = jnp.min(jnp.where(valid, cost, jnp.inf))
    hi = jnp.max(jnp.where(valid, cost, -jnp.inf))
    scale = jnp.where(jnp.isfinite(hi - lo) & (hi > lo), hi - lo, 1.0)
    lo = jnp.where(jnp.isfinite(lo), lo, 0.0)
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
        assign = assign.at[:n].set(
            jnp.where((init_assignment >= 0) & (init_assignment < m), init_assignment, -1))

    eps_f = _DEFAULT_EPS_FINAL if eps_final is None else eps_final / scale
    eps_f = jnp.maximum(eps_f, 1e-9)
    if eps_start is None:  # cold: a few phases; warm: prices are already near-optimal
        eps_s = _DEFAULT_EPS_START if init_prices is None else eps_f
    else:
        eps_s = eps_start / scale
    return square, prices, assign, jnp.maximum(eps_s, eps_f), eps_f, scale


def _unpad(assign, prices, converged, bids, gap, scale, row_valid, col_valid):
    """Map one square solution back to its (n, m) problem; see `AuctionResult`."""
    n, m = row_valid.shape[0], col_valid.shape[0]
    assign = assign[:n]
    valid_col = col_valid[jnp.clip(assign, 0, m - 1)]
    assign = jnp.where(row_valid & (assign < m) & valid_col, assign, -1)
    return AuctionResult(assign, prices[:m] * scale, converged, bids, gap * scale)


@jax.jit
def _auction_flat(cost, row_valid, col_valid, init_prices, init_assignment, eps_final,
                  eps_start, max_rounds):
    """Flattened batch (B, n, m) -> AuctionResult with leading dim B."""
    square, prices, assign, eps_s, eps_f, scale = jax.vmap(_pad_square)(
        cost, row_valid, col_valid, init_prices, init_assignment, eps_final, eps_start)
    assign, prices, converged, bids, gap = _auction_square(
        square, prices, assign, eps_s, eps_f, max_rounds)
    return jax.vmap(_unpad)(assign, prices, converged, bids, gap, scale, row_valid,
                            col_valid)


def auction(cost, *, row_valid=None, col_valid=None, init_prices=None,
            init_assignment=None, eps_final=None, eps_start=None, max_iters=None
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
        return None if x is None else jnp.broadcast_to(
            jnp.asarray(x, jnp.float32), batch).reshape(b)

    if max_iters is None:
        max_iters = 1000 + 200 * max(n, m)

    result = _auction_flat(
        cost, per_problem(row_valid, n, True, bool), per_problem(col_valid, m, True, bool),
        None if init_prices is None else per_problem(init_prices, m, 0.0, jnp.float32),
        None if init_assignment is None else per_problem(init_assignment, n, -1, jnp.int32),
        per_batch(eps_final), per_batch(eps_start), jnp.asarray(max_iters, jnp.int32))
    return AuctionResult(*(x.reshape(*batch, *x.shape[1:]) for x in result))
