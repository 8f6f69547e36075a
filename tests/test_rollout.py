"""Specification of umpjax.sim.metrics and umpjax.policies.rollout (docs/design.md §5,
paper eqs. 7, 8, 10, 17): the scores of a simulation and the compiled rollout that produces them."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from umpjax.policies import gnn, policies, rollout
from umpjax.sim import metrics, neighbors as nb, world
from umpjax.sim.world import WorldParams

# --------------------------------------------------------------------------------------
# Metrics on hand-made scenes
# --------------------------------------------------------------------------------------
GOALS = jnp.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])


def test_coverage_is_the_fraction_of_goals_with_a_robot_strictly_within_r_c():
    robots = jnp.array([[0.0, 0.19], [1.21, 0.0], [5.0, 5.0], [3.0, 0.0]])
    # goal 0 covered (0.19), goal 1 not (0.21), goal 2 not, goal 3 covered (0)
    assert float(metrics.coverage(robots, GOALS, 0.2)) == pytest.approx(0.5)
    assert float(metrics.coverage(GOALS, GOALS, 0.2)) == 1.0
    assert float(metrics.coverage(GOALS + 10.0, GOALS, 0.2)) == 0.0


def test_a_robot_at_exactly_r_c_does_not_cover():
    # 0.25 and 1.25 - 1 are exact in float32
    robots = jnp.array([[0.25, 0.0], [1.25, 0.0], [10.0, 0.0], [10.0, 1.0]])
    assert float(metrics.coverage(robots, GOALS, 0.25)) == 0.0
    assert float(metrics.coverage(robots, GOALS, 0.2500001)) == 0.5


def test_one_robot_covers_every_goal_within_r_c_of_it():
    goals = jnp.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0]])
    robots = jnp.array([[0.05, 0.0], [9.0, 9.0], [8.0, 8.0]])
    assert float(metrics.coverage(robots, goals, 0.2)) == pytest.approx(2 / 3)


def test_pair_collisions_count_unordered_pairs_closer_than_2r_and_p_i_is_ordered():
    robots = jnp.array([[0.0, 0.0], [0.05, 0.0], [0.09, 0.0], [5.0, 5.0], [5.125, 5.0]])
    # pairs (0,1) 0.05, (0,2) 0.09, (1,2) 0.04 < 0.1; (3,4) at 0.125 is not
    np.testing.assert_array_equal(metrics.robot_collisions(robots, 0.1), [2, 2, 2, 0, 0])
    assert int(metrics.pair_collisions(robots, 0.1)) == 3
    # near collisions (4R = 0.2) also count (3,4)
    np.testing.assert_array_equal(metrics.robot_collisions(robots, 0.2), [2, 2, 2, 1, 1])
    assert int(metrics.pair_collisions(robots, 0.2)) == 4


def test_pair_at_exactly_the_threshold_is_not_a_collision():
    robots = jnp.array([[0.0, 0.0], [0.5, 0.0], [9.0, 9.0]])
    assert int(metrics.pair_collisions(robots, 0.5)) == 0
    np.testing.assert_array_equal(metrics.robot_collisions(robots, 0.5), [0, 0, 0])


def test_robot_never_collides_with_itself():
    robots = jnp.array([[0.0, 0.0], [3.0, 0.0]])
    np.testing.assert_array_equal(metrics.robot_collisions(robots, 0.1), [0, 0])


def test_reward_is_eq_17_on_a_hand_made_scene():
    positions = jnp.array([[0.0, 0.0], [0.05, 0.0], [5.0, 5.0]])
    goals = jnp.array([[5.0, 5.1], [0.0, 0.1], [0.3, 0.0]])
    assignment = jnp.array([1, 2, 0])  # robot 0 -> goal 1 (d=0.1), 1 -> 2 (d=0.25), 2 -> 0
    r = metrics.reward(positions, goals, assignment, radius=0.05, alpha=30.0, beta=0.1)
    # Robots 0 and 1 are 0.05 apart (< 2R = 0.1): one collision each.
    expected = [
        np.exp(-1.0) - 30.0,
        np.exp(-((0.25 / 0.1) ** 2)) - 30.0,
        np.exp(-((0.1 / 0.1) ** 2)),
    ]
    np.testing.assert_allclose(r, expected, rtol=1e-5)


def test_discounted_coverage_is_eq_10():
    c = jnp.array([0.0, 0.5, 1.0, 1.0])
    expected = (0.0 + 0.9 * 0.5 + 0.81 + 0.729) / (1 + 0.9 + 0.81 + 0.729)
    assert float(metrics.discounted_coverage(c, 0.9)) == pytest.approx(expected, rel=1e-6)
    # γ = 1: the plain mean
    assert float(metrics.discounted_coverage(c, 1.0)) == pytest.approx(0.625, rel=1e-6)


def test_discounted_coverage_of_constant_coverage_is_that_constant():
    ones = jnp.ones(201)
    assert float(metrics.discounted_coverage(ones, 0.99)) == pytest.approx(1.0, rel=1e-6)
    assert float(metrics.discounted_coverage(0.3 * ones, 0.99)) == pytest.approx(0.3, rel=1e-5)


def test_discounted_coverage_weights_early_coverage_more():
    early = jnp.array([1.0, 0.0, 0.0])
    late = jnp.array([0.0, 0.0, 1.0])
    assert float(metrics.discounted_coverage(early, 0.9)) > float(
        metrics.discounted_coverage(late, 0.9)
    )


def test_discounted_coverage_is_batched_over_leading_dims():
    c = jnp.stack([jnp.ones(5), jnp.zeros(5), jnp.full(5, 0.5)])
    np.testing.assert_allclose(metrics.discounted_coverage(c, 0.99), [1.0, 0.0, 0.5], atol=1e-6)


# --------------------------------------------------------------------------------------
# Rollouts (LSAP, N = 10, T = 100; compiled once per session in conftest)
# --------------------------------------------------------------------------------------
def test_batched_rollout_compiles_once_across_seeds(lsap_batch_fn, expert_rollouts, expert_keys):
    """The conftest function is wrapped in chex.assert_max_traces(n=1): new seeds (and a
    repeated call) must reuse the compiled program."""
    other = jax.random.split(jax.random.PRNGKey(99), expert_keys.shape[0])
    a = lsap_batch_fn(other)
    b = lsap_batch_fn(jax.random.split(jax.random.PRNGKey(100), expert_keys.shape[0]))
    assert not np.allclose(a.coverage, b.coverage) or not np.allclose(a.goals, b.goals)


def test_a_trace_count_guard_really_catches_recompilation():
    """Control for the test above: a new static setting retraces and chex says so."""
    f = jax.jit(chex.assert_max_traces(lambda x: x * 2, n=1))
    f(jnp.ones(3))
    f(jnp.zeros(3))
    with pytest.raises(AssertionError):
        f(jnp.ones(4))


def test_scores_have_t_plus_1_entries_and_positions_start_at_reset(expert_rollouts, expert_world):
    traj = expert_rollouts["lsap"]
    b, t1, n = 8, expert_world.horizon + 1, expert_world.n_agents
    assert traj.coverage.shape == (b, t1)
    assert {name: x.shape for name, x in traj.steps.items()} == {
        "coverage": (b, t1),
        "collisions": (b, t1),
        "near_collisions": (b, t1),
    }
    assert traj.positions.shape == (b, t1, n, 2)
    assert traj.goals.shape == (b, n, 2)
    assert np.all(traj.feasible) and np.all(traj.policy_ok)
    # positions[0] is a freshly sampled world: inside the square, robots apart
    x0 = traj.positions[:, 0]
    assert np.all(x0 >= 0) and np.all(x0 <= expert_world.width)
    gaps = np.linalg.norm(x0[:, :, None] - x0[:, None], axis=-1)[:, ~np.eye(n, dtype=bool)]
    assert gaps.min() >= expert_world.min_separation - 1e-5
    # ... and the first recorded step is one step of at most dt·u_max
    moved = np.linalg.norm(traj.positions[:, 1] - x0, axis=-1)
    assert moved.max() <= expert_world.dt * expert_world.max_speed + 1e-6
    assert moved.max() > 0


def test_positions_0_are_the_worlds_reset_by_the_rollout_key(
    expert_rollouts, expert_keys, expert_world
):
    """The rollout's world comes from `reset`: same sampler, same constraints."""
    reset_key = jax.random.split(expert_keys[0])[0]
    state = world.reset(reset_key, expert_world)
    traj = expert_rollouts["lsap"]
    np.testing.assert_allclose(traj.positions[0, 0], state.positions, atol=1e-6)
    np.testing.assert_allclose(traj.goals[0], state.goals, atol=1e-6)


def test_every_state_t_0_to_T_is_scored_from_its_positions(expert_rollouts, expert_world):
    traj = expert_rollouts["lsap"]
    p = expert_world
    for b in (0, 5):
        for t in (0, 1, 2, 30, p.horizon):
            x, g = jnp.asarray(traj.positions[b, t]), jnp.asarray(traj.goals[b])
            assert traj.coverage[b, t] == pytest.approx(
                float(metrics.coverage(x, g, p.coverage_radius))
            )
            collisions, near = traj.steps["collisions"], traj.steps["near_collisions"]
            assert collisions[b, t] == int(metrics.pair_collisions(x, 2 * p.radius))
            assert near[b, t] == int(metrics.pair_collisions(x, 4 * p.radius))


def test_a_large_scene_scores_on_one_grid_what_each_count_finds_on_its_own():
    """From CELL_LIST_MIN_N robots the three scores share one count grid (over robots and
    goals, cells of the largest radius) and both collision radii count in one pass: the
    same numbers as each count on its own grid, here with goals far outside the robots'
    square, robots in pairs and triples (collisions at both radii) and a robot on a goal."""
    rng = np.random.default_rng(0)
    p = world.WorldParams(n_agents=nb.CELL_LIST_MIN_N)
    x = rng.uniform(0, 30, (p.n_agents, 2)).astype(np.float32)
    x[1::3] = x[0::3][: len(x[1::3])] + [1.5 * p.radius, 0]  # closer than 2R
    x[2::3] = x[0::3][: len(x[2::3])] + [0, 3.5 * p.radius]  # closer than 4R
    g = rng.uniform(-20, 60, (p.n_agents, 2)).astype(np.float32)
    g[:50] = x[:50] + [0.5 * p.coverage_radius, 0]
    scores = jax.jit(lambda s: rollout.scores(s, p))(
        world.State(jnp.asarray(x), jnp.asarray(g), jnp.zeros_like(x), 0, True)
    )
    x, g = jnp.asarray(x), jnp.asarray(g)
    assert int(scores["collisions"]) == int(metrics.pair_collisions(x, 2 * p.radius)) > 300
    assert int(scores["near_collisions"]) == int(metrics.pair_collisions(x, 4 * p.radius))
    assert int(scores["near_collisions"]) > int(scores["collisions"])
    assert float(scores["coverage"]) == float(metrics.coverage(x, g, p.coverage_radius)) >= 0.05


def test_summarize_is_eq_10_and_sums_collisions_over_all_t_plus_1_states(
    expert_rollouts, expert_world
):
    traj = expert_rollouts["lsap"]
    s = rollout.summarize(jax.tree.map(jnp.asarray, traj), expert_world)
    weights = 0.99 ** np.arange(expert_world.horizon + 1)
    np.testing.assert_allclose(
        s["discounted_coverage"], (traj.coverage * weights).sum(-1) / weights.sum(), rtol=1e-5
    )
    np.testing.assert_array_equal(s["collisions"], traj.steps["collisions"].sum(-1))
    np.testing.assert_array_equal(s["near_collisions"], traj.steps["near_collisions"].sum(-1))


def test_same_key_gives_identical_numbers(lsap_batch_fn, expert_rollouts, expert_keys):
    again = jax.tree.map(np.asarray, lsap_batch_fn(expert_keys))
    first = expert_rollouts["lsap"]
    for field in ("steps", "positions", "goals"):
        jax.tree.map(np.testing.assert_array_equal, getattr(again, field), getattr(first, field))


def test_different_keys_give_different_simulations(expert_rollouts):
    traj = expert_rollouts["lsap"]
    assert not np.allclose(traj.goals[0], traj.goals[1])
    assert not np.allclose(traj.coverage[0], traj.coverage[1])


# Small, cheap world for the single-vs-batched comparison (hop0 has no solver).
TINY = WorldParams(n_agents=6, density=1.0, horizon=15)


@pytest.fixture(scope="module")
def tiny_runs():
    policy = policies.hop0(TINY)
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    single = jax.jit(lambda k: rollout.rollout(policy, k, TINY))
    batched = jax.jit(lambda k: rollout.rollout_batch(policy, k, TINY))
    return keys, [single(k) for k in keys], batched(keys)


def test_vmapped_rollouts_equal_a_loop_of_single_rollouts(tiny_runs):
    keys, loop, batched = tiny_runs
    for i in range(len(keys)):
        for field in ("steps", "goals", "feasible"):
            jax.tree.map(
                lambda a, b: np.testing.assert_allclose(a[i], b, atol=1e-6, err_msg=field),
                getattr(batched, field),
                getattr(loop[i], field),
            )


def test_rollout_without_recording_has_no_positions(tiny_runs):
    _, loop, batched = tiny_runs
    assert loop[0].positions is None and batched.positions is None
    assert loop[0].coverage.shape == (TINY.horizon + 1,)
    assert batched.coverage.shape == (3, TINY.horizon + 1)


def test_unroll_steps_the_world_and_threads_the_records_memory():
    policy = policies.with_noise(policies.hop0(TINY), 1.0)  # a noisy action, then clipped

    def record(memory, state, action, extras, next_state):
        return memory + 1, (state, action, next_state)

    start = world.reset(jax.random.PRNGKey(0), TINY)
    (last, _, memory), (states, actions, nexts) = jax.jit(
        lambda s: rollout.unroll(policy, s, jax.random.PRNGKey(1), TINY, 5, record, 0)
    )(start)
    assert int(memory) == 5 and int(last.t) == 5
    # next_state is world.step(state, action) (eq. 5: the action clipped to u_max) ...
    stepped = jax.vmap(lambda s, a: world.step(s, a, TINY))(states, actions)
    chex.assert_trees_all_close(stepped, nexts, atol=1e-6)
    assert np.linalg.norm(actions, axis=-1).max() > TINY.max_speed  # the clip mattered
    # ... and the state of the step after it.
    chex.assert_trees_all_close(
        jax.tree.map(lambda x: x[1:], states), jax.tree.map(lambda x: x[:-1], nexts), atol=0
    )
    np.testing.assert_array_equal(states.positions[0], start.positions)


def test_a_batch_of_one_gives_the_numbers_of_the_vmapped_rollout():
    """A GNN (its world unbatched, the actor under a vmap of one behind a barrier): the
    scores and positions of `vmap(rollout)` to the bit; without the barrier they differ."""
    params = WorldParams(n_agents=20, horizon=3)
    actor = gnn.Actor(
        features=8, filter_taps=2, num_layers=1, mlp_layers=1, mlp_features=8, aggregation="edge"
    )
    state = world.reset(jax.random.PRNGKey(0), params)
    sensing = world.sense(state, params)
    actor_params = actor.init(
        jax.random.PRNGKey(1), world.graphs_tuple(sensing.observation, sensing.neighbors)
    )
    policy = policies.actor_policy(actor, actor_params)
    keys = jax.random.split(jax.random.PRNGKey(2), 1)
    one = jax.jit(lambda k: rollout.rollout_batch(policy, k, params, record_positions=True))
    vmapped = jax.jit(jax.vmap(lambda k: rollout.rollout(policy, k, params, record_positions=True)))
    got, want = one(keys), vmapped(keys)
    assert np.all(np.asarray(want.positions[0, -1]) != np.asarray(want.positions[0, 0]))
    jax.tree.map(np.testing.assert_array_equal, got, want)


@pytest.mark.parametrize("key", [jax.random.PRNGKey(0), jax.random.key(0)], ids=["raw", "typed"])
def test_rollout_batch_of_one_key_and_rollout_of_a_batch_say_what_they_take(key):
    policy = policies.hop0(TINY)
    with pytest.raises(ValueError, match=r"is one key; rollout_batch needs a batch of keys"):
        rollout.rollout_batch(policy, key, TINY)
    with pytest.raises(ValueError, match=r"is a batch of keys; rollout takes one key"):
        rollout.rollout(policy, jax.random.split(key, 2), TINY)
