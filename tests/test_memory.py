"""The memory gate (umpjax/memory.py) against XLA's own numbers: the estimate of a compiled
evaluation call within a factor of 2 of what the compiled program allocates (arguments,
outputs and temporaries, `memory_analysis()`), at two sizes per policy kind; and the gate
at both edges: a million robots of the GNN accepted on a 16 GB budget, LSAP's N × N
refused where it cannot fit. Compiles only, runs nothing."""

import jax
import pytest

from umpjax.evaluation import memory
from umpjax.learning import trained
from umpjax.policies import policies, rollout
from umpjax.sim.world import WorldParams
from umpjax.storage.pretrained import path as shipped_path

HORIZON = 2  # the per-step outputs are a few bytes a step: the size is set by N


def _xla_bytes(make_policy, n: int) -> int:
    world = WorldParams(n_agents=n, horizon=HORIZON)
    keys = jax.random.split(jax.random.PRNGKey(0), 1)

    def call(keys):
        trajectory = rollout.rollout_batch(make_policy(world), keys, world)
        return rollout.summarize(trajectory, world), trajectory.coverage

    analysis = jax.jit(call).lower(keys).compile().memory_analysis()
    if analysis is None:
        pytest.skip("this backend reports no memory analysis")
    return (
        analysis.temp_size_in_bytes
        + analysis.argument_size_in_bytes
        + analysis.output_size_in_bytes
    )


@pytest.mark.slow
@pytest.mark.parametrize("n", [2000, 8000])
def test_gnn_estimate_within_2x_of_xla(n):
    policy = trained.load_policy(shipped_path("edge"))
    measured = _xla_bytes(lambda world: policy, n)
    estimate = memory.rollout_bytes(n, 1, HORIZON, all_pairs=False)
    assert measured / 2 <= estimate <= 2 * measured, (n, estimate, measured)


@pytest.mark.slow
@pytest.mark.parametrize("n", [100, 400])
def test_lsap_estimate_within_2x_of_xla(n):
    measured = _xla_bytes(lambda world: policies.baseline("lsap", world), n)
    estimate = memory.rollout_bytes(n, 1, HORIZON, all_pairs=True)
    assert measured / 2 <= estimate <= 2 * measured, (n, estimate, measured)


def test_gate_accepts_a_million_gnn_robots_and_refuses_lsap(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: (16 * 10**9, "a 16 GB budget"))
    memory.check(memory.rollout_bytes(10**6, 1, 200, all_pairs=False), "n_agents=1000000", "n")
    with pytest.raises(ValueError, match="n_agents=100000"):
        memory.check(memory.rollout_bytes(10**5, 1, 200, all_pairs=True), "n_agents=100000", "n")
    with pytest.raises(ValueError, match="n_agents=3000000"):
        memory.check(
            memory.rollout_bytes(3 * 10**6, 1, 200, all_pairs=False), "n_agents=3000000", "n"
        )
