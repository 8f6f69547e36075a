"""`python -m umpjax.train`: the same command as `train.py` of a checkout and the console
script `umpjax-train` (umpjax/commands.py), for an installed package.
"""

from umpjax import commands

if __name__ == "__main__":
    commands.train()
