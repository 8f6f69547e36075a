"""Shared, compiled-once rollouts (JAX compile time dominates these tests), and the
persistent compile cache of the command lines, so a second run loads what the first
compiled (UMPJAX_COMPILE_CACHE=off disables it)."""

import chex
import jax
import numpy as np
import pytest

from umpjax import cli
from umpjax.policies import policies, rollout
from umpjax.sim.world import WorldParams

cli.enable_compile_cache(cli.default_compile_cache())

# w ≈ 3.2: every robot reaches its goal well before T = 100 (0.5 m/s, d ≤ 4.5 m).
EXPERT_WORLD = WorldParams(n_agents=10, density=1.0, horizon=100)


@pytest.fixture(scope="session")
def expert_world():
    return EXPERT_WORLD


@pytest.fixture(scope="session")
def lsap_batch_fn():
    """jit(rollout_batch(lsap)) that fails if it is ever traced a second time."""

    def run(keys):
        return rollout.rollout_batch(
            policies.lsap(EXPERT_WORLD), keys, EXPERT_WORLD, record_positions=True
        )

    return jax.jit(chex.assert_max_traces(run, n=1))


@pytest.fixture(scope="session")
def expert_keys():
    return jax.random.split(jax.random.PRNGKey(11), 8)


@pytest.fixture(scope="session")
def expert_rollouts(lsap_batch_fn, expert_keys):
    """Eight recorded rollouts of LSAP and of CAPT on the same eight worlds."""
    capt = jax.jit(
        lambda keys: rollout.rollout_batch(
            policies.capt(EXPERT_WORLD), keys, EXPERT_WORLD, record_positions=True
        )
    )
    return {
        "lsap": jax.tree.map(np.asarray, lsap_batch_fn(expert_keys)),
        "capt": jax.tree.map(np.asarray, capt(expert_keys)),
    }
