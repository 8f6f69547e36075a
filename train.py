"""Train the GNN policy: `python train.py --config=configs/il_rl.py --workdir=runs/il_rl`.

Override any number with `--config.key=value` (e.g. `--config.il.epochs=10`). A run
killed and started again with the same workdir resumes from its last checkpoint.
"""

import sys

from absl import app, flags, logging
from ml_collections import config_flags

from umpjax.training import train_and_evaluate

config_flags.DEFINE_config_file("config", "configs/il_rl.py", "Training configuration.")
flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and plots.")
flags.mark_flags_as_required(["workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    logging.set_verbosity(logging.ERROR)  # orbax logs every file it writes at INFO
    try:
        train_and_evaluate(flags.FLAGS.config, flags.FLAGS.workdir)
    except (ValueError, FileNotFoundError) as error:
        sys.exit(f"error: {error}")


if __name__ == "__main__":
    app.run(main)
