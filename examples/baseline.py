"""A baseline of one's own, evaluated paired with CAPT on the same worlds.

    python examples/baseline.py --sims=50 --n_agents=100 --workdir=runs/sticky

`sticky_goal`: each robot picks the nearest goal it senses at t = 0 and keeps heading
for it (a memory: the policy's carry), where `nearest_goal` of docs/api.md re-picks at
every step. Importing this module registers it, so the commands know it too:

    python evaluate.py --import=examples/baseline.py --config.policies=capt,sticky_goal \
      --config.reference=capt --workdir=runs/sticky
"""

from __future__ import annotations

import argparse

from umpjax.evaluation import evaluation
from umpjax.evaluation.params import EvalParams, default_config
from umpjax.policies import policy_names
from umpjax.policies.policies import Policy, head_to
from umpjax.sim.world import WorldParams

NAME = "sticky_goal"


def sticky_goal(params: WorldParams) -> Policy:
    """Each robot heads for the goal nearest to it among those it senses at t = 0."""

    def init(state, sensing):
        return sensing.nearest_goals[:, 0]  # (N,) the goal of each robot, kept

    def act(goal, state, sensing, key):
        return goal, head_to(state.positions, state.goals[goal], params.max_speed, params.dt), {}

    return Policy(init, act)


if NAME not in policy_names.BASELINES:  # imported once per process, by name or by path
    policy_names.register_baseline(
        NAME, policy_names.Baseline(sticky_goal, "Sticky goal", delay_free=True)
    )


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sims", type=int, default=50)
    parser.add_argument("--n_agents", default="100", help="comma-separated team sizes")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--workdir", default="runs/sticky")
    args = parser.parse_args(argv)
    config = default_config()
    config.update(policies=f"capt,{NAME}", reference="capt", gif=False)
    config.update(num_sims=args.sims, n_agents=args.n_agents, horizon=args.horizon)
    try:
        settings = EvalParams.from_config(config)  # a bad value: one line naming it
    except ValueError as error:
        parser.error(str(error))
    results = evaluation.evaluate(settings, args.workdir, log=lambda line: None)
    rows = [row for row in results["rows"] if row["policy"] == NAME]
    for row in rows:
        low, high = row["discounted_coverage_paired_ci95"]
        print(
            f"{NAME} N={row['n_agents']}: discounted coverage {row['discounted_coverage']:.3f}, "
            f"minus CAPT's on the same worlds {row['discounted_coverage_paired_diff']:+.3f} "
            f"[{low:+.3f}, {high:+.3f}], collisions {row['collisions']:.2f}"
        )
    return results


if __name__ == "__main__":
    main()
