"""The command lines: `train.py` and `evaluate.py` of a checkout, and the console scripts
`umpjax-train`, `umpjax-evaluate`, `umpjax-report` and `umpjax-export` of an installed
package (pyproject.toml), each one function here (the report's and the export's are their
modules' `main`: `paper_report.main`, `export.main`).

A command defines its flags when called (two commands in one process would clash; importing
a command's module defines none), and its `--help` lists the config's variants and fields
(`umpjax.confighelp`) above the flags.
"""

from __future__ import annotations

import sys

from absl import app, flags, logging

from umpjax import cli, configs, extensions


def _one_process(argv) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    # orbax logs every file it reads and writes at INFO, jax.distributed its start
    logging.set_verbosity(logging.ERROR)
    cli.initialize_distributed()  # several processes: one run (docs/design.md §19)


def train() -> None:
    """`train.py` / `umpjax-train`: `--config=il_rl.py[:variant] --workdir=DIR`."""
    extensions.define_and_load()  # first: the default config has every registered stage
    from umpjax import confighelp
    from umpjax.training import train_and_evaluate

    cli.define_config_file(
        "config",
        configs.path("il_rl.py"),
        "Training configuration FILE[:VARIANT] (default: il_rl.py; a bare name is a "
        "shipped config of umpjax/configs/).",
    )
    flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and plots.")
    flags.DEFINE_bool(
        "allow_config_change",
        False,
        "Let a rerun of a workdir change the fields that only set how often it logs "
        "and checkpoints (umpjax.learning.hparams.LOGGING_FIELDS).",
    )
    cli.define_distributed_flags()
    flags.mark_flags_as_required(["workdir"])
    cli.describe(
        confighelp.training_help, ["config", "workdir", "allow_config_change", extensions.FLAG]
    )

    def main(argv):
        _one_process(argv)
        train_and_evaluate(
            flags.FLAGS.config,
            flags.FLAGS.workdir,
            allow_config_change=flags.FLAGS.allow_config_change,
        )

    cli.run(main)


def evaluate() -> None:
    """`evaluate.py` / `umpjax-evaluate`: `--config=evaluate.py[:grid] --workdir=DIR`."""
    extensions.define_and_load()  # first: its policies and layouts are the config's values
    from umpjax import confighelp
    from umpjax.evaluation import evaluation
    from umpjax.evaluation.params import EvalParams

    cli.define_config_file(
        "config",
        configs.path("evaluate.py"),
        "Evaluation configuration FILE[:VARIANT] (default: evaluate.py, Table I; a bare "
        "name is a shipped config of umpjax/configs/).",
        lock_config=True,
    )
    flags.DEFINE_string("workdir", None, "Directory for results, tables and figures.")
    cli.define_distributed_flags()
    flags.mark_flags_as_required(["workdir"])
    cli.describe(confighelp.evaluation_help, ["config", "workdir", extensions.FLAG])

    def main(argv):
        _one_process(argv)
        params = EvalParams.from_config(flags.FLAGS.config)
        evaluation.evaluate(params, flags.FLAGS.workdir)

    cli.run(main)


def report() -> None:
    """`umpjax-report`: `python -m umpjax.report`'s command (`make paper`), the paper's
    report (`umpjax.paper_report`)."""
    from umpjax import paper_report as command

    command.main()


def export() -> None:
    """`umpjax-export`: `python -m umpjax.export`'s command."""
    from umpjax import export as command

    command.main()


if __name__ == "__main__":
    sys.exit(
        "error: umpjax.commands is not a command; run python -m umpjax.train, umpjax.evaluate, "
        "umpjax.report or umpjax.export (or umpjax-train, umpjax-evaluate, ...)"
    )
