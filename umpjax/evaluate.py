"""`python -m umpjax.evaluate`: the same command as `evaluate.py` of a checkout and the console
script `umpjax-evaluate` (umpjax/commands.py), for an installed package.
"""

from umpjax import commands

if __name__ == "__main__":
    commands.evaluate()
