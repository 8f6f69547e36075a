"""The scripts of examples/ run as written, at tiny sizes."""

import importlib.util
import math
import pathlib

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_endgame_reports_the_idle_robots_of_the_shipped_policy(tmp_path, capsys):
    out = tmp_path / "endgame.png"
    summary = _load("endgame").main(["--sims=2", "--n_agents=12", f"--out={out}"])
    assert out.stat().st_size > 10_000  # a drawn figure
    assert 0.0 <= summary["c(T)"] <= 1.0
    assert 0.0 <= summary["idle robots per simulation"] <= 12
    share = summary["share with a free goal among the k observed"]
    assert math.isnan(share) or 0.0 <= share <= 1.0  # nan: no robot idle
    assert "idle robots per simulation" in capsys.readouterr().out


def test_endgame_refuses_an_empty_batch():
    with pytest.raises(SystemExit):
        _load("endgame").main(["--sims=0"])
