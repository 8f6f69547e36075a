"""The scripts of examples/ run as written, at tiny sizes."""

import importlib.util
import math
import pathlib
import subprocess
import sys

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


def test_a_baseline_of_ones_own_is_evaluated_paired_with_capt(
    tmp_path, capsys, restored_registries
):
    results = _load("baseline").main(
        ["--sims=2", "--n_agents=10", "--horizon=20", f"--workdir={tmp_path}"]
    )
    row = {r["policy"]: r for r in results["rows"]}["sticky_goal"]
    assert row["paired_reference"] == "capt" and len(row["discounted_coverage_paired_ci95"]) == 2
    assert "sticky_goal N=10: discounted coverage" in capsys.readouterr().out


def test_the_baseline_module_is_known_to_the_commands_by_import(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES.parent / "evaluate.py"),
            f"--import={EXAMPLES / 'baseline.py'}",
        ]
        + ["--config.policies=capt,sticky_goal", "--config.num_sims=2", "--config.n_agents=10"]
        + ["--config.horizon=20", "--config.gif=False", f"--workdir={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert "| sticky_goal |" in run.stdout


def test_the_sweep_pairs_the_two_shipped_policies_at_each_value(tmp_path, capsys):
    out = _load("sweep").main(
        ["--values=1,2", "--sims=2", "--n_agents=10", "--horizon=20", f"--workdir={tmp_path}"]
    )
    assert [o["value"] for o in out] == ["1", "2"]
    assert all(o["paired_num_sims"] == 2 for o in out)
    assert "density=2: edge " in capsys.readouterr().out
    with pytest.raises(SystemExit):
        _load("sweep").main(["--field=nope"])


def test_with_memory_wraps_a_shipped_policy_unchanged(tmp_path):
    """The memory actor of the new workdir acts as the memoryless policy it was made of
    (the read-back starts at zero), whatever its robots' states."""
    import jax
    import numpy as np

    from umpjax.learning import trained
    from umpjax.policies.network_params import NetworkParams
    from umpjax.sim.world import WorldParams
    from umpjax.storage import checkpoints, pretrained

    script = _load("with_memory")
    out = script.with_memory(pretrained.path("cpu"), str(tmp_path / "mem"), 4)
    actor, params, _ = trained.load_actor_params(pretrained.path("cpu"))
    config = checkpoints.read_config(pretrained.path("cpu"))
    network = NetworkParams.from_config({**config.network, "memory": 4})
    remembering = network.actor()
    world = WorldParams(n_agents=8)
    like = jax.eval_shape(lambda: params)
    wrapped, _ = checkpoints.restore_policy(
        out, "il", jax.eval_shape(lambda: remembering.init(jax.random.PRNGKey(0), _graph(world)))
    )
    assert jax.tree.structure(like) != jax.tree.structure(wrapped)
    graph = _graph(world)
    hidden = np.ones((8, 4), np.float32)
    # jitted, one compile each instead of one per operation: two programs, so equal to
    # float tolerance
    np.testing.assert_allclose(
        jax.jit(lambda p, g, h: remembering.apply(p, g, hidden=h)[0])(wrapped, graph, hidden),
        jax.jit(actor.apply)(params, graph),
        rtol=1e-6,
        atol=1e-7,
    )
    with pytest.raises(FileExistsError, match="has policies already"):
        script.with_memory(pretrained.path("cpu"), out, 4)
    with pytest.raises(ValueError, match="memory=0: must be an integer >= 1"):
        script.with_memory(pretrained.path("cpu"), str(tmp_path / "other"), 0)


def _graph(world):
    import jax

    from umpjax.sim.world import observe, reset

    def graph(key):
        start = reset(key, world)
        return observe(start.positions, start.goals, start.velocity, world)

    return jax.jit(graph)(jax.random.PRNGKey(1))
