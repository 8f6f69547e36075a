"""A trained memoryless policy as the start of a fine-tuning with a memory: writes a new
workdir whose `il` policy is the given stage's policy inside an actor with
`network.memory=H` (the GRU fresh, its read-back at zero, so the same policy), ready for
`train.py --config.stages=apg --config.network.memory=H`.

    python examples/with_memory.py --workdir=exports/wide-seed0 --out=runs/mem --memory=64
    python train.py --config=configs/il_rl.py:wide --config.stages=apg \\
      --config.network.memory=64 --workdir=runs/mem
"""

from __future__ import annotations

import argparse
import os

import jax

from umpjax.learning import hparams, stages, trained
from umpjax.policies.network_params import NetworkParams
from umpjax.sim.world import observe, reset
from umpjax.storage import checkpoints


def with_memory(workdir: str, out: str, memory: int, stage: str | None = None) -> str:
    """Writes `out`/policies/il (see the module's docstring); returns `out`."""
    if memory < 1:
        raise ValueError(f"memory={memory}: must be an integer >= 1")
    if os.path.exists(os.path.join(out, "policies")):
        raise FileExistsError(f"out={out!r}: has policies already; choose a new directory")
    _, params, record = trained.load_actor_params(workdir, stage)
    config = checkpoints.read_config(workdir)
    network = NetworkParams.from_config({**config.network, "memory": memory})
    world = hparams.world_from_config(config.world)
    actor = network.actor(world.max_speed, world.horizon)
    start = reset(jax.random.PRNGKey(0), world)
    fresh = actor.init(
        jax.random.PRNGKey(0), observe(start.positions, start.goals, start.velocity, world)
    )
    merged = {"params": {"gnn": {**fresh["params"]["gnn"], **params["params"]["gnn"]}}}
    like = stages.abstract_actor_params(actor, world)
    if jax.tree.structure(merged) != jax.tree.structure(like):
        raise ValueError(f"checkpoint={workdir!r}: its policy is not a GNN actor of its config")
    checkpoints.save_policy(out, "il", merged, {"epoch": record["epoch"], "history": []})
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", required=True, help="a training or exported workdir")
    parser.add_argument("--out", required=True, help="the new workdir")
    parser.add_argument("--memory", type=int, default=64, help="floats of each robot's state")
    parser.add_argument("--stage", default=None, help="the stage whose policy (default: latest)")
    args = parser.parse_args(argv)
    print(f"wrote {with_memory(args.workdir, args.out, args.memory, args.stage)}/policies/il")


if __name__ == "__main__":
    main()
