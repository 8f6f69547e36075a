"""Shared, compiled-once rollouts (JAX compile time dominates these tests), the
persistent compile cache of the command lines, so a second run loads what the first
compiled (UMPJAX_COMPILE_CACHE=off disables it), and the subprocess runs in the
background (`background`). `make test` runs the suite on every core (`pytest -n auto
--dist loadfile`: each file's tests on one worker, so its fixtures compile once)."""

import os
from concurrent import futures

# The suite compiles far more than it runs: without LLVM's optimizations (level 0) the
# tiny programs compile about a sixth faster (tests/test_apg.py cold: 60 s -> 50 s).
# Set before XLA starts; the suite's subprocesses inherit it.
os.environ["XLA_FLAGS"] = " ".join(
    [os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]
).strip()

import chex
import jax
import numpy as np
import pytest

from umpjax import cli
from umpjax.policies import policies, rollout
from umpjax.sim.world import WorldParams

cli.enable_compile_cache(cli.default_compile_cache())


@pytest.fixture
def restored_registries():
    """The extension registries (stages, baselines, learned policies, start layouts,
    metrics) put back as they were before the test, whatever it registered."""
    from umpjax import extensions
    from umpjax.learning import stages
    from umpjax.policies import policy_names
    from umpjax.sim import layouts, metrics

    registries = (
        stages.REGISTRY,
        policy_names.LEARNED,
        policy_names.STAGE_LABELS,
        policy_names.BASELINES,
        layouts.LAYOUTS,
        metrics.METRICS,
    )
    saved = [dict(registry) for registry in registries]
    imported = list(extensions.IMPORTED_BASELINES)
    yield
    for registry, before in zip(registries, saved):
        registry.clear()
        registry.update(before)
    extensions.IMPORTED_BASELINES[:] = imported


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "background(run): the test waits for run(tmp_path_factory), which the session "
        "started in the background (the background fixture); it runs last",
    )


# The files that take longest (`pytest --durations=0`, summed by file), longest first.
LONGEST_FILES = (
    "test_devices.py",
    "test_training.py",
    "test_docs.py",
    "test_imitation.py",
    "test_world.py",
)


def pytest_collection_modifyitems(items):
    """In one process, the tests that wait for a background run last (each group in its
    order), so that the run has the rest of the session to end in. Under `pytest -n`,
    the longest files first (a worker takes a file at a time, in this order), so that the
    workers end together rather than one of them alone with a long file."""

    def waits(item):
        return item.get_closest_marker("background") is not None

    if os.environ.get("PYTEST_XDIST_WORKER"):
        rank = {name: i for i, name in enumerate(LONGEST_FILES)}
        items.sort(key=lambda item: (rank.get(item.path.name, len(rank)), waits(item)))
    else:
        items.sort(key=waits)


@pytest.fixture(scope="session", autouse=True)
def background(request, tmp_path_factory):
    """{run: its Future} for every run that a selected test marks background(run): a
    function of tmp_path_factory that runs subprocesses and returns what its tests check,
    called once, on a thread of its own. In one process (`pytest`), each starts as the
    session starts, so that its subprocesses use the core that the session (one thread,
    mostly compiling) leaves idle; under `pytest -n` (`make test`), when a test first
    asks for it. The session ends once they have."""
    runs = {
        mark.args[0] for item in request.session.items for mark in item.iter_markers("background")
    }
    tmp_path_factory.getbasetemp()  # made here, not by the threads at once
    with futures.ThreadPoolExecutor(max(1, len(runs))) as pool:
        if os.environ.get("PYTEST_XDIST_WORKER"):
            # A worker of `pytest -n` collects every test but runs some, and the other
            # workers keep the other cores busy: each run starts when a test first asks.
            yield _StartedOnFirstUse(pool, tmp_path_factory)
        else:
            yield {run: pool.submit(run, tmp_path_factory) for run in runs}


class _StartedOnFirstUse(dict):
    """{run: its Future}, each run submitted to `pool` when first looked up."""

    def __init__(self, pool, tmp_path_factory):
        super().__init__()
        self.pool, self.tmp_path_factory = pool, tmp_path_factory

    def __missing__(self, run):
        self[run] = future = self.pool.submit(run, self.tmp_path_factory)
        return future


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
