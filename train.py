"""Train the GNN policy: `python train.py --config=configs/il_rl.py --workdir=runs/il_rl`.

Override any number with `--config.key=value` (e.g. `--config.il.epochs=10`). A run
killed and started again with the same workdir resumes from its last checkpoint; a workdir
keeps the config it was trained with (a different one is refused, naming the fields).
`--help` lists the config's variants and every field. Installed, the same command is
`umpjax-train` (umpjax/commands.py).
"""

from umpjax import commands

if __name__ == "__main__":
    commands.train()
