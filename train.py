"""Train the GNN policy: `python train.py --config=configs/il_rl.py --workdir=runs/il_rl`.

Override any number with `--config.key=value` (e.g. `--config.il.epochs=10`). A run
killed and started again with the same workdir resumes from its last checkpoint; a workdir
keeps the config it was trained with (a different one is refused, naming the fields).
"""

import os

from absl import app, flags, logging

from umpjax import cli
from umpjax.training import train_and_evaluate

cli.define_config_file(
    "config",
    os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs", "il_rl.py"),
    "Training configuration.",
)
flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and plots.")
flags.DEFINE_bool(
    "allow_config_change",
    False,
    "Let a rerun of a workdir change the fields that only set how often it logs "
    "and checkpoints (umpjax.hparams.LOGGING_FIELDS).",
)
cli.define_distributed_flags()
flags.mark_flags_as_required(["workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    cli.initialize_distributed()  # several processes: one run (README, "Scaling out")
    logging.set_verbosity(logging.ERROR)  # orbax logs every file it writes at INFO
    train_and_evaluate(
        flags.FLAGS.config, flags.FLAGS.workdir, allow_config_change=flags.FLAGS.allow_config_change
    )


if __name__ == "__main__":
    cli.run(main)
