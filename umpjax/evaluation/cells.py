"""Running one cell: all its simulations as one jitted, vmapped rollout, in equal chunks
(`run_cell`), compiled once and kept for later cells (`_COMPILED`); the keys that pair its
simulations across policies (`cell_keys`); and the statistics over the seeds of a
checkpoint (`pool_seeds`, `seed_interval`)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from umpjax.policies import policies, rollout
from umpjax.runtime import devices
from umpjax.sim import metrics
from umpjax.sim.world import WorldParams


def cell_keys(seed: int, n_agents: int, density: float, count: int) -> jax.Array:
    """The keys of simulations 0..count-1 of the cell (N, ρ), `(count, 2)`; the same for
    every policy."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), n_agents)
    key = jax.random.fold_in(key, int(round(density * 1_000_000)) % 2**32)
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(count, dtype=jnp.uint32))


def chunks(num_sims: int, chunk: int) -> tuple[int, int]:
    """(number of calls, sims per call): equal calls, so the cell compiles once, each a
    multiple of the device count (the simulations split over the devices; the extra ones
    of the last call are run and dropped)."""
    calls = math.ceil(num_sims / chunk)
    return calls, devices.round_up(math.ceil(num_sims / calls))


@dataclasses.dataclass
class CellResult:
    """Per-simulation numbers of one cell, NumPy arrays with a leading axis of num_sims."""

    summary: dict  # metric (`metrics.METRICS`) -> (S,)
    coverage: np.ndarray  # (S, T+1)
    policy_ok: np.ndarray  # (S,) bool
    seconds: float  # running the simulations, compile excluded
    compile_seconds: float
    positions: np.ndarray | None = None  # (T+1, N, 2) of simulation 0, if recorded
    goals: np.ndarray | None = None  # (N, 2) of simulation 0, if recorded
    seed_means: dict | None = None  # metric -> (seeds,): each seed's mean, if several


def pool_seeds(results: Sequence[CellResult]) -> CellResult:
    """The cell of several seeds' policies as one: their simulations side by side (S·sims),
    each seed's means kept (`seed_means`); one seed's result unchanged."""
    if len(results) == 1:
        return results[0]
    first = results[0]
    return CellResult(
        {m: np.concatenate([r.summary[m] for r in results]) for m in first.summary},
        np.concatenate([r.coverage for r in results]),
        np.concatenate([r.policy_ok for r in results]),
        sum(r.seconds for r in results),
        sum(r.compile_seconds for r in results),
        first.positions,
        first.goals,
        {m: np.array([np.mean(r.summary[m]) for r in results]) for m in first.summary},
    )


def seed_interval(means: np.ndarray) -> list[float]:
    """The 95 % t-interval of the mean over seeds of their means (S >= 2)."""
    from scipy import stats as scipy_stats  # a dependency of jax

    half = scipy_stats.t.ppf(0.975, len(means) - 1) * np.std(means, ddof=1) / np.sqrt(len(means))
    return [float(np.mean(means) - half), float(np.mean(means) + half)]


# Compiled cells, keyed by (policy, the cell's shape, the metrics it scores). Policies do
# not depend on the density, and the square's side enters the compiled rollout as a traced
# argument, so one compile serves every ρ of a team size. A baseline is a pure function of
# its name; a learned policy's parameters are an argument of its cell too, so one compile
# serves every checkpoint, stage and seed of the same actor (the key is the flax module,
# which compares by its fields).
_COMPILED: dict = {}


def _compiled_cell(policy, policy_params, params, keys, record: bool, cache_key):
    shape_params = params.replace(density=1.0)

    def simulate(keys, width, policy_params):
        trajectory = rollout.rollout_batch(
            policy(policy_params),
            devices.split(keys),
            shape_params,
            record_positions=record,
            width=width,
        )
        first = (trajectory.positions[0], trajectory.goals[0]) if record else None
        outputs = (
            rollout.summarize(trajectory, shape_params),
            trajectory.coverage,
            trajectory.feasible,
            trajectory.policy_ok,
        )
        return devices.replicate((outputs, first))

    full_key = (cache_key, shape_params, keys.shape[0], record, tuple(metrics.METRICS))
    if cache_key is not None and full_key in _COMPILED:
        return _COMPILED[full_key], 0.0
    start = time.perf_counter()
    width = devices.replicated(jnp.float32(params.width))
    compiled = jax.jit(simulate).lower(keys, width, policy_params).compile()
    if cache_key is not None:
        _COMPILED[full_key] = compiled
    return compiled, time.perf_counter() - start


def run_cell(
    policy: Callable[[Any], policies.Policy],
    params: WorldParams,
    seed: int,
    num_sims: int,
    chunk: int,
    record_first: bool = False,
    cache_key=None,
    policy_params: Any = (),
) -> CellResult:
    """All simulations of one cell, compiled once and run in equal chunks.

    policy: `policy(policy_params)` is the `Policy` (a learned one's parameters, () for a
    baseline), called inside the compiled cell. record_first: also return the positions
    of simulation 0 (for an animation). cache_key: a hashable name of `policy` under which
    to keep the compiled cell for later cells and calls (None: not kept).
    """
    calls, size = chunks(num_sims, chunk)
    keys = devices.replicated(cell_keys(seed, params.n_agents, params.density, calls * size))
    policy_params = devices.replicated(policy_params)
    compiled, compile_seconds = _compiled_cell(
        policy, policy_params, params, keys[:size], record_first, cache_key
    )
    width = devices.replicated(jnp.float32(params.width))
    start = time.perf_counter()
    outputs, first = [], None
    for i in range(calls):
        batch = keys[i * size : (i + 1) * size]
        scores, recorded = jax.device_get(compiled(batch, width, policy_params))
        outputs.append(scores)
        first = recorded if i == 0 else first
    seconds = time.perf_counter() - start
    summary, coverage, feasible, policy_ok = jax.tree.map(
        lambda *xs: np.concatenate(xs)[:num_sims], *outputs
    )
    if not feasible.all():
        raise ValueError(
            f"density={params.density!r} (N={params.n_agents}): the initial positions of "
            f"{int((~feasible).sum())} of {num_sims} simulations could not be sampled "
            f"{params.min_separation} m apart; lower the density or min_separation"
        )
    positions, goals = first if record_first else (None, None)
    return CellResult(
        {m: np.asarray(summary[m], np.float64) for m in metrics.METRICS},
        np.asarray(coverage, np.float64),
        np.asarray(policy_ok, bool),
        seconds,
        compile_seconds,
        positions,
        goals,
    )
