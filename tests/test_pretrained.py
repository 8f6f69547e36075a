"""The shipped policy (pretrained/cpu): it loads without training and evaluates."""

import os

import jax
import numpy as np

from umpjax.policies.rollout import rollout_batch, summarize
from umpjax.sim.world import WorldParams
from umpjax.storage import checkpoints, trained

SHIPPED = os.path.join(os.path.dirname(__file__), os.pardir, "pretrained", "cpu")


def test_shipped_policy_loads_and_covers_goals_at_another_team_size():
    assert checkpoints.trained_stages(SHIPPED) == ["il", "apg"]
    world = WorldParams(n_agents=20, density=1.0, horizon=60)
    policy = trained.load_policy(SHIPPED)  # the latest stage: APG
    traj = jax.jit(lambda keys: rollout_batch(policy, keys, world))(
        jax.random.split(jax.random.PRNGKey(0), 4)
    )
    scores = summarize(traj, world)
    # A trained policy covers goals that its random start did not (c(0) is chance).
    assert np.all(np.asarray(traj.coverage[:, -1]) > np.asarray(traj.coverage[:, 0]))
    assert np.all(np.isfinite(np.asarray(scores["discounted_coverage"])))
    _, _, record = trained.load_actor_params(SHIPPED, "apg")
    assert record["epoch"] == 200
