"""Specification of umpjax.sim.world (docs/design.md §3, §4, paper §II): the square,
sampling, dynamics, observations and the kNN communication graph.

Tiny worlds only; every jitted function is compiled once per module (module fixtures).
"""

import jax
import jax.numpy as jnp
import jraph
import numpy as np
import pytest

from umpjax.sim import layouts, neighbors, world
from umpjax.sim.world import State, WorldParams

# ρ = 5 is Table II's densest column: the sampling tests run where separation is hardest.
# (The packing fraction N·π(s/2)²/w² = ρ·π(s/2)² does not depend on N.)
SMALL = WorldParams(n_agents=16, density=5.0, horizon=10)
NUM_SEEDS = 64


def make_state(positions, goals, velocity=None, t=0):
    positions = jnp.asarray(positions, jnp.float32)
    velocity = jnp.zeros_like(positions) if velocity is None else jnp.asarray(velocity, jnp.float32)
    return State(
        positions=positions,
        goals=jnp.asarray(goals, jnp.float32),
        velocity=velocity,
        t=jnp.array(t, jnp.int32),
        feasible=jnp.array(True),
    )


def pairwise_np(a, b):
    return np.linalg.norm(np.asarray(a)[:, None, :] - np.asarray(b)[None, :, :], axis=-1)


# --------------------------------------------------------------------------------------
# WorldParams
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "n, rho, width",
    [(100, 1.0, 10.0), (20, 0.2, 10.0), (50, 2.0, 5.0), (500, 5.0, 10.0), (12, 3.0, 2.0)],
)
def test_width_is_sqrt_of_n_over_density(n, rho, width):
    assert WorldParams(n_agents=n, density=rho).width == pytest.approx(width)


def test_defaults_are_the_papers_and_observation_has_2_times_1_plus_2k_numbers():
    p = WorldParams()
    assert (
        p.n_agents,
        p.density,
        p.radius,
        p.min_separation,
        p.dt,
        p.max_speed,
        p.horizon,
        p.k,
        p.coverage_radius,
        p.gamma,
    ) == (100, 1.0, 0.05, 0.2, 0.1, 0.5, 200, 3, 0.2, 0.99)
    assert p.width == pytest.approx(10.0)
    assert p.obs_dim == 14
    assert WorldParams(n_agents=10, k=2).obs_dim == 10


def test_params_are_hashable_static_settings():
    assert hash(WorldParams(n_agents=10)) == hash(WorldParams(n_agents=10))
    assert WorldParams(n_agents=10) != WorldParams(n_agents=11)


@pytest.mark.parametrize("n", [20, 50, 100, 200, 500])
@pytest.mark.parametrize("rho", [0.2, 0.5, 1.0, 2.0, 5.0])
def test_every_world_of_the_papers_table_ii_grid_is_accepted(n, rho):
    assert WorldParams(n_agents=n, density=rho).width == pytest.approx(np.sqrt(n / rho))


@pytest.mark.parametrize(
    "changes, names",
    [
        (dict(n_agents=100, density=50.0), r"density=50"),
        (dict(n_agents=20, density=1000.0), r"density=1000"),
        (dict(n_agents=10, k=10), r"k=10"),
        (dict(n_agents=10, k=12), r"k=12"),
        (dict(n_agents=10, k=0), r"k=0"),
        (dict(n_agents=1, k=1), r"n_agents=1"),
        (dict(n_agents=0), r"n_agents=0"),
        (dict(dt=0.0), r"dt=0"),
        (dict(dt=-0.1), r"dt=-0.1"),
        (dict(radius=0.0), r"radius=0"),
        (dict(radius=-0.05), r"radius=-0.05"),
        (dict(max_speed=0.0), r"max_speed=0"),
        (dict(max_speed=-0.5), r"max_speed=-0.5"),
        (dict(horizon=0), r"horizon=0"),
        (dict(density=0.0), r"density=0"),
        (dict(coverage_radius=0.0), r"coverage_radius=0"),
    ],
)
def test_invalid_params_raise_value_error_naming_the_value(changes, names):
    with pytest.raises(ValueError, match=names):
        WorldParams(**changes)


# --------------------------------------------------------------------------------------
# Sampling (reset)
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def reset_batch():
    """64 resets of SMALL, one jitted vmap."""
    keys = jax.random.split(jax.random.PRNGKey(0), NUM_SEEDS)
    states = jax.jit(jax.vmap(lambda k: world.reset(k, SMALL)))(keys)
    return keys, jax.tree.map(np.asarray, states)


@pytest.fixture(scope="module")
def reset_single():
    return jax.jit(lambda k: world.reset(k, SMALL))


def test_reset_shapes_zero_velocity_and_t0(reset_batch):
    _, s = reset_batch
    n = SMALL.n_agents
    assert s.positions.shape == (NUM_SEEDS, n, 2) and s.goals.shape == (NUM_SEEDS, n, 2)
    assert s.velocity.shape == (NUM_SEEDS, n, 2)
    np.testing.assert_array_equal(s.velocity, 0.0)
    np.testing.assert_array_equal(s.t, 0)


def test_reset_samples_robots_and_goals_inside_the_square(reset_batch):
    _, s = reset_batch
    w = SMALL.width
    for pts in (s.positions, s.goals):
        assert np.all(pts >= 0.0) and np.all(pts <= w)
        assert np.all(np.isfinite(pts))


def test_reset_samples_uniformly_over_the_whole_square(reset_batch):
    _, s = reset_batch
    w = SMALL.width
    for pts in (s.positions, s.goals):
        flat = pts.reshape(-1, 2)
        np.testing.assert_allclose(flat.mean(axis=0), w / 2, atol=0.1 * w)
        assert np.all(flat.min(axis=0) < 0.05 * w) and np.all(flat.max(axis=0) > 0.95 * w)
        # each quadrant gets about a quarter of the points
        quadrant = (flat[:, 0] > w / 2).astype(int) * 2 + (flat[:, 1] > w / 2)
        counts = np.bincount(quadrant, minlength=4) / len(flat)
        np.testing.assert_allclose(counts, 0.25, atol=0.06)


def test_reset_keeps_robots_apart_and_goals_apart(reset_batch):
    _, s = reset_batch
    n = SMALL.n_agents
    off_diagonal = ~np.eye(n, dtype=bool)
    for b in range(NUM_SEEDS):
        for pts in (s.positions[b], s.goals[b]):
            d = pairwise_np(pts, pts)[off_diagonal]
            assert d.min() >= SMALL.min_separation - 1e-5, f"seed {b}: {d.min()}"


def test_reset_reports_feasible_sampling(reset_batch):
    _, s = reset_batch
    assert s.feasible.dtype == np.bool_ and np.all(s.feasible)


def test_reset_same_key_same_world_and_vmap_matches_single(reset_batch, reset_single):
    keys, s = reset_batch
    for b in (0, 7):
        one = reset_single(keys[b])
        again = reset_single(keys[b])
        np.testing.assert_array_equal(one.positions, again.positions)
        np.testing.assert_array_equal(one.goals, again.goals)
        np.testing.assert_allclose(one.positions, s.positions[b], rtol=0, atol=1e-6)
        np.testing.assert_allclose(one.goals, s.goals[b], rtol=0, atol=1e-6)


def test_reset_different_keys_give_different_worlds(reset_batch):
    _, s = reset_batch
    assert not np.allclose(s.positions[0], s.positions[1])
    assert not np.allclose(s.goals[0], s.goals[1])
    # robots and goals are drawn independently
    assert not np.allclose(s.positions[0], s.goals[0])


def test_sampling_fails_loudly_when_separation_is_impossible():
    """10 points 1 m apart do not fit in a 1 m square: `ok` must say so."""
    unit = jax.random.uniform(jax.random.PRNGKey(0), (10, 128, 2))
    sample = jax.jit(layouts.place_separated)
    points, ok = sample(unit * 1.0, 1.0)
    assert points.shape == (10, 2)
    assert not bool(ok)
    _, ok = sample(unit * 10.0, 0.2)
    assert bool(ok)


# From CELL_LIST_MIN_N points the sampler checks candidates on a hashed grid; it must
# choose exactly what the all-pairs sampler chooses, on every layout and when it fails.
LARGE = WorldParams(n_agents=neighbors.CELL_LIST_MIN_N, density=1.0)


@pytest.fixture(scope="module")
def both_samplers():
    s = LARGE.min_separation
    return (
        jax.jit(lambda c: layouts._place_separated_all_pairs(c, s)),
        jax.jit(lambda c: layouts.place_separated(c, s)),
    )


def _large_candidates(scenario, density, seed):
    params = LARGE.replace(scenario=scenario, density=density)
    key = jax.random.PRNGKey(seed)
    return layouts.scenario_candidates(key, params, params.width, goals=False)


@pytest.mark.parametrize(
    "scenario, density",
    [
        ("uniform", 1.0),
        ("uniform", 5.0),
        ("uniform", 0.2),
        ("gaussian_uniform", 1.0),
        ("clusters_25", 1.0),
        ("circle", 1.25),
    ],
)
def test_the_hashed_grid_sampler_chooses_what_all_pairs_chooses(both_samplers, scenario, density):
    all_pairs, hashed = both_samplers
    for seed in (0, 1):
        candidates = _large_candidates(scenario, density, seed)
        (a, ok_a), (b, ok_b) = all_pairs(candidates), hashed(candidates)
        np.testing.assert_array_equal(a, b)
        assert bool(ok_a) and bool(ok_b)
        d = pairwise_np(b, b)[~np.eye(len(b), dtype=bool)]
        assert d.min() >= LARGE.min_separation


def test_blocks_the_hashed_sampler_cannot_place_at_once_are_placed_one_point_at_a_time(
    both_samplers,
):
    """The sampler places `sampler_block` points at once where that gives the choices of
    one at a time. Here each block's second point has its first candidates just beside
    the first point's (the block's choices come closer than s), and a point in ten has
    its first eight candidates on points placed before it (none of them is clear): the
    choices are still all-pairs', alone and under vmap beside an ordinary sample."""
    s = LARGE.min_separation
    block = layouts.sampler_block(LARGE.n_agents)
    assert block > 1
    ordinary = _large_candidates("uniform", 1.0, 2)
    close = ordinary.at[1::block].set(ordinary[0::block] + jnp.array([0.3 * s, 0.0]))
    refused = close.at[10::10, :8].set(close[0:-10:10, :1])
    all_pairs, hashed = both_samplers
    for candidates in (close, refused):
        (a, ok_a), (b, ok_b) = all_pairs(candidates), hashed(candidates)
        np.testing.assert_array_equal(a, b)
        assert bool(ok_a) and bool(ok_b)
    batched = jax.jit(jax.vmap(lambda c: layouts.place_separated(c, s)))
    points, _ = batched(jnp.stack([ordinary, refused]))
    np.testing.assert_array_equal(points[0], all_pairs(ordinary)[0])
    np.testing.assert_array_equal(points[1], all_pairs(refused)[0])


def test_the_hashed_grid_sampler_fails_where_all_pairs_fails(both_samplers):
    """1000 points 0.2 m apart do not fit in a 3 m square (nor on cell boundaries)."""
    all_pairs, hashed = both_samplers
    candidates = jnp.round(_large_candidates("uniform", 1.0, 0) * 0.09, 1)
    (a, ok_a), (b, ok_b) = all_pairs(candidates), hashed(candidates)
    np.testing.assert_array_equal(a, b)
    assert not bool(ok_a) and not bool(ok_b)


def test_an_overflowing_bucket_falls_back_to_all_pairs(both_samplers, monkeypatch):
    monkeypatch.setattr(layouts, "_BUCKET_SLOTS", 1)  # read when tracing: a new compile
    hashed = jax.jit(jax.vmap(lambda c: layouts.place_separated(c, LARGE.min_separation)))
    candidates = jnp.stack([_large_candidates("clusters_25", 1.0, seed) for seed in (0, 1)])
    points, ok = hashed(candidates)
    for b in range(2):
        np.testing.assert_array_equal(points[b], both_samplers[0](candidates[b])[0])
    assert ok.all()


def test_reset_stores_a_large_team_in_the_order_of_its_cells_with_its_numbers(reset_batch):
    """From the threshold each set's rows are in cell order and `ids` number them (a
    permutation); below it the rows are the sample's order (no ids)."""
    s = jax.jit(lambda k: world.reset(k, LARGE))(jax.random.PRNGKey(3))
    n = LARGE.n_agents
    for points, ids in ((s.positions, s.ids), (s.goals, s.goal_ids)):
        np.testing.assert_array_equal(np.sort(np.asarray(ids)), np.arange(n))
        assert not np.array_equal(np.asarray(ids), np.arange(n))
        np.testing.assert_array_equal(jax.jit(neighbors.spatial_order)(points), np.arange(n))
    assert reset_batch[1].ids is None and reset_batch[1].goal_ids is None


@pytest.mark.parametrize("n", [neighbors.CELL_LIST_MIN_N - 200, neighbors.CELL_LIST_MIN_N])
def test_a_world_senses_the_same_in_any_row_order_with_its_ids(n):
    """Robots and goals on lattices (every robot with four goals and four robots at one
    distance: ties everywhere), stored in a random order with their ids, sense what the
    same world stored in id order senses, on both neighbour paths; without the ids the
    ties go elsewhere."""
    side = int(np.ceil(np.sqrt(n)))
    lattice = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    robots, goals = 0.5 * lattice, 0.5 * lattice + 0.25
    params = WorldParams(n_agents=n, density=4.0)
    rng = np.random.default_rng(0)
    rows, goal_rows = rng.permutation(n), rng.permutation(n)  # row r holds robot rows[r]
    plain = make_state(robots, goals)
    shuffled = make_state(robots[rows], goals[goal_rows])
    sense = jax.jit(lambda st: world.sense(st, params))
    want = sense(plain)
    where = np.argsort(rows)  # the row of each robot
    for ids, same in ((rows, True), (None, False)):
        got = sense(
            shuffled._replace(
                ids=None if ids is None else jnp.asarray(rows, jnp.int32),
                goal_ids=None if ids is None else jnp.asarray(goal_rows, jnp.int32),
            )
        )
        neighbors_ = rows[np.asarray(got.neighbors)][where]
        goals_ = goal_rows[np.asarray(got.nearest_goals)][where]
        observation = np.asarray(got.observation)[where]
        checks = (
            np.array_equal(neighbors_, want.neighbors),
            np.array_equal(goals_, want.nearest_goals),
            np.array_equal(observation, want.observation),
        )
        assert all(checks) if same else not any(checks[:2])


# --------------------------------------------------------------------------------------
# Dynamics (step)
# --------------------------------------------------------------------------------------
P3 = WorldParams(n_agents=3, k=1)


def test_step_clips_speed_to_u_max_keeping_direction():
    state = make_state([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], np.zeros((3, 2)))
    action = jnp.array([[3.0, 4.0], [0.0, -10.0], [-0.6, 0.8]])
    new = world.step(state, action, P3)
    expected_u = np.array([[0.3, 0.4], [0.0, -0.5], [-0.3, 0.4]])
    np.testing.assert_allclose(new.velocity, expected_u, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(new.velocity, axis=1), 0.5, atol=1e-6)
    np.testing.assert_allclose(
        new.positions, np.asarray(state.positions) + 0.1 * expected_u, atol=1e-6
    )


def test_step_leaves_small_actions_unchanged_and_moves_x_by_dt_u():
    state = make_state([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], np.zeros((3, 2)))
    action = jnp.array([[0.1, -0.2], [0.0, 0.0], [0.3, 0.4]])  # last one exactly at u_max
    new = world.step(state, action, P3)
    np.testing.assert_allclose(new.velocity, action, atol=1e-7)
    np.testing.assert_allclose(
        new.positions, np.asarray(state.positions) + 0.1 * np.asarray(action), atol=1e-6
    )
    assert np.all(np.isfinite(np.asarray(new.velocity)))


def test_step_increments_t_and_keeps_goals():
    goals = np.arange(6.0).reshape(3, 2)
    state = make_state(np.ones((3, 2)), goals, t=4)
    new = world.step(state, jnp.ones((3, 2)), P3)
    assert int(new.t) == 5
    np.testing.assert_array_equal(new.goals, goals)
    new = world.step(new, jnp.ones((3, 2)), P3)
    assert int(new.t) == 6


def test_step_uses_params_dt_and_max_speed():
    params = WorldParams(n_agents=3, k=1, dt=0.5, max_speed=2.0)
    state = make_state(np.zeros((3, 2)), np.zeros((3, 2)))
    new = world.step(state, jnp.array([[10.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), params)
    np.testing.assert_allclose(new.positions, [[1.0, 0.0], [0.0, 0.5], [0.0, 0.0]], atol=1e-6)


def test_step_is_jittable():
    f = jax.jit(lambda s, a: world.step(s, a, P3))
    state = make_state(np.zeros((3, 2)), np.zeros((3, 2)))
    new = f(state, jnp.array([[3.0, 4.0], [0.0, 0.0], [0.1, 0.0]]))
    np.testing.assert_allclose(new.positions, [[0.03, 0.04], [0.0, 0.0], [0.01, 0.0]], atol=1e-6)


# --------------------------------------------------------------------------------------
# Observations (sense)
# --------------------------------------------------------------------------------------
# Hand-made scene, k = 3. Distances from robot 0 at the origin: robots 1..4 at 1, 2, 3, 4;
# goals 1, 2, 3, 0 at 0.5, 1.5, 2.5, 5 (goal 4 far away).
SCENE_ROBOTS = [[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [-3.0, 0.0], [0.0, -4.0]]
SCENE_GOALS = [[0.0, 5.0], [0.5, 0.0], [-1.5, 0.0], [0.0, -2.5], [10.0, 10.0]]
P5 = WorldParams(n_agents=5, k=3)
sense_jit = jax.jit(world.sense, static_argnums=1)


def test_observation_layout_by_hand():
    """o_i = [v_i, g_(1..k) - x_i nearest first, x_(1..k) - x_i nearest other robots first]."""
    velocity = np.zeros((5, 2))
    velocity[0] = [0.1, -0.2]
    velocity[1] = [0.3, 0.0]
    obs = sense_jit(make_state(SCENE_ROBOTS, SCENE_GOALS, velocity, t=3), P5)
    assert obs.observation.shape == (5, 14)
    robot0 = [
        0.1,
        -0.2,  # own velocity
        0.5,
        0.0,
        -1.5,
        0.0,
        0.0,
        -2.5,  # goals 1, 2, 3 minus x_0
        1.0,
        0.0,
        0.0,
        2.0,
        -3.0,
        0.0,
    ]  # robots 1, 2, 3 minus x_0
    np.testing.assert_allclose(obs.observation[0], robot0, atol=1e-6)
    # Robot 1 at (1, 0): robots 0 (1), 2 (√5), 3 (4), 4 (√17); goals 1 (0.5), 2 (2.5),
    # 3 (√7.25), 0 (√26).
    robot1 = [0.3, 0.0, -0.5, 0.0, -2.5, 0.0, -1.0, -2.5, -1.0, 0.0, -1.0, 2.0, -4.0, 0.0]
    np.testing.assert_allclose(obs.observation[1], robot1, atol=1e-6)
    np.testing.assert_array_equal(obs.neighbors[0], [1, 2, 3])
    np.testing.assert_array_equal(obs.neighbors[1], [0, 2, 3])
    np.testing.assert_array_equal(obs.nearest_goals[0], [1, 2, 3])
    np.testing.assert_array_equal(obs.nearest_goals[1], [1, 2, 3])


def test_free_goal_sensing_skips_the_goals_other_robots_hold():
    """goal_sensing='free' (docs/design.md §4): a robot observes the k nearest goals that no
    other robot holds; a goal two robots cover is held by the nearer; too few left: the
    nearest held ones follow. The baselines' `nearest_goals` stay the geometric ones."""
    robots = jnp.array([[0.0, 0.0], [1.0, 0.0], [1.05, 0.0]])
    goals = jnp.array([[1.0, 0.0], [0.5, 0.0], [3.0, 0.0], [-2.0, 0.0]])
    picked = world.free_goals(robots, goals, 3, 0.2)
    # Robot 1 holds goal 0 (robot 2 covers it too, 0.05 m off): robots 0 and 2 skip it.
    np.testing.assert_array_equal(picked, [[1, 3, 2], [0, 1, 2], [1, 2, 3]])
    # Each robot holds one goal: its own, then the other robot's.
    held = jnp.array([[0.0, 0.0], [1.0, 0.0]])
    np.testing.assert_array_equal(world.free_goals(held, held, 2, 0.2), [[0, 1], [1, 0]])
    # Out of reach of the radius a goal is nobody's: robot 1 sees goal 0 before its own.
    apart = jnp.array([[0.0, 0.0], [0.9, 0.0]])
    np.testing.assert_array_equal(world.free_goals(apart, held, 2, 0.2), [[0, 1], [1, 0]])
    np.testing.assert_array_equal(world.free_goals(apart, held + 0.45, 2, 0.2), [[0, 1], [0, 1]])

    state = make_state(SCENE_ROBOTS, SCENE_GOALS, np.zeros((5, 2)), t=0)
    nearest, free = (sense_jit(state, P5.replace(goal_sensing=g)) for g in world.GOAL_SENSING)
    np.testing.assert_array_equal(free.nearest_goals, nearest.nearest_goals)
    picked = world.free_goals(state.positions, state.goals, 3, P5.coverage_radius)
    offsets = state.goals[picked] - state.positions[:, None, :]
    np.testing.assert_allclose(free.observation[:, 2:8], offsets.reshape(5, 6), atol=1e-6)
    np.testing.assert_array_equal(free.observation[:, 8:], nearest.observation[:, 8:])


def test_free_goal_sensing_is_refused_where_the_grid_ranks_neighbours():
    with pytest.raises(ValueError, match="goal_sensing='free': .* n_agents < 1000"):
        WorldParams(n_agents=1000, goal_sensing="free")
    with pytest.raises(ValueError, match="goal_sensing='any': allowed: nearest, free"):
        WorldParams(goal_sensing="any")


def test_observation_velocity_is_zero_at_reset_then_the_last_clipped_action(reset_single):
    state = reset_single(jax.random.PRNGKey(5))
    obs = sense_jit(state, SMALL).observation
    np.testing.assert_array_equal(obs[:, :2], 0.0)
    action = jnp.tile(jnp.array([[3.0, 4.0]]), (SMALL.n_agents, 1))
    obs = sense_jit(world.step(state, action, SMALL), SMALL).observation
    np.testing.assert_allclose(obs[:, :2], np.tile([[0.3, 0.4]], (SMALL.n_agents, 1)), atol=1e-6)


@pytest.fixture(scope="module")
def sensed_batch(reset_batch):
    _, s = reset_batch
    states = jax.tree.map(jnp.asarray, s)
    sensing = jax.jit(jax.vmap(lambda st: world.sense(st, SMALL)))(states)
    return s, jax.tree.map(np.asarray, sensing)


def test_sense_finds_the_true_k_nearest_others_and_goals_nearest_first(sensed_batch):
    s, sensing = sensed_batch
    n, k = SMALL.n_agents, SMALL.k
    for b in range(16):
        x, g = s.positions[b], s.goals[b]
        d = pairwise_np(x, x)
        np.fill_diagonal(d, np.inf)
        np.testing.assert_array_equal(sensing.neighbors[b], np.argsort(d, axis=1)[:, :k])
        dg = pairwise_np(x, g)
        np.testing.assert_array_equal(sensing.nearest_goals[b], np.argsort(dg, axis=1)[:, :k])
        assert not np.any(sensing.neighbors[b] == np.arange(n)[:, None]), "self observed"
        obs = sensing.observation[b]
        goal_offsets = g[sensing.nearest_goals[b]] - x[:, None, :]
        robot_offsets = x[sensing.neighbors[b]] - x[:, None, :]
        np.testing.assert_allclose(obs[:, 2 : 2 + 2 * k], goal_offsets.reshape(n, -1), atol=1e-5)
        np.testing.assert_allclose(obs[:, 2 + 2 * k :], robot_offsets.reshape(n, -1), atol=1e-5)


# --------------------------------------------------------------------------------------
# Communication graph (graphs_tuple)
# --------------------------------------------------------------------------------------
def test_graph_edges_are_exactly_the_knn_one_sim(sensed_batch):
    """S_ij = 1 iff j ∈ N_i: receiver i gets one edge from each of its k nearest others."""
    s, sensing = sensed_batch
    n, k = SMALL.n_agents, SMALL.k
    g = world.graphs_tuple(jnp.asarray(sensing.observation[0]), jnp.asarray(sensing.neighbors[0]))
    senders, receivers = np.asarray(g.senders), np.asarray(g.receivers)
    assert senders.shape == receivers.shape == (n * k,)
    d = pairwise_np(s.positions[0], s.positions[0])
    np.fill_diagonal(d, np.inf)
    expected = {(int(j), i) for i in range(n) for j in np.argsort(d[i])[:k]}
    assert set(zip(senders.tolist(), receivers.tolist())) == expected
    assert len(expected) == n * k  # no duplicate edges
    assert not np.any(senders == receivers), "self loop"
    assert np.all(np.diff(receivers) >= 0), "receivers not sorted"
    np.testing.assert_array_equal(g.n_node, [n])
    np.testing.assert_array_equal(g.n_edge, [n * k])
    np.testing.assert_array_equal(g.nodes, sensing.observation[0])
    # every node has in-degree exactly k
    np.testing.assert_array_equal(np.bincount(receivers, minlength=n), k)


def test_graph_of_a_batch_offsets_node_indices_per_sim(sensed_batch):
    _, sensing = sensed_batch
    n, k, b = SMALL.n_agents, SMALL.k, 3
    obs, nbrs = sensing.observation[:b], sensing.neighbors[:b]
    g = world.graphs_tuple(jnp.asarray(obs), jnp.asarray(nbrs))
    assert g.nodes.shape == (b * n, SMALL.obs_dim)
    np.testing.assert_array_equal(g.n_node, [n] * b)
    np.testing.assert_array_equal(g.n_edge, [n * k] * b)
    senders, receivers = np.asarray(g.senders), np.asarray(g.receivers)
    assert np.all(np.diff(receivers) >= 0)
    for i in range(b):
        sl = slice(i * n * k, (i + 1) * n * k)
        assert np.all((senders[sl] >= i * n) & (senders[sl] < (i + 1) * n)), "edge across sims"
        single = world.graphs_tuple(jnp.asarray(obs[i]), jnp.asarray(nbrs[i]))
        np.testing.assert_array_equal(senders[sl], np.asarray(single.senders) + i * n)
        np.testing.assert_array_equal(receivers[sl], np.asarray(single.receivers) + i * n)
    # the same as jraph's own batching of the single-sim graphs
    ref = jraph.batch(
        [world.graphs_tuple(jnp.asarray(obs[i]), jnp.asarray(nbrs[i])) for i in range(b)]
    )
    for field in ("nodes", "senders", "receivers", "n_node", "n_edge"):
        np.testing.assert_array_equal(getattr(g, field), getattr(ref, field), err_msg=field)


def test_graph_of_leading_batch_dims_flattens_them(sensed_batch):
    _, sensing = sensed_batch
    n, k = SMALL.n_agents, SMALL.k
    obs = sensing.observation[:6].reshape(2, 3, n, -1)
    nbrs = sensing.neighbors[:6].reshape(2, 3, n, k)
    g = world.graphs_tuple(jnp.asarray(obs), jnp.asarray(nbrs))
    flat = world.graphs_tuple(
        jnp.asarray(sensing.observation[:6]), jnp.asarray(sensing.neighbors[:6])
    )
    for field in ("nodes", "senders", "receivers", "n_node", "n_edge"):
        np.testing.assert_array_equal(getattr(g, field), getattr(flat, field), err_msg=field)
