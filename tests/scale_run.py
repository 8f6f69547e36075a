"""A tiny training (IL then TD3) and evaluation, run as a subprocess by tests/test_devices.py
with as many forced host devices as it is given (`XLA_FLAGS`), so that the runs on one
device and on several can be compared.

    python tests/scale_run.py OUT [CROSS]
    python tests/scale_run.py seeds OUT
    python tests/scale_run.py distributed OUT CROSS   (with JAX_COORDINATOR_ADDRESS, ...)

writes OUT/train (the training workdir), OUT/eval (lsap and gnn_td3 of OUT/train on 7
simulations: not a multiple of 4, so the simulations are padded to 8) and, with CROSS (the
OUT of another run), OUT/cross: gnn_td3 of CROSS/train, a checkpoint written on another
number of devices, evaluated here (and OUT/eval then holds lsap alone).

`seeds` trains IL with num_seeds=3 into OUT/seeds and each of its seeds alone into
OUT/single_<seed> (one compile serves the three, and the IL of OUT/train's runs: the
tests' persistent compile cache), resumes in OUT/resumed a copy of OUT/seeds without seed
1's last checkpoint (a run killed between two seeds' saves), and evaluates gnn_il of
OUT/seeds into OUT/eval; it logs every program it lowers (`jax_log_compiles`), from the
cache or not.

`distributed` is one process of a multi-process run (`jax.distributed`, the process given
by JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID): every process trains IL
into OUT/train, evaluates lsap into OUT/eval and gnn_td3 of CROSS/train (a one-process
checkpoint) into OUT/cross; process 0 writes the files.
"""

import os
import shutil
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402

from tiny_configs import tiny_config  # noqa: E402
from umpjax import cli
from umpjax.evaluation import evaluation  # noqa: E402
from umpjax.evaluation.params import EvalParams
from umpjax.runtime import meeting
from umpjax.storage import checkpoints
from umpjax.training import train_and_evaluate  # noqa: E402


def training_config():
    config = tiny_config()
    config.il.update(trajectories=4, rollout_group=4, batch_size=8)
    config.td3.update(trajectories=4, batch_size=8)
    return config


def evaluate(checkpoint: str, policies: str, workdir: str):
    params = EvalParams.from_config(
        dict(
            policies=policies,
            checkpoint=checkpoint,
            n_agents="6",
            density="1.0",
            num_sims=7,
            horizon=8,
            gif=False,
        )
    )
    evaluation.evaluate(params, workdir, log=lambda *a: None)


def main(out: str, cross: str | None = None):
    # The tests' persistent compile cache (tests/conftest.py): a second `make test` loads
    # these runs' programs instead of compiling them; the numbers are the same to the bit.
    cli.enable_compile_cache(cli.default_compile_cache())
    train = os.path.join(out, "train")
    train_and_evaluate(training_config(), train)
    # With CROSS, gnn_td3 of this run is left out: the test compares CROSS's own.
    evaluate(train, "lsap" if cross else "lsap,gnn_td3", os.path.join(out, "eval"))
    if cross:
        evaluate(os.path.join(cross, "train"), "gnn_td3", os.path.join(out, "cross"))


def seeds(out: str):
    cli.enable_compile_cache(cli.default_compile_cache())
    jax.config.update("jax_log_compiles", True)
    config = training_config()
    config.update(stages="il", num_seeds=3)
    train_and_evaluate(config, os.path.join(out, "seeds"))
    # A run killed between the seeds' saves of its last chunk: seed 1 lacks IL's step 2.
    shutil.copytree(os.path.join(out, "seeds"), os.path.join(out, "resumed"))
    shutil.rmtree(
        os.path.join(checkpoints.stage_dir(os.path.join(out, "resumed", "seed_1"), "il"), "2")
    )
    train_and_evaluate(config, os.path.join(out, "resumed"))
    for seed in range(3):
        config.update(seed=seed, num_seeds=1)
        train_and_evaluate(config, os.path.join(out, f"single_{seed}"))
    evaluate(os.path.join(out, "seeds"), "gnn_il", os.path.join(out, "eval"))


def distributed(out: str, cross: str):
    env = os.environ
    meeting.initialize(
        env["JAX_COORDINATOR_ADDRESS"],
        int(env["JAX_NUM_PROCESSES"]),
        int(env["JAX_PROCESS_ID"]),
        60,
    )
    config = training_config()
    config.stages = "il"
    train_and_evaluate(config, os.path.join(out, "train"))
    evaluate("", "lsap", os.path.join(out, "eval"))
    evaluate(os.path.join(cross, "train"), "gnn_td3", os.path.join(out, "cross"))


if __name__ == "__main__":
    if sys.argv[1] == "seeds":
        seeds(sys.argv[2])
    elif sys.argv[1] == "distributed":
        distributed(*sys.argv[2:])
    else:
        main(*sys.argv[1:])
