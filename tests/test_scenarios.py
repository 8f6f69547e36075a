"""Start layouts (docs/design.md §3): every scenario keeps the separation, puts robots and
goals where its definition says, rolls out, and refuses an impossible request in one line."""

import math

import jax
import numpy as np
import pytest

from umpjax.policies import policies, rollout
from umpjax.sim import layouts, world
from umpjax.sim.world import WorldParams

N = 20
# The uniform layout's tests are in test_world.py.
SCENARIOS = ("gaussian_uniform", "circle", "two_lines", "clusters_5")


def _min_distance(points):
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    return (d + np.diag(np.full(len(points), np.inf))).min()


@pytest.fixture(scope="module", params=SCENARIOS)
def samples(request):
    """Four short rollouts of hop0: (params, their starts as a State, the trajectories)."""
    params = WorldParams(n_agents=N, scenario=request.param, horizon=5)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    policy = policies.hop0(params)
    traj = jax.jit(lambda k: rollout.rollout_batch(policy, k, params, record_positions=True))(keys)
    traj = jax.device_get(traj)
    starts = world.State(traj.positions[:, 0], traj.goals, None, None, traj.feasible)
    return params, starts, traj


def test_samples_keep_the_separation_of_robots_and_of_goals(samples):
    params, states, _ = samples
    assert states.feasible.all()
    for i in range(4):
        assert _min_distance(states.positions[i]) >= params.min_separation - 1e-6
        assert _min_distance(states.goals[i]) >= params.min_separation - 1e-6


def _in_square(points, w):
    return np.all((points >= 0) & (points <= w))


def test_samples_lie_where_the_scenario_says(samples):
    params, states, _ = samples
    w, s = params.width, params.min_separation
    robots, goals = states.positions, states.goals
    center = np.array([w / 2, w / 2])
    if params.scenario == "two_lines":
        assert np.all((robots[..., 0] >= 0) & (robots[..., 0] <= w / 4))
        assert np.all((goals[..., 0] >= 3 * w / 4) & (goals[..., 0] <= w))
        assert _in_square(robots, w) and _in_square(goals, w)
        return
    if params.cluster_size is None:
        assert _in_square(goals, w)
    if params.scenario == "uniform":
        assert _in_square(robots, w)
    elif params.scenario == "circle":
        r = np.linalg.norm(robots - center, axis=-1)
        assert np.all((r >= 3 * w / 16 - 1e-5) & (r <= 5 * w / 16 + 1e-5))
    elif params.scenario == "gaussian_uniform":
        sigma = s * math.sqrt(N)  # each coordinate of 160 robots: mean and spread
        assert np.abs(robots.mean(axis=(0, 1)) - center).max() < 4 * sigma / math.sqrt(4 * N)
        assert 0.7 * sigma < robots.std(axis=(0, 1)).mean() < 1.4 * sigma
    else:  # clusters_C: the C points of a cluster lie in one disk of radius 2 s sqrt(C)
        size = params.cluster_size
        for points in (robots, goals):
            groups = points.reshape(4, N // size, size, 2)
            spread = np.linalg.norm(groups[:, :, :, None] - groups[:, :, None], axis=-1)
            assert spread.max() <= 2 * 2 * s * math.sqrt(size) + 1e-5


def test_a_rollout_runs_in_every_scenario(samples):
    params, _, traj = samples
    assert traj.coverage.shape == (4, params.horizon + 1)
    assert np.all(np.isfinite(traj.positions)) and np.all(np.isfinite(traj.coverage))


@pytest.mark.parametrize(
    "fields, message",
    [
        (dict(scenario="square"), r"scenario='square': unknown; allowed: uniform, "),
        (dict(scenario="clusters_7"), r"scenario='clusters_7': .* divides n_agents=20"),
        (dict(scenario="clusters_0"), r"scenario='clusters_0'"),
        (dict(scenario="clusters"), r"scenario='clusters'"),
        (dict(scenario="circle", density=2.0), r"density=2.0: .*'circle' .*density <= 1.25"),
        (dict(scenario="two_lines", density=2.0), r"density=2.0: .*'two_lines'.*<= 1.59"),
        (dict(comm_interval=-0.1), r"comm_interval=-0.1: must be 0 .* multiple of dt=0.1"),
        (dict(comm_interval=0.15), r"comm_interval=0.15: must be 0 .* multiple of dt"),
    ],
)
def test_an_impossible_request_is_one_clear_error(fields, message):
    with pytest.raises(ValueError, match=message) as error:
        WorldParams(n_agents=N, **fields)
    assert "\n" not in str(error.value)


def test_the_uniform_scenario_samples_exactly_as_before():
    """The default scenario draws the same candidates with the same key as the sampler it
    replaced, so every result of the default world is unchanged."""
    params = WorldParams(n_agents=N)
    key = jax.random.PRNGKey(7)
    state = world.reset(key, params)
    robot_key, _ = jax.random.split(key)
    old = jax.random.uniform(robot_key, (N, 128, 2), maxval=params.width)
    np.testing.assert_array_equal(
        state.positions, layouts.place_separated(old, params.min_separation)[0]
    )
