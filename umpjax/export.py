"""Export a training workdir's policies into a small, shippable workdir.

    python -m umpjax.export --workdir=runs/cpu --out=pretrained/cpu

The result holds config.json, each stage's exported policy parameters and record, and the
training logs (no replay buffers or optimizer states; see `umpjax.learning.trained`).
`evaluate.py --config.checkpoint=<out>`, `trained.load_policy(<out>)` and
`make paper WORKDIR=<out>` work on it as on the training workdir.
"""

from __future__ import annotations

from absl import flags, logging

from umpjax import cli
from umpjax.learning import trained


def main() -> None:
    """The command (`python -m umpjax.export`, `umpjax-export`): defines its flags, so that
    importing this module defines none, then parses them and runs."""
    flags.DEFINE_string("workdir", None, "The --workdir of a finished train.py run.")
    flags.DEFINE_string("out", None, "The directory to create.")
    flags.mark_flags_as_required(["workdir", "out"])
    cli.describe(__doc__, ["workdir", "out"])

    def run(argv):
        del argv
        logging.set_verbosity(logging.ERROR)
        stages = trained.export_policies(flags.FLAGS.workdir, flags.FLAGS.out)
        print(f"exported {', '.join(stages)} of {flags.FLAGS.workdir} to {flags.FLAGS.out}")

    cli.run(run)


if __name__ == "__main__":
    main()
