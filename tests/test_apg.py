"""Analytic policy gradients: the smooth costs, finite gradients, descent, the stage."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tiny_configs import tiny_config
from umpjax.evaluation import memory
from umpjax.learning.apg import learner as apg
from umpjax.learning.apg.params import APGParams
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation.learner import make_imitation
from umpjax.policies import gnn, policies
from umpjax.sim.world import WorldParams, observe, reset
from umpjax.training import world_from_config


def test_coverage_cost_is_the_softmin_distance_of_each_goal():
    goals = jnp.array([[0.0, 0.0], [3.0, 0.0]])
    positions = jnp.array([[0.0, 1.0], [3.0, 2.0], [9.0, 9.0]])
    tau = 0.25
    d = np.linalg.norm(np.asarray(goals)[:, None] - np.asarray(positions)[None], axis=-1)
    expected = np.mean(-tau * np.log(np.sum(np.exp(-d / tau), axis=1)))
    np.testing.assert_allclose(apg.coverage_cost(positions, goals, tau), expected, rtol=1e-4)
    # A small temperature is the plain nearest-robot distance: here 1 m and 2 m.
    np.testing.assert_allclose(apg.coverage_cost(positions, goals, 1e-3), 1.5, rtol=1e-3)


def test_collision_cost_counts_each_pair_once_and_vanishes_beyond_the_safe_distance():
    safe = 0.15
    apart = jnp.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.2]])
    assert float(apg.collision_cost(apart, safe)) == 0.0
    close = jnp.array([[0.0, 0.0], [0.075, 0.0], [5.0, 5.0]])
    np.testing.assert_allclose(apg.collision_cost(close, safe), (1 - 0.5) ** 2 / 3, rtol=1e-3)
    closer = close.at[1, 0].set(0.03)
    assert float(apg.collision_cost(closer, safe)) > float(apg.collision_cost(close, safe))


def test_costs_have_finite_gradients_on_goals_and_for_coincident_robots():
    x = jnp.array([[1.0, 1.0], [1.0, 1.0], [2.0, 2.0]])  # two robots on the same spot
    g = x  # and every robot on a goal
    grads = jax.grad(lambda x: apg.coverage_cost(x, g, 0.25) + apg.collision_cost(x, 0.15))(x)
    assert np.all(np.isfinite(np.asarray(grads)))


def test_assigned_cost_is_the_mean_distance_to_the_lsap_goals():
    """eq. 17's d_i, σ the optimal assignment (SciPy's LSAP, the oracle)."""
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(0)
    positions, goals = rng.uniform(0, 3, (2, 7, 2)).astype(np.float32)
    d = np.linalg.norm(positions[:, None] - goals[None], axis=-1)
    rows, cols = linear_sum_assignment(d)
    state = reset(jax.random.PRNGKey(0), WorldParams(n_agents=7))._replace(
        positions=jnp.asarray(positions), goals=jnp.asarray(goals)
    )
    goal_of = policies.lsap_solve(state, None).assignment
    np.testing.assert_allclose(
        apg.assigned_cost(state.positions, state.goals, goal_of), d[rows, cols].mean(), rtol=1e-4
    )


@pytest.fixture(scope="module")
def tiny_apg():
    config = tiny_config()
    config.stages = "il,apg"  # the apg block is checked against the world it trains in
    world = world_from_config(config)
    il = make_imitation(TrainingParams.from_config(config))
    actor_params = il.init(jax.random.PRNGKey(0)).actor.params
    return config, world, actor_params


@pytest.fixture(scope="module")
def tiny_learner(tiny_apg):
    """The APG learner of `tiny_apg` over two team sizes (`apg.team_sizes`: each epoch
    runs its trajectories at each size in turn), its chunk traced and compiled once for
    the tests."""
    config, _, _ = tiny_apg
    config = config.copy_and_resolve_references()
    config.apg.team_sizes = "4,6"
    return apg.make_apg(TrainingParams.from_config(config))


@pytest.mark.parametrize("coverage", ["softmin", "assigned"])
def test_a_gradient_step_lowers_the_window_cost(tiny_apg, tiny_learner, coverage):
    config, world, actor_params = tiny_apg
    states = jax.vmap(lambda k: reset(k, world))(jax.random.split(jax.random.PRNGKey(5), 4))
    a = APGParams.from_config({**config.apg, "coverage_cost": coverage})
    expert = jax.vmap(lambda s: policies.lsap_solve(s, None))(states)
    expert = expert if coverage == "assigned" else None
    actor = tiny_learner.actor

    def cost(params):
        return apg.window_cost(actor, params, states, expert, world, a, world.horizon)[0]

    value_and_grad = jax.jit(jax.value_and_grad(cost))  # one program for both points
    value, grads = value_and_grad(actor_params)
    assert np.isfinite(float(value))
    step = 1e-2 / float(jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(grads))))
    moved = jax.tree.map(lambda p, g: p - step * g, actor_params, grads)
    assert float(value_and_grad(moved)[0]) < float(value)


def test_the_coverage_term_is_discounted_by_coverage_gamma(tiny_apg, tiny_learner):
    """Without collisions the window cost is Σ_t γ^t (1/N) Σ_j softmin_i ||x_i(t) − g_j||,
    γ = apg.coverage_gamma (0: the world's γ, eq. 10's; 1: every step alike)."""
    config, world, actor_params = tiny_apg
    states = jax.vmap(lambda k: reset(k, world))(jax.random.split(jax.random.PRNGKey(5), 4))
    base = APGParams.from_config({**config.apg, "collision_weight": 0.0})

    def cost(coverage_gamma, steps):
        a = dataclasses.replace(base, coverage_gamma=coverage_gamma)
        return float(
            apg.window_cost(tiny_learner.actor, actor_params, states, None, world, a, steps)[0]
        )

    first = cost(1.0, 1)
    second = cost(1.0, 2) - first  # the undiscounted cost of step 2
    for coverage_gamma, gamma in ((0.0, world.gamma), (0.5, 0.5)):
        np.testing.assert_allclose(
            cost(coverage_gamma, 2), gamma * first + gamma**2 * second, rtol=1e-5
        )


def test_apg_trains_the_memory_through_time(tiny_apg):
    """With `network.memory`, the window's gradient reaches the GRU and its read-back
    (IL's gradient cannot: it trains at h = 0), and the window hands its robots' states on."""
    config, world, _ = tiny_apg
    a = APGParams.from_config(config.apg)
    actor = gnn.Actor(
        features=8, filter_taps=2, num_layers=1, mlp_layers=1, mlp_features=8, memory=3
    )
    states = jax.vmap(lambda k: reset(k, world))(jax.random.split(jax.random.PRNGKey(5), 2))
    hidden = jnp.zeros((2 * world.n_agents, 3))
    graph = observe(states.positions, states.goals, states.velocity, world)
    params = actor.init(jax.random.PRNGKey(0), graph)

    def cost(params):
        value, aux = apg.window_cost(actor, params, states, None, world, a, 4, None, hidden)
        return value, aux[3]

    gradient = jax.jit(jax.grad(cost, has_aux=True))
    grads, after = gradient(params)
    norm = lambda g, module: float(optax.global_norm(g["params"]["gnn"][module]))  # noqa: E731
    # at the start only the read-back learns (the GRU's output is not read yet) ...
    assert norm(grads, "recall") > 0 and norm(grads, "memory") == 0
    # ... and once it reads, the GRU learns too
    recall = params["params"]["gnn"]["recall"]
    recall["kernel"] = -1e-2 * grads["params"]["gnn"]["recall"]["kernel"]
    assert norm(gradient(params)[0], "memory") > 0
    assert after.shape == hidden.shape and float(jnp.abs(after).max()) > 0


def test_stage_trains_the_actor_and_reports_its_costs(tiny_apg, tiny_learner):
    _, _, actor_params = tiny_apg
    state = tiny_learner.init(jax.random.PRNGKey(1), actor_params)
    state, metrics = tiny_learner.train_chunk(state, 2)
    assert int(state.epoch) == 2
    for name in (
        "cost",
        "coverage_cost",
        "collision_cost",
        "grad_norm",
        "discounted_coverage",
        "collisions",
    ):
        assert metrics[name].shape == (2,) and np.all(np.isfinite(metrics[name])), name
    moved = jax.tree.map(
        lambda a, b: np.any(np.asarray(a) != np.asarray(b)), actor_params, state.policy_params
    )
    assert any(jax.tree.leaves(moved))


def test_window_must_divide_the_horizon(tiny_apg):
    config, world, _ = tiny_apg
    config = config.copy_and_resolve_references()
    config.apg.window = 3  # T = 8
    with pytest.raises(
        ValueError,
        match=r"apg.window=3: must be a positive divisor of the "
        r"horizon T=8",
    ):
        apg.make_apg(TrainingParams.from_config(config))


def test_a_window_with_non_finite_gradients_is_skipped(tiny_apg, tiny_learner):
    _, _, actor_params = tiny_apg
    broken = jax.tree.map(lambda p: p.at[(0,) * p.ndim].set(jnp.nan), actor_params)
    state = tiny_learner.init(jax.random.PRNGKey(1), broken)
    before = jax.tree.map(np.array, state.actor)  # params, optimizer state and step
    state, metrics = tiny_learner.train_chunk(state, 2)  # the chunk of the test above
    np.testing.assert_array_equal(metrics["skipped"], [1.0, 1.0])  # every window of each epoch
    jax.tree.map(np.testing.assert_array_equal, before, state.actor)


def test_densities_draw_each_trajectory_in_its_own_square(tiny_apg):
    config, world, _ = tiny_apg
    a = APGParams.from_config({**config.apg, "trajectories": 4, "densities": "0.25,4"})
    states = apg.start_states(jax.random.PRNGKey(3), world, a)
    reach = np.asarray(jnp.max(jnp.concatenate([states.positions, states.goals], 1), (1, 2)))
    sides = np.sqrt(world.n_agents / np.array([0.25, 4.0, 0.25, 4.0]))
    assert np.all(reach <= sides) and np.all(reach[[0, 2]] > sides[1])
    plain = apg.start_states(jax.random.PRNGKey(3), world, APGParams(trajectories=4))
    assert float(jnp.max(plain.positions)) <= world.width  # '': the world's density


@pytest.mark.parametrize(
    "name, value",
    [("densities", v) for v in ("0,1", "1,1", "a", "1,inf")]
    + [("team_sizes", v) for v in ("0,6", "4,4", "a", "2.5")],
)
def test_densities_and_team_sizes_must_be_distinct_and_positive(name, value):
    refused = r".*(is not a positive (number|integer)|a value appears twice)"
    with pytest.raises(ValueError, match=rf"apg.{name}=.*: {refused}"):
        APGParams(**{name: value})


def test_a_density_too_dense_to_sample_is_refused_before_training(tiny_apg):
    config, world, _ = tiny_apg
    config = config.copy_and_resolve_references()
    config.apg.densities = "1,40"
    with pytest.raises(ValueError, match=r"density=40.0: robots .* cannot be sampled"):
        apg.make_apg(TrainingParams.from_config(config))


def test_team_sizes_run_every_size_in_turn_each_epoch(tiny_apg, tiny_learner):
    config, world, actor_params = tiny_apg
    state = tiny_learner.init(jax.random.PRNGKey(1), actor_params)
    state, metrics = tiny_learner.train_chunk(state, 2)  # the chunk of the tests above
    windows = world.horizon // config.apg.window
    assert int(state.actor.step) == 2 * 2 * windows  # an Adam step per window of each size
    assert all(np.all(np.isfinite(v)) for v in metrics.values())


def test_the_memory_estimate_counts_the_largest_team_size(tiny_apg):
    _, world, _ = tiny_apg
    plain, sized = APGParams(), APGParams(team_sizes=f"{world.n_agents},2000")
    assert sized.sizes(world) == (world.n_agents, 2000)
    assert memory.stage_bytes(world, sized, 2) > memory.stage_bytes(world, plain, 2)
