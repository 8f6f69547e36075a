"""Evaluates policies on cells (N, ρ) of the world: the paper's Tables I–II, Figs. 3–6.

  python evaluate.py --config=configs/evaluate.py --workdir=runs/table1
  python evaluate.py --config=configs/evaluate.py:grid --config.policies=gnn,lsap \
      --config.checkpoint=runs/train --workdir=runs/grid
  python evaluate.py --config=configs/evaluate.py --config.n_agents=20,50,100 \
      --config.density=0.5,1 --config.num_sims=10 --workdir=runs/small_grid

Writes DIR/results.json (docs/design.md §14), coverage.npz, table.md and figures (see
umpjax/evaluation.py).
"""

from absl import app, flags, logging

from umpjax import cli, evaluation

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for results, tables and figures.")
cli.define_config_file("config", None, "Evaluation configuration file.", lock_config=True)
cli.define_distributed_flags()
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    cli.initialize_distributed()  # several processes: one run (README, "Scaling out")
    logging.set_verbosity(logging.ERROR)  # orbax logs every file it reads at INFO
    evaluation.evaluate(flags.FLAGS.config, _WORKDIR.value)


if __name__ == "__main__":
    cli.run(main)
