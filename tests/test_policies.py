"""Specification of umpjax.policies.policies (docs/design.md §6, paper §II): the LSAP
expert, CAPT and the d-hop baselines.

Hand-made scenes check the decisions; short batched rollouts check the trajectories.
Every jitted function is compiled once per module (module-scoped fixtures).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from umpjax.policies import policies, policy_names, rollout
from umpjax.sim import world
from umpjax.sim.world import State, WorldParams


def make_state(positions, goals):
    positions = jnp.asarray(positions, jnp.float32)
    return State(
        positions=positions,
        goals=jnp.asarray(goals, jnp.float32),
        velocity=jnp.zeros_like(positions),
        t=jnp.array(0, jnp.int32),
        feasible=jnp.array(True),
    )


def pairwise_np(a, b):
    return np.linalg.norm(np.asarray(a)[:, None, :] - np.asarray(b)[None, :, :], axis=-1)


def first_action(policy, state, params):
    """(carry after init, action at t = 0) of `policy` in `state`."""
    sensing = world.sense(state, params)
    carry = policy.init(state, sensing)
    return carry, policy.act(carry, state, sensing, jax.random.PRNGKey(0))[1]


@functools.partial(jax.jit, static_argnames=("name", "params", "steps"))
def simulate(state, name, params, steps):
    """Positions (steps+1, N, 2) of baseline `name` run from a hand-made `state`."""

    def record(memory, state, action, extras, next_state):
        return memory, next_state.positions

    _, positions = rollout.unroll(
        policies.baseline(name, params), state, jax.random.PRNGKey(0), params, steps, record
    )
    return jnp.concatenate([state.positions[None], positions])


def arrival_steps(positions, targets, tol=1e-4):
    """First step at which each robot is within tol of its target: (N,)."""
    at = np.linalg.norm(positions - targets[None], axis=-1) < tol  # (T+1, N)
    assert np.all(at[-1]), "some robot never arrived"
    return np.argmax(at, axis=0)


# --------------------------------------------------------------------------------------
# Fig. 1: LSAP (sum of distances) and CAPT (sum of squared distances) differ
# --------------------------------------------------------------------------------------
FIG1 = make_state([[2.0, 1.0], [0.0, 0.0]], [[3.0, 1.0], [5.0, 0.0]])
P2 = WorldParams(n_agents=2, k=1)


def test_fig1_lsap_assigns_robot1_to_goal1_and_robot2_to_goal2():
    """LSAP cost 1 + 5 = 6 < 2·√10: the solid lines of Fig. 1."""
    carry, action = first_action(policies.lsap(P2), FIG1, P2)
    np.testing.assert_array_equal(carry.assignment, [0, 1])
    # both head right (+x) at u_max
    np.testing.assert_allclose(action, [[0.5, 0.0], [0.5, 0.0]], atol=1e-6)


def test_fig1_capt_assigns_the_crossing_robot1_to_goal2_and_robot2_to_goal1():
    """CAPT cost 2·10 = 20 < 1 + 25: the dashed lines of Fig. 1, both travel √10."""
    plan, action = first_action(policies.capt(P2), FIG1, P2)
    np.testing.assert_allclose(plan.targets, [[5.0, 0.0], [3.0, 1.0]], atol=1e-6)
    unit = np.array([[3.0, -1.0], [3.0, 1.0]]) / np.sqrt(10.0)
    # equal distances, so both move at u_max
    np.testing.assert_allclose(action, 0.5 * unit, atol=1e-6)


# --------------------------------------------------------------------------------------
# LSAP: straight to the assigned goal at u_max, no overshoot
# --------------------------------------------------------------------------------------
# Four robots far apart, each 0.72, 0.33, 0.5, 0.1 m from the goal straight ahead of it.
STRAIGHT = make_state(
    [[0.0, 0.0], [5.0, 5.0], [10.0, 0.0], [0.0, 10.0]],
    [[0.72, 0.0], [5.0, 5.33], [10.0, 0.5], [0.0, 10.1]],
)
P4 = WorldParams(n_agents=4, k=2)
STEPS = 60


def test_lsap_goes_straight_at_u_max_reaches_the_goal_exactly_and_stays():
    """Speed min(u_max, d/dt): 0.72 m takes 14 full steps of 0.05 m and one of 0.02 m."""
    x = np.asarray(simulate(STRAIGHT, "lsap", P4, STEPS))
    t = np.arange(STEPS + 1)
    np.testing.assert_allclose(x[:, 0, 0], np.minimum(0.05 * t, 0.72), atol=2e-6)
    np.testing.assert_allclose(x[:, 0, 1], 0.0, atol=1e-7)
    np.testing.assert_allclose(x[:, 1, 1], 5.0 + np.minimum(0.05 * t, 0.33), atol=2e-6)
    np.testing.assert_allclose(x[:, 1, 0], 5.0, atol=1e-7)
    np.testing.assert_array_equal(
        arrival_steps(x, np.asarray(STRAIGHT.goals), 1e-5), [15, 7, 10, 2]
    )


def test_capt_moves_at_constant_speeds_that_make_arrival_simultaneous():
    """t_f = max_i d_i / u_max = 1.44 s: both arrive at step ceil(14.4) = 15, robot 2 at
    speed 0.33 / 1.44."""
    x = np.asarray(simulate(STRAIGHT, "capt", P4, STEPS))
    t = np.arange(STEPS + 1)
    np.testing.assert_allclose(x[:, 0, 0], np.minimum(0.05 * t, 0.72), atol=2e-6)
    slow = 0.33 / 1.44 * 0.1
    np.testing.assert_allclose(x[:, 1, 1], 5.0 + np.minimum(slow * t, 0.33), atol=2e-6)
    np.testing.assert_allclose(x[:, 2, 1], np.minimum(0.5 / 1.44 * 0.1 * t, 0.5), atol=2e-6)
    np.testing.assert_array_equal(
        arrival_steps(x, np.asarray(STRAIGHT.goals), 1e-5), [15, 15, 15, 15]
    )


# Crossing scene: two robots on each side of a column of goals, interleaving as they
# arrive; distances differ, so CAPT's speeds differ.
CROSS_ROBOTS = [[0.0, 0.0], [0.0, 1.2], [4.0, 0.3], [4.5, 1.7]]
CROSS_GOALS = [[2.0, 0.0], [2.0, 0.5], [2.0, 1.0], [2.0, 1.5]]


def test_capt_on_a_crossing_scene_arrives_simultaneously_without_collisions():
    x = np.asarray(simulate(make_state(CROSS_ROBOTS, CROSS_GOALS), "capt", P4, STEPS))
    final = x[-1]
    # every robot ends on a distinct goal
    d = pairwise_np(final, CROSS_GOALS)
    assert sorted(np.argmin(d, axis=1).tolist()) == [0, 1, 2, 3] and np.all(d.min(axis=1) < 1e-4)
    arrive = arrival_steps(x, final)
    assert arrive.max() - arrive.min() <= 1, arrive
    # the robots' distances differ, so the speeds must
    speeds = np.linalg.norm(x[1] - x[0], axis=-1) / P4.dt
    assert speeds.max() == pytest.approx(P4.max_speed, abs=1e-5)
    assert speeds.min() < 0.95 * P4.max_speed
    # constant speed until arrival, then hold
    steps = np.linalg.norm(np.diff(x, axis=0), axis=-1) / P4.dt  # (T, N)
    for i in range(4):
        np.testing.assert_allclose(steps[: arrive[i] - 1, i], speeds[i], atol=1e-4)
        np.testing.assert_allclose(steps[arrive[i] :, i], 0.0, atol=1e-6)
    gaps = [pairwise_np(p, p)[np.triu_indices(4, 1)].min() for p in x]
    assert min(gaps) >= 2 * P4.radius, min(gaps)


# --------------------------------------------------------------------------------------
# Batched rollouts of the centralized experts on random worlds
# --------------------------------------------------------------------------------------
from conftest import EXPERT_WORLD as RAND  # noqa: E402  (N = 10, T = 100)


def _speeds(traj):
    return np.linalg.norm(np.diff(traj.positions, axis=1), axis=-1) / RAND.dt  # (B, T, N)


@pytest.mark.parametrize("name", ["lsap", "capt"])
def test_expert_speeds_never_exceed_u_max_and_every_goal_is_reached(expert_rollouts, name):
    traj = expert_rollouts[name]
    assert np.all(traj.policy_ok), "solver did not converge"
    assert _speeds(traj).max() <= RAND.max_speed * (1 + 1e-5)
    np.testing.assert_array_equal(traj.coverage[:, -1], 1.0)
    for b in range(traj.positions.shape[0]):
        d = pairwise_np(traj.positions[b, -1], traj.goals[b])
        # robots sit exactly on distinct goals: no overshoot, a permutation
        assert np.all(d.min(axis=1) < 1e-4)
        assert len(set(np.argmin(d, axis=1).tolist())) == RAND.n_agents


def test_lsap_robot_moves_at_u_max_unless_it_stops_exactly_on_a_goal(expert_rollouts):
    """Speed min(u_max, d/dt) toward the assigned goal: a slower step ends on a goal."""
    traj = expert_rollouts["lsap"]
    speeds = _speeds(traj)  # (B, T, N)
    after = traj.positions[:, 1:]  # (B, T, N, 2)
    on_goal = (
        np.linalg.norm(after[:, :, :, None] - traj.goals[:, None, None], axis=-1) < 1e-5
    ).any(axis=-1)  # (B, T, N)
    full = np.abs(speeds - RAND.max_speed) < 1e-4
    assert np.all(full | on_goal)
    assert full[:, 0].all() or on_goal[:, 0].any()


def test_capt_is_collision_free_at_the_papers_separation(expert_rollouts):
    """Starts and goals ≥ 0.2 > 2√2·R apart: CAPT's guarantee (Table I: 0.00 collisions)."""
    traj = expert_rollouts["capt"]
    assert np.all(traj.steps["collisions"] == 0)
    gaps = np.linalg.norm(traj.positions[:, :, :, None] - traj.positions[:, :, None], axis=-1)
    n = RAND.n_agents
    gaps = gaps[:, :, ~np.eye(n, dtype=bool)]
    assert gaps.min() >= 2 * RAND.radius


def test_capt_robots_arrive_together_and_hold(expert_rollouts):
    traj = expert_rollouts["capt"]
    for b in range(traj.positions.shape[0]):
        x = traj.positions[b]
        arrive = arrival_steps(x, x[-1])
        moving = arrive > 0  # a robot that starts on its goal has nothing to do
        assert arrive[moving].max() - arrive[moving].min() <= 1, (b, arrive)
        after = np.linalg.norm(np.diff(x[arrive.max() :], axis=0), axis=-1)
        np.testing.assert_allclose(after, 0.0, atol=1e-6)


def test_lsap_discounted_coverage_beats_capt(expert_rollouts):
    """The paper's ordering (Table I: 0.84 vs 0.70): LSAP always moves at u_max."""
    dc = {
        name: rollout.summarize(jax.tree.map(jnp.asarray, t), RAND)["discounted_coverage"]
        for name, t in expert_rollouts.items()
    }
    assert np.all(np.asarray(dc["lsap"]) >= np.asarray(dc["capt"]) - 1e-6)
    assert float(np.mean(dc["lsap"])) > float(np.mean(dc["capt"]))


# --------------------------------------------------------------------------------------
# hop0
# --------------------------------------------------------------------------------------
def test_hop0_heads_to_the_nearest_goal_at_u_max_even_if_another_robot_does():
    """Greedy: both robots chase goal 0 (their nearest), nobody heads to goal 1."""
    state = make_state([[0.0, 0.0], [2.0, 0.0]], [[0.9, 0.0], [10.0, 10.0]])
    _, action = first_action(policies.hop0(P2), state, P2)
    np.testing.assert_allclose(action, [[0.5, 0.0], [-0.5, 0.0]], atol=1e-6)


def test_hop0_does_not_overshoot_a_near_goal():
    state = make_state([[0.0, 0.0], [2.0, 0.0]], [[0.0, -0.01], [10.0, 10.0]])
    _, action = first_action(policies.hop0(P2), state, P2)
    np.testing.assert_allclose(action[0], [0.0, -0.1], atol=1e-6)  # d/dt = 0.01 / 0.1


# --------------------------------------------------------------------------------------
# hopD
# --------------------------------------------------------------------------------------
# Robot 0 at the origin; its three neighbours each sit 0.05 from one of robot 0's three
# nearest goals (which are ≈ 1 away from robot 0). Robot 0's local LSAP (robots 0,1,2,3;
# goals 0,1,2) is then best solved without robot 0 (0.15 < 1): robot 0 is left unassigned.
# Robots 4, 5 and goals 3, 4, 5 are far away.
LEFT_OUT_ROBOTS = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [10.0, 10.0], [10.0, 11.0]]
LEFT_OUT_GOALS = [[1.0, 0.05], [0.05, 1.0], [-1.0, 0.05], [10.0, 10.5], [10.5, 11.0], [11.0, 10.0]]
P6 = WorldParams(n_agents=6, k=3)


def test_hop1_robot_left_unassigned_by_its_local_lsap_stays_put():
    state = make_state(LEFT_OUT_ROBOTS, LEFT_OUT_GOALS)
    sensing = world.sense(state, P6)
    np.testing.assert_array_equal(sensing.neighbors[0], [1, 2, 3])  # the scene is as meant
    np.testing.assert_array_equal(np.sort(sensing.nearest_goals[0]), [0, 1, 2])
    _, action = first_action(policies.hop(P6, 1), state, P6)
    np.testing.assert_allclose(action[0], [0.0, 0.0], atol=1e-7)
    # the neighbours head to the goal next to them (0.05 away: d/dt = 0.5 = u_max)
    np.testing.assert_allclose(action[1], [0.0, 0.5], atol=1e-5)
    np.testing.assert_allclose(action[2], [0.5, 0.0], atol=1e-5)
    np.testing.assert_allclose(action[3], [0.0, 0.5], atol=1e-5)


def _hop_reference(positions, goals, k, hops, max_speed, dt):
    """The d-hop policy of docs/design.md §6 written out with numpy + scipy, robot by robot."""
    n = len(positions)
    d = pairwise_np(positions, positions)
    np.fill_diagonal(d, np.inf)
    neighbors = np.argsort(d, axis=1)[:, :k]
    nearest_goals = np.argsort(pairwise_np(positions, goals), axis=1)[:, :k]

    def within(i, h):
        reach, frontier = [i], [i]
        for _ in range(h):
            frontier = [int(j) for f in frontier for j in neighbors[f]]
            for j in frontier:
                if j not in reach:
                    reach.append(j)
        return reach  # i first, no repeats

    actions = np.zeros((n, 2))
    for i in range(n):
        robots = within(i, hops)
        goal_ids = sorted({int(g) for r in within(i, hops - 1) for g in nearest_goals[r]})
        rows, cols = linear_sum_assignment(pairwise_np(positions[robots], goals[goal_ids]))
        mine = cols[rows == 0]
        if len(mine):
            offset = goals[goal_ids[mine[0]]] - positions[i]
            dist = np.linalg.norm(offset)
            actions[i] = offset / max(dist, 1e-12) * min(max_speed, dist / dt)
    return actions


HOP = RAND


@pytest.fixture(scope="module")
def hop_cases(expert_rollouts):
    """hop1 and hop2 actions at t = 0 of the eight sampled worlds."""
    traj = expert_rollouts["lsap"]
    states = jax.vmap(make_state)(jnp.asarray(traj.positions[:, 0]), jnp.asarray(traj.goals))
    states = states._replace(
        t=jnp.zeros(len(traj.goals), jnp.int32), feasible=jnp.ones(len(traj.goals), bool)
    )

    def actions(hops):
        policy = policies.hop(HOP, hops)
        return jax.jit(jax.vmap(lambda s: first_action(policy, s, HOP)[1]))(states)

    return (jax.tree.map(np.asarray, states), {h: np.asarray(actions(h)) for h in (1, 2)})


@pytest.mark.parametrize("hops", [1, 2])
def test_hopd_solves_the_local_lsap_over_d_hop_robots_and_their_d_minus_1_hop_goals(
    hop_cases, hops
):
    states, actions = hop_cases
    for b in range(states.positions.shape[0]):
        ref = _hop_reference(
            states.positions[b].astype(np.float64),
            states.goals[b].astype(np.float64),
            HOP.k,
            hops,
            HOP.max_speed,
            HOP.dt,
        )
        np.testing.assert_allclose(actions[hops][b], ref, atol=1e-5, err_msg=f"sim {b}")


def test_hop1_heads_only_to_one_of_the_robots_own_k_nearest_goals(hop_cases):
    states, actions = hop_cases
    for b in range(states.positions.shape[0]):
        x, g = states.positions[b], states.goals[b]
        own = np.argsort(pairwise_np(x, g), axis=1)[:, : HOP.k]
        for i in range(HOP.n_agents):
            u = actions[1][b, i]
            if np.linalg.norm(u) < 1e-7:
                continue  # left unassigned
            direction = (g[own[i]] - x[i]) / np.linalg.norm(g[own[i]] - x[i], axis=1)[:, None]
            cosine = direction @ (u / np.linalg.norm(u))
            assert cosine.max() > 1 - 1e-5, f"sim {b} robot {i} heads elsewhere"


def test_hop1_moves_at_u_max_unless_one_step_lands_on_a_goal(hop_cases):
    states, actions = hop_cases
    speeds = np.linalg.norm(actions[1], axis=-1)  # (B, N)
    assert np.all(speeds <= HOP.max_speed + 1e-6)
    moving = speeds > 1e-7
    assert moving.mean() > 0.5
    landed = states.positions + HOP.dt * actions[1]  # (B, N, 2)
    on_goal = (np.linalg.norm(landed[:, :, None] - states.goals[:, None], axis=-1) < 1e-5).any(
        axis=-1
    )
    full = np.abs(speeds - HOP.max_speed) < 1e-5
    assert np.all(full[moving] | on_goal[moving])


@pytest.mark.parametrize("hops", [0, -1])
def test_hopd_with_d_below_one_raises(hops):
    with pytest.raises(ValueError, match=f"hops={hops}"):
        policies.hop(P6, hops)


# --------------------------------------------------------------------------------------
# baseline(name)
# --------------------------------------------------------------------------------------
def test_baseline_builds_every_named_policy():
    for name in (*policy_names.BASELINES, "hop1", "hop3"):
        policy = policies.baseline(name, P6)
        assert callable(policy.init) and callable(policy.act)


@pytest.mark.parametrize("name", ["nope", "hop", "hopx", "LSAP", ""])
def test_baseline_unknown_name_raises_value_error_naming_it(name):
    with pytest.raises(ValueError, match=repr(name)):
        policies.baseline(name, P6)


# --------------------------------------------------------------------------------------
# The learners' drivers: dagger (IL), with_noise (DART, TD3 exploration)
# --------------------------------------------------------------------------------------
def still(params):
    """A deterministic student that stands still (a stand-in for the GNN)."""
    return policies.learned(lambda actor_params, graph: jnp.zeros((params.n_agents, 2)), None)


@pytest.mark.parametrize("use_expert", [True, False])
def test_dagger_applies_the_drivers_action_and_always_labels_with_the_experts(use_expert):
    driver = policies.dagger(policies.lsap(P2), still(P2), jnp.array(use_expert))
    sensing = world.sense(FIG1, P2)
    _, action, extras = driver.act(driver.init(FIG1, sensing), FIG1, sensing, None)
    expert = [[0.5, 0.0], [0.5, 0.0]]  # Fig. 1's LSAP, both at u_max to the right
    np.testing.assert_allclose(extras["expert_action"], expert, atol=1e-6)
    np.testing.assert_allclose(action, expert if use_expert else 0.0, atol=1e-6)


def test_with_noise_adds_gaussian_noise_from_the_step_key_and_clips_when_asked():
    sensing = world.sense(FIG1, P2)
    key = jax.random.PRNGKey(3)
    noise = 10.0 * jax.random.normal(key, (2, 2))
    _, action, _ = policies.with_noise(still(P2), 10.0).act((), FIG1, sensing, key)
    np.testing.assert_allclose(action, noise, rtol=1e-6)
    _, action, _ = policies.with_noise(still(P2), 10.0, P2.max_speed).act((), FIG1, sensing, key)
    np.testing.assert_allclose(action, world.clip_speed(noise, P2.max_speed), rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(action, axis=-1), P2.max_speed, rtol=1e-5)
