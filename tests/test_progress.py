"""Progress (umpjax/runtime/progress.py): a bar on a terminal, the plain line elsewhere."""

import io
import re
import sys

from umpjax.runtime import progress


def test_off_a_terminal_each_update_is_its_plain_line(capsys):
    with progress.Bar("[il]", 4) as bar:
        bar.update(2, "[il] epoch 2/4  loss 0.5", status="loss 0.5")
        bar.update(4)  # no line: nothing printed
    assert capsys.readouterr().out == "[il] epoch 2/4  loss 0.5\n"


def test_on_a_terminal_a_bar_shows_done_total_and_status(monkeypatch):
    terminal = io.StringIO()
    terminal.isatty = lambda: True
    monkeypatch.setattr(sys, "stdout", terminal)
    with progress.Bar("[il]", 4, unit="epochs") as bar:
        assert bar.live
        bar.update(2, "[il] epoch 2/4  loss 0.5", status="loss 0.5")
    shown = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", terminal.getvalue())  # no colours
    assert "[il]" in shown and "2/4 epochs" in shown and "loss 0.5" in shown
    assert "epoch 2/4" not in shown  # the plain line is for logs only


def test_on_a_terminal_the_bar_says_compiling_until_the_first_update(monkeypatch):
    terminal = io.StringIO()
    terminal.isatty = lambda: True
    monkeypatch.setattr(sys, "stdout", terminal)
    with progress.Bar("evaluation", 8, unit="cells") as bar:
        bar._progress.refresh()
        before = terminal.getvalue()
        bar.update(1, status="lsap N=100")
        bar._progress.refresh()
        after = terminal.getvalue()[len(before) :]
    before, after = (re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", t) for t in (before, after))
    assert "compiling …" in before and "0/8 cells" in before
    assert "compiling" not in after and "lsap N=100" in after
