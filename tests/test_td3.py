"""TD3 fine-tuning (§III-C, §IV-B): schedule, one update against the equations (the clipped
double-Q target, the policy delay, the TD3+BC actor objective), collection (the
reward of eq. 17 is specified with the metrics, tests/test_rollout.py)."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from oracles import lsap_expert_action
from tiny_configs import tiny_config
from umpjax.configs import il_rl
from umpjax.learning import buffer
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation.learner import make_imitation
from umpjax.learning.td3 import learner as td3
from umpjax.sim.world import observe
from umpjax.training import world_from_config


@pytest.mark.parametrize(
    "epoch, actor_lr, critic_lr",
    [(0, 0.0, 1e-4), (99, 0.0, 1e-4), (125, 5e-6, 7.5e-5), (150, 1e-5, 5e-5), (400, 1e-5, 5e-5)],
)
def test_paper_learning_rate_schedule(epoch, actor_lr, critic_lr):
    block = il_rl.get_config().td3
    got_actor, got_critic = td3.learning_rates(epoch, block)
    np.testing.assert_allclose(
        [got_actor, got_critic], [actor_lr, critic_lr], rtol=1e-5, atol=1e-12
    )


@pytest.fixture(scope="module")
def tiny_td3():
    """The tiny config's TD3 learner, its params, and a maker of fresh learner states (a
    training chunk donates the state it is given). TD3+BC, with a target smoothing noise
    wide enough that its clip and the speed clip both act on a tiny batch; the critics
    regress on Monte-Carlo returns in epoch 0, on the 3-step TD target from epoch 1."""
    config = tiny_config()
    config.td3.update(
        bc_weight=2.5, target_noise=1.0, target_noise_clip=0.4, monte_carlo_epochs=1, n_step=3
    )
    params = TrainingParams.from_config(config)
    il_params = make_imitation(params).init(jax.random.PRNGKey(0)).actor.params
    learner = td3.make_td3(params)

    def fresh_state():
        return learner.init(jax.random.PRNGKey(1), jax.tree.map(jnp.copy, il_params))

    return learner, params, fresh_state


def test_actor_is_frozen_while_its_learning_rate_is_zero(tiny_td3):
    learner, _, fresh_state = tiny_td3
    state = fresh_state()
    before = jax.tree.map(np.array, (state.actor.params, state.critic.params))
    state, m = learner.train_chunk(state, 1)  # epoch 0: actor lr 0
    assert float(m["actor_lr"][0]) == 0.0
    jax.tree.map(np.testing.assert_array_equal, before[0], state.actor.params)
    moved = jax.tree.map(lambda a, b: np.any(a != np.asarray(b)), before[1], state.critic.params)
    assert any(jax.tree.leaves(moved)), "the critic did not learn"
    actor_after_frozen = jax.tree.map(np.array, state.actor.params)
    state, m = learner.train_chunk(state, 1)  # epoch 1: ramp done, actor lr > 0
    assert float(m["actor_lr"][0]) > 0.0
    moved = jax.tree.map(
        lambda a, b: np.any(a != np.asarray(b)), actor_after_frozen, state.actor.params
    )
    assert any(jax.tree.leaves(moved)), "the actor did not move once its lr was positive"
    assert np.isfinite(float(m["critic_loss"][0])) and np.isfinite(float(m["q"][0]))
    assert np.isfinite(float(m["start_q"][0])) and np.isfinite(float(m["start_return"][0]))


def _speed_clipped(u, max_speed):
    """Each velocity rescaled to norm <= u_max (eq. 4)."""
    speed = np.linalg.norm(u, axis=-1, keepdims=True)
    return u * np.minimum(1.0, max_speed / np.maximum(speed, 1e-12))


def _direct_target_and_critic_loss(state, key, params, actor, critic):
    """TD3's critic step on the batch that update(state, key) draws, by NumPy on the
    networks' outputs: the n-step reward r and the state s' = s_{t+m} it bootstraps from,
    m = min(n, T − t), as each transition records them
    (`test_transitions_record_their_n_step_reward_and_bootstrap_state`); ã = clip(π'(s')
    + clip(ε, −c, c)), ε ~ N(0, σ²); y = r + γ^m·min(Q'_1, Q'_2)(s', ã), no done term
    (every robot stays in the task to the horizon); loss = mean over robots of
    Σ_k (Q_k(s, u) − y)²."""
    block, world = params.blocks["td3"], params.world
    sample_key, noise_key = jax.random.split(key)
    batch = jax.tree.map(np.asarray, buffer.sample(state.buffer, sample_key, block.batch_size))
    graph = observe(batch.positions, batch.goals, batch.velocity, world, batch.t)
    next_graph = observe(
        batch.bootstrap_positions, batch.goals, batch.bootstrap_velocity, world, batch.bootstrap_t
    )
    m = batch.bootstrap_t - batch.t
    np.testing.assert_array_equal(m, np.minimum(block.n_step, world.horizon - batch.t))
    assert block.n_step in m, "the batch should hold a full n-step transition"
    next_action = np.asarray(actor.apply(state.target_actor_params, next_graph), np.float64)
    noise = block.target_noise * np.asarray(jax.random.normal(noise_key, next_action.shape))
    smoothed = next_action + np.clip(noise, -block.target_noise_clip, block.target_noise_clip)
    # The tiny batch exercises both clips.
    assert np.any(np.abs(noise) > block.target_noise_clip)
    assert np.any(np.linalg.norm(smoothed, axis=-1) > world.max_speed)
    smoothed = _speed_clipped(smoothed, world.max_speed)
    q_next = np.asarray(critic.apply(state.target_critic_params, next_graph, smoothed))
    discount = np.repeat(block.gamma ** m.astype(np.float64), world.n_agents)
    y = batch.n_step_reward.reshape(-1) + discount * np.minimum(q_next[0], q_next[1])
    q = np.asarray(critic.apply(state.critic.params, graph, batch.action.reshape(-1, 2)))
    return graph, batch.expert_action.reshape(-1, 2), np.mean(np.sum((q - y) ** 2, 0)), q[0]


def test_one_update_matches_td3_computed_directly(tiny_td3):
    """Two consecutive TD3 updates on a trained tiny learner against the equations: the
    critic regresses on the clipped double-Q target every update; the actor and the
    target networks move only on every `policy_delay`-th (here the second), the actor
    by TD3+BC's −mean Q_1(s, π(s))/mean|Q_1| + w·mean||π(s) − u*||²/u_max² on the
    critic just updated, the targets by θ' ← τθ + (1 − τ)θ'."""
    learner, params, fresh_state = tiny_td3
    block, world = params.blocks["td3"], params.world
    critic = params.network.twin_critic(world.horizon)
    assert block.policy_delay == 2 and block.bc_weight > 0
    state = fresh_state()
    for _ in range(2):  # fills the buffer; the second epoch sets a positive actor lr
        state, _ = learner.train_chunk(state, 1)
    assert int(state.critic.step) % block.policy_delay == 0
    update = jax.jit(learner.update)
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    leaves = lambda tree: [np.asarray(x) for x in jax.tree.leaves(tree)]  # noqa: E731

    # Update 1: the critic only.
    _, _, c_loss, q1 = _direct_target_and_critic_loss(state, keys[0], params, learner.actor, critic)
    after, losses = update(state, keys[0])
    np.testing.assert_allclose(losses["critic_loss"], c_loss, rtol=1e-5)
    np.testing.assert_allclose(losses["q"], np.mean(q1), rtol=1e-5, atol=1e-7)
    assert np.isnan(losses["actor_loss"]) and np.isnan(losses["bc_loss"])
    for kept in ("actor", "target_actor_params", "target_critic_params"):
        for a, b in zip(leaves(getattr(state, kept)), leaves(getattr(after, kept))):
            np.testing.assert_array_equal(a, b, err_msg=kept)
    assert any(np.any(a != b) for a, b in zip(leaves(state.critic), leaves(after.critic)))
    state = after

    # Update 2: critic, then actor and targets.
    graph, expert, c_loss, _ = _direct_target_and_critic_loss(
        state, keys[1], params, learner.actor, critic
    )
    after, losses = update(state, keys[1])
    np.testing.assert_allclose(losses["critic_loss"], c_loss, rtol=1e-5)
    action = np.asarray(learner.actor.apply(state.actor.params, graph), np.float64)
    q = np.asarray(critic.apply(after.critic.params, graph, action)[0], np.float64)
    bc = np.mean(np.sum((action - expert) ** 2, -1)) / world.max_speed**2
    np.testing.assert_allclose(losses["bc_loss"], bc, rtol=1e-5)
    objective = -np.mean(q) / (np.mean(np.abs(q)) + 1e-6) + block.bc_weight * bc
    np.testing.assert_allclose(losses["actor_loss"], objective, rtol=1e-5)
    assert int(after.actor.step) == int(state.actor.step) + 1
    assert any(np.any(a != b) for a, b in zip(leaves(state.actor), leaves(after.actor)))
    for online, target in (("actor", "target_actor_params"), ("critic", "target_critic_params")):
        for new, old, got in zip(
            leaves(getattr(after, online).params),
            leaves(getattr(state, target)),
            leaves(getattr(after, target)),
        ):
            np.testing.assert_allclose(got, block.tau * new + (1 - block.tau) * old, rtol=1e-6)


def test_start_values_are_the_critics_q_of_first_steps_against_their_return(tiny_td3):
    """The Q-against-return check each TD3 epoch logs: Q_1 on every trajectory's first
    state and applied action, against Σ_t γ^t r_t over the T steps plus the last reward
    held for ever, γ^T·r_{T−1}/(1 − γ) (no `done`: the critic values an endless task)."""
    learner, params, fresh_state = tiny_td3
    block, world = params.blocks["td3"], params.world
    critic = params.network.twin_critic(world.horizon)
    state = fresh_state()
    transitions = jax.jit(lambda p, k: td3.collect(learner.actor, p, k, world, block))(
        state.actor.params, jax.random.PRNGKey(3)
    )
    q, g = td3.start_values(critic, state.critic.params, transitions, world)
    horizon, n = world.horizon, world.n_agents
    rewards = np.asarray(transitions.reward, np.float64).reshape(block.trajectories, horizon, n)
    returns = sum(block.gamma**t * rewards[:, t] for t in range(horizon))
    returns = returns + block.gamma**horizon * rewards[:, -1] / (1 - block.gamma)
    first = np.arange(block.trajectories) * horizon
    assert np.all(np.asarray(transitions.t)[first] == 0)
    take = lambda x: np.asarray(x)[first]  # noqa: E731
    graph = observe(
        take(transitions.positions),
        take(transitions.goals),
        take(transitions.velocity),
        world,
        take(transitions.t),
    )
    q_direct = critic.apply(state.critic.params, graph, take(transitions.action).reshape(-1, 2))
    np.testing.assert_allclose(q, np.mean(np.asarray(q_direct)[0]), rtol=1e-5)
    np.testing.assert_allclose(g, np.mean(returns), rtol=1e-5)
    # Every transition records the return from its own state, G_t, by the same sum.
    recorded = np.asarray(transitions.ret).reshape(block.trajectories, horizon, n)
    for t in (0, 1, horizon // 2, horizon - 1):
        g_t = sum(block.gamma ** (s - t) * rewards[:, s] for s in range(t, horizon))
        g_t = g_t + block.gamma ** (horizon - t) * rewards[:, -1] / (1 - block.gamma)
        np.testing.assert_allclose(recorded[:, t], g_t, rtol=1e-5, atol=1e-5)


def test_transitions_record_their_n_step_reward_and_bootstrap_state(tiny_td3):
    """Each transition's n-step reward is Σ_{k<m} γ^k·r_{t+k} and its bootstrap state
    s_{t+m}, m = min(n, T − t): a later state of its own trajectory, or past the horizon
    the trajectory's last, s_T = x_{T−1} + dt·clip(u_{T−1}) (eq. 5); at n = 1, r_t and
    s_{t+1}, the paper's one-step target."""
    learner, params, fresh_state = tiny_td3
    block, world = params.blocks["td3"], params.world
    n, horizon = block.n_step, world.horizon
    assert 1 < n < horizon
    transitions = jax.jit(lambda p, k: td3.collect(learner.actor, p, k, world, block))(
        fresh_state().actor.params, jax.random.PRNGKey(4)
    )
    by_trajectory = lambda x: np.asarray(x).reshape(block.trajectories, horizon, *x.shape[1:])  # noqa: E731
    got = jax.tree.map(by_trajectory, transitions)
    rewards = np.asarray(got.reward, np.float64)
    u_last = _speed_clipped(got.action[:, -1], world.max_speed)
    last_positions = got.positions[:, -1] + world.dt * u_last
    for t in (0, 1, horizon - n, horizon - n + 1, horizon - 1):
        m = min(n, horizon - t)
        np.testing.assert_array_equal(got.bootstrap_t[:, t], t + m)
        expected = sum(block.gamma**k * rewards[:, t + k] for k in range(m))
        np.testing.assert_allclose(got.n_step_reward[:, t], expected, rtol=1e-5, atol=1e-6)
        if t + m < horizon:
            np.testing.assert_array_equal(got.bootstrap_positions[:, t], got.positions[:, t + m])
            np.testing.assert_array_equal(got.bootstrap_velocity[:, t], got.velocity[:, t + m])
        else:
            np.testing.assert_allclose(got.bootstrap_positions[:, t], last_positions, atol=1e-6)
            np.testing.assert_allclose(got.bootstrap_velocity[:, t], u_last, atol=1e-6)
    # n = 1 on the same trajectory: the one-step reward and the next state.
    first = jax.tree.map(lambda x: x[0], got)
    last = types.SimpleNamespace(
        positions=last_positions[0], velocity=u_last[0], t=np.int32(horizon)
    )
    # n beyond the horizon: every reward to T, then s_T, as n = T.
    beyond, to_horizon = (
        td3.n_step_transitions(first, last, n_, block.gamma) for n_ in (10**6, horizon)
    )
    jax.tree.map(np.testing.assert_array_equal, beyond, to_horizon)
    one = td3.n_step_transitions(first, last, 1, block.gamma)
    np.testing.assert_array_equal(one.n_step_reward, first.reward)
    np.testing.assert_array_equal(one.bootstrap_positions[:-1], first.positions[1:])
    np.testing.assert_array_equal(one.bootstrap_t, np.arange(1, horizon + 1))


def test_monte_carlo_epochs_regress_the_critics_on_the_recorded_return(tiny_td3):
    """In its first `monte_carlo_epochs` epochs the critic's target is each sampled
    transition's recorded return, not the TD target: loss = mean Σ_k (Q_k(s, u) − G)²."""
    learner, params, fresh_state = tiny_td3
    block, world = params.blocks["td3"], params.world
    critic = params.network.twin_critic(world.horizon)
    state, _ = learner.train_chunk(fresh_state(), 1)  # fills the buffer
    assert int(state.epoch) == block.monte_carlo_epochs == 1
    key = jax.random.PRNGKey(5)
    batch = jax.tree.map(
        np.asarray, buffer.sample(state.buffer, jax.random.split(key)[0], block.batch_size)
    )
    graph = observe(batch.positions, batch.goals, batch.velocity, world, batch.t)
    q = np.asarray(critic.apply(state.critic.params, graph, batch.action.reshape(-1, 2)))
    expected = np.mean(np.sum((q - batch.ret.reshape(-1)) ** 2, 0))
    update = jax.jit(learner.update)
    _, losses = update(state._replace(epoch=jnp.zeros_like(state.epoch)), key)  # epoch 0
    np.testing.assert_allclose(losses["critic_loss"], expected, rtol=1e-5)
    # From epoch monte_carlo_epochs on, the TD target: another loss on the same batch.
    _, td_losses = update(state, key)
    assert abs(float(td_losses["critic_loss"]) - expected) > 1e-3 * expected


def test_transitions_record_the_lsap_expert_action_at_each_state():
    config = tiny_config()
    world = world_from_config(config)
    params = TrainingParams.from_config(config)
    learner = td3.make_td3(params)
    actor_params = make_imitation(params).init(jax.random.PRNGKey(0)).actor.params
    transitions = jax.jit(lambda p, k: td3.collect(learner.actor, p, k, world, config.td3))(
        actor_params, jax.random.PRNGKey(3)
    )
    transitions = jax.tree.map(np.asarray, transitions)
    assert transitions.expert_action.shape == (
        config.td3.trajectories * world.horizon,
        world.n_agents,
        2,
    )
    for x, g, u in zip(transitions.positions, transitions.goals, transitions.expert_action):
        np.testing.assert_allclose(
            u, lsap_expert_action(x, g, world.max_speed, world.dt), atol=1e-5
        )


def test_actor_objective_is_td3_or_td3_plus_bc():
    nodes = 5
    critic = types.SimpleNamespace(
        apply=lambda params, graph, action: jnp.stack([params * action[:, 0], -action[:, 0]])
    )  # Q_1 = c·u_x; Q_2 must be ignored
    actor = types.SimpleNamespace(apply=lambda params, graph: jnp.tile(params, (nodes, 1)))
    expert = jnp.tile(jnp.array([0.2, -0.1]), (nodes, 1))
    u = jnp.array([0.4, 0.3])
    loss, bc = td3.actor_objective(actor, critic, u, 2.0, None, expert, 0.0, max_speed=0.5)
    np.testing.assert_allclose(loss, -2.0 * 0.4, rtol=1e-6)  # plain TD3: −mean Q_1
    np.testing.assert_allclose(bc, (0.2**2 + 0.4**2) / 0.25, rtol=1e-5)
    loss, _ = td3.actor_objective(actor, critic, u, 2.0, None, expert, 3.0, max_speed=0.5)
    np.testing.assert_allclose(loss, -1.0 + 3.0 * bc, rtol=1e-5)  # Q/mean|Q| + w·bc
    # The normalized Q term has a bounded pull: a large bc_weight lands on the expert.
    step = jax.jit(
        jax.grad(
            lambda p: td3.actor_objective(
                actor, critic, p, 2.0, None, expert, 100.0, max_speed=0.5
            )[0]
        )
    )
    for _ in range(500):
        u = u - 1e-4 * step(u)
    # Stationary: −1/u_x + 100·2(u_x − 0.2)/0.25 = 0.
    u_x = (0.2 + np.sqrt(0.2**2 + 4 * 0.25 / 200.0)) / 2
    np.testing.assert_allclose(u, [u_x, -0.1], atol=1e-4)
