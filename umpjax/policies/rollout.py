"""The one loop over time: `unroll`, one `lax.scan` of any policy in the world.

Evaluation (`rollout`, `rollout_batch`, `evaluate_actor`), IL's and TD3's collection and
the tests all move the world through `unroll`; what each keeps of a step is its `record`
function, what a policy reports besides its action are its `extras` (as in Brax's
`generate_unroll`). A change of dynamics or sensing is then made in `world.py` alone.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from umpjax.policies.policies import Policy, actor_policy
from umpjax.sim import metrics
from umpjax.sim.world import State, WorldParams, reset, sense, step


class Trajectory(NamedTuple):
    """Per-step scores of one simulation, t = 0..T (T+1 samples).

    steps: the score of every registered metric (`metrics.METRICS`) by its series name,
    (T+1,) each: c(t) `coverage`, the unordered pairs closer than 2R `collisions` and 4R
    `near_collisions`; positions: (T+1, N, 2) or None; goals: (N, 2); feasible: ()
    sampling kept the separation; policy_ok: () whatever the policy reports as healthy
    (solver convergence), True when it reports nothing.
    """

    steps: dict[str, jax.Array]
    positions: jax.Array | None
    goals: jax.Array
    feasible: jax.Array
    policy_ok: jax.Array

    @property
    def coverage(self) -> jax.Array:
        """c(t) (eq. 7), (T+1,)."""
        return self.steps["coverage"]


def scores(state: State, params: WorldParams) -> dict[str, jax.Array]:
    """The score at `state` of every registered metric, by its series name, each ()."""
    scene = metrics.Scene(state.positions, state.goals, params)
    return {m.series: m.step(scene) for m in metrics.METRICS.values()}


def _policy_ok(carry) -> jax.Array:
    converged = getattr(carry, "converged", None)
    return jnp.array(True) if converged is None else jnp.all(converged)


# record(memory, state, action, extras, next_state) -> (memory, output of the step)
Record = Callable[[Any, State, jax.Array, Any, State], tuple[Any, Any]]


def unroll(
    policy: Policy,
    state: State,
    key: jax.Array,
    params: WorldParams,
    length: int,
    record: Record,
    memory: Any = (),
) -> tuple[tuple[State, Any, Any], Any]:
    """`length` steps of `policy` from `state`, one `lax.scan`.

    Each step senses the state (`world.sense`), asks the policy for `(carry, action,
    extras)`, moves the world (`world.step`, eq. 5) and keeps what `record` returns.
    `memory` is what the record carries between steps (TD3's warm-started LSAP of eq.
    17; () for a record that remembers nothing). key: split into one key per step for
    `policy.act`.

    Returns ((last state, policy carry, memory), record outputs stacked over the steps,
    leading dim `length`).
    """
    carry = policy.init(state, sense(state, params))

    def body(c, step_key):
        state, carry, memory = c
        carry, action, extras = policy.act(carry, state, sense(state, params), step_key)
        next_state = step(state, action, params)
        memory, out = record(memory, state, action, extras, next_state)
        return (next_state, carry, memory), out

    return jax.lax.scan(body, (state, carry, memory), jax.random.split(key, length))


def rollout(
    policy: Policy,
    key: jax.Array,
    params: WorldParams,
    record_positions: bool = False,
    width: jax.Array | None = None,
    start: State | None = None,
) -> Trajectory:
    """Runs `policy` for T = params.horizon steps from a fresh sample of the world
    (of side `width` if given, see `world.reset`); start: that sample, if drawn
    already. key: one key (`rollout_batch` takes a batch)."""
    _check_keys(key, batch=False)
    reset_key, act_key = jax.random.split(key)
    state = reset(reset_key, params, width) if start is None else start

    def record(memory, state, action, extras, next_state):
        return memory, (
            scores(next_state, params),
            next_state.positions if record_positions else None,
        )

    (_, carry, _), (per_step, positions) = unroll(
        policy, state, act_key, params, params.horizon, record
    )
    first = scores(state, params)
    steps = {name: jnp.concatenate([first[name][None], s]) for name, s in per_step.items()}
    if record_positions:
        positions = jnp.concatenate([state.positions[None], positions])
    return Trajectory(steps, positions, state.goals, state.feasible, _policy_ok(carry))


def _check_keys(keys, batch: bool) -> None:
    """ValueError in one line unless `keys` is a batch of keys (`batch`) or one key: typed
    keys (`jax.random.key`) of shape (B,) or (), raw ones (`jax.random.PRNGKey`) (B, 2)
    or (2,)."""
    shape = getattr(keys, "shape", None)
    if shape is None:
        raise ValueError(f"keys={keys!r}: not a JAX key array (jax.random.key(seed))")
    one = 0 if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key) else 1
    if batch and len(shape) <= one:
        raise ValueError(
            f"keys: shape {shape} is one key; rollout_batch needs a batch of keys, shape "
            f"(B, ...), e.g. jax.random.split(key, B) (or rollout for one key)"
        )
    if not batch and len(shape) > one:
        raise ValueError(
            f"key: shape {shape} is a batch of keys; rollout takes one key (rollout_batch "
            f"takes a batch)"
        )


def rollout_batch(
    policy: Policy,
    keys: jax.Array,
    params: WorldParams,
    record_positions: bool = False,
    width: jax.Array | None = None,
) -> Trajectory:
    """vmap of `rollout` over keys (B, ...): every field gains a leading batch dim B.

    A batch of one runs the world unbatched, and only the policy under a vmap of one
    (`_in_a_batch_of_one`), with the numbers of the vmap: under vmap the start sampler's
    scatters run about 6 times slower (minutes at N = 10⁶), and the cell list's gathers
    and loops about 1.6 times (a step at 10⁶ 5–15 % slower in all)."""
    _check_keys(keys, batch=True)
    if keys.shape[0] != 1:
        return jax.vmap(lambda k: rollout(policy, k, params, record_positions, width))(keys)
    trajectory = rollout(_in_a_batch_of_one(policy), keys[0], params, record_positions, width)
    return jax.tree.map(lambda x: x[None], trajectory)


def _in_a_batch_of_one(policy: Policy) -> Policy:
    """`policy` run under a vmap of one, behind an optimization barrier: XLA then compiles
    it as it does inside a vmapped rollout, to the same numbers. Without the barrier it
    fuses the world's ops into the policy's, and the actions differ in their last bits
    (an unbatched policy differs too, at 10⁶ robots)."""
    one = lambda tree: jax.tree.map(lambda x: x[None], tree)  # noqa: E731
    unbatched = lambda tree: jax.tree.map(lambda x: x[0], tree)  # noqa: E731
    barrier = jax.lax.optimization_barrier

    def init(state, sensing):
        state, sensing = barrier((state, sensing))
        return barrier(unbatched(jax.vmap(policy.init)(one(state), one(sensing))))

    def act(carry, state, sensing, key):
        carry, state, sensing, key = barrier((carry, state, sensing, key))
        out = jax.vmap(policy.act)(one(carry), one(state), one(sensing), one(key))
        return barrier(unbatched(out))

    return Policy(init, act)


def summarize(trajectory: Trajectory, params: WorldParams) -> dict[str, jax.Array]:
    """The number of every registered metric of each simulation (Table I's: discounted
    coverage, collisions summed over t = 0..T, near collisions likewise). Fields of shape
    (...,)."""
    return {
        name: m.total(trajectory.steps[m.series], params) for name, m in metrics.METRICS.items()
    }


def evaluate_actor(
    actor, actor_params, keys: jax.Array, world: WorldParams
) -> dict[str, jax.Array]:
    """The greedy policy on held-out seeds: means of the Table I numbers, plus Fig. 2's
    average coverage Σ_t c(t)/T and collisions per agent Σ_t Σ_i p_i(t) / (N T)."""
    trajectory = rollout_batch(actor_policy(actor, actor_params), keys, world)
    scores = {name: jnp.mean(v) for name, v in summarize(trajectory, world).items()}
    scores["coverage"] = jnp.mean(trajectory.coverage)
    # p_i is ordered, pairs are not: Σ_i p_i(t) = 2 · pairs(t).
    scores["collisions_per_agent"] = (
        2.0
        * jnp.sum(trajectory.steps["collisions"], axis=-1).mean()
        / (world.n_agents * world.horizon)
    )
    return scores
