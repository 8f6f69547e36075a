"""`python -m umpjax.report`: the paper's report (`umpjax.paper_report`), the same command as
the console script `umpjax-report` and `make paper` (umpjax/commands.py).
"""

from umpjax import commands

if __name__ == "__main__":
    commands.report()
