"""The world as an environment in the shape JAX RL libraries use (gymnax, JaxMARL), without
depending on them (docs/design.md §18):

    env = Env(WorldParams(n_agents=20))
    observations, state = env.reset(key)
    observations, state, rewards, dones, info = env.step(key, state, actions)

Built on `world.reset`, `world.step` and `world.sense` (not a second simulator): the
observations are `world.Sensing` (each robot's 2(1 + 2k) numbers and its k nearest robots
and goals, §4), the actions (N, 2) velocities clipped to u_max (eq. 4), the rewards the
per-robot reward of eq. 17 that TD3 learns from (§10). `Env` is a frozen, hashable
dataclass, so `reset` and `step` are pure functions that `jax.jit` and `jax.vmap` take.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from umpjax.learning import hparams
from umpjax.learning.td3.params import TD3Params
from umpjax.policies import policies, rollout
from umpjax.sim import metrics, world
from umpjax.sim.world import Sensing, WorldParams


class Spec(NamedTuple):
    """Shape, dtype and bounds of an array (the bounds inclusive; ±inf when unbounded)."""

    shape: tuple[int, ...]
    dtype: Any
    low: float
    high: float


class EnvState(NamedTuple):
    """world: the simulation (`world.State`, its step count `t`); lsap: the LSAP of it,
    which the reward of eq. 17 needs, kept to warm-start the next step's solve."""

    world: world.State
    lsap: policies.LsapCarry


_TD3 = TD3Params()


@dataclasses.dataclass(frozen=True)
class Env:
    """N robots and N goals in a w × w square, T steps (`params`, docs/design.md §3).

    alpha, beta: eq. 17, r_i = exp(−d_i²/β²) − α·p_i(t) with d_i the distance of robot i
    to its goal in the LSAP of the state after the step (the `td3` block's defaults);
    warm_eps_start: the first ε of that LSAP's warm-started solve (§6); auto_reset: the
    step that ends an episode returns a fresh one (`reset` with the step's key), as
    gymnax does, and the observations it ended with in info["terminal_observation"].
    """

    params: WorldParams = WorldParams()
    alpha: float = _TD3.alpha
    beta: float = _TD3.beta
    warm_eps_start: float | None = hparams.RunParams().expert_warm_eps_start
    auto_reset: bool = False

    def __post_init__(self):
        if not isinstance(self.params, WorldParams):
            raise TypeError(f"params={self.params!r}: must be a umpjax.sim.world.WorldParams")
        for name, low, strict in (("alpha", 0.0, False), ("beta", 0.0, True)):
            value = getattr(self, name)
            if not (
                isinstance(value, numbers.Real)
                and math.isfinite(value)
                and (value > low if strict else value >= low)
            ):
                raise ValueError(
                    f"{name}={value!r}: must be a finite number {'>' if strict else '>='} {low:g}"
                )
        eps = self.warm_eps_start
        if eps is not None and not (
            isinstance(eps, numbers.Real) and math.isfinite(eps) and eps > 0
        ):
            raise ValueError(f"warm_eps_start={eps!r}: must be None or a finite number > 0")

    @property
    def num_agents(self) -> int:
        return self.params.n_agents

    def observation_spec(self) -> Sensing:
        """A `Spec` per field of the observations `world.Sensing`."""
        n, k = self.params.n_agents, self.params.k
        return Sensing(
            observation=Spec((n, self.params.obs_dim), jnp.float32, -jnp.inf, jnp.inf),
            neighbors=Spec((n, k), jnp.int32, 0, n - 1),
            nearest_goals=Spec((n, k), jnp.int32, 0, n - 1),
        )

    def action_spec(self) -> Spec:
        """(N, 2) velocities; a velocity of norm over u_max is scaled down to u_max (eq. 4),
        so the box [−u_max, u_max]² holds every action that is applied as given and more."""
        u_max = self.params.max_speed
        return Spec((self.params.n_agents, 2), jnp.float32, -u_max, u_max)

    def reset(self, key: jax.Array) -> tuple[Sensing, EnvState]:
        """A fresh world (`world.reset`: separated robots and goals), t = 0."""
        state = world.reset(key, self.params)
        return world.sense(state, self.params), EnvState(state, policies.lsap_solve(state, None))

    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[Sensing, EnvState, jax.Array, jax.Array, dict]:
        """One step of eq. 5 with `actions` (N, 2).

        Returns (observations, state, rewards (N,) of eq. 17, dones (N,) True from
        t = T on, info). info: the score of every registered metric at the new state
        (`rollout.scores`: `coverage` c(t) (eq. 7), `collisions` and `near_collisions`, the
        robot pairs closer than 2R and 4R, §5), `solver_converged`,
        every LSAP solve of the episode so far converged, and `nonfinite_actions` (N,),
        the robots whose action held a NaN or an Inf: it is applied as zero, so no NaN
        reaches the state; with `auto_reset`, also `terminal_observation`, the
        observations of the state after the step. The dynamics are deterministic: the
        key only seeds the episode an `auto_reset` starts. Without `auto_reset`, call
        `reset` after T steps. ValueError in one line (when traced, so outside jit) for
        actions of another shape than `action_spec`'s.
        """
        params = self.params
        shape = (params.n_agents, 2)
        if jnp.shape(actions) != shape or not jnp.issubdtype(jnp.result_type(actions), jnp.number):
            raise ValueError(
                f"actions: {jnp.result_type(actions)} of shape {jnp.shape(actions)}; must be "
                f"numbers of shape {shape}, one (vx, vy) velocity per robot (action_spec)"
            )
        nonfinite = ~jnp.all(jnp.isfinite(actions), axis=-1)
        actions = jnp.where(nonfinite[:, None], 0.0, actions)
        after = world.step(state.world, actions, params)
        lsap = policies.lsap_solve(after, state.lsap, self.warm_eps_start)
        rewards = metrics.reward(
            after.positions, after.goals, lsap.assignment, params.radius, self.alpha, self.beta
        )
        info = {
            **rollout.scores(after, params),
            "solver_converged": lsap.converged,
            "nonfinite_actions": nonfinite,
        }
        done = after.t >= params.horizon
        observations, state = world.sense(after, params), EnvState(after, lsap)
        if self.auto_reset:
            info["terminal_observation"] = observations
            # A cond: unbatched, only the branch taken runs (under vmap, both).
            observations, state = jax.lax.cond(
                done, self.reset, lambda _: (observations, state), key
            )
        return observations, state, rewards, jnp.full((params.n_agents,), done), info
