"""`make bench`'s time to a policy (benchmarks/bench_time_to_policy.py): its arguments are
checked before any work, its table reads a row, and the whole bench runs end to end on the
tiny config."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import bench_time_to_policy as bench  # noqa: E402


def test_a_kept_export_that_exists_stops_before_any_work(tmp_path):
    (tmp_path / "tiny_configs-cores1").mkdir()
    with pytest.raises(SystemExit, match="tiny_configs-cores1 exists"):
        bench.parse_args(["--configs=tests/tiny_configs.py", "--cores=1", f"--keep={tmp_path}"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--configs", "nowhere"], "'nowhere' is neither a variant of configs/il_rl.py"),
        (["--configs", "edge,"], None),  # a trailing comma is no config: accepted
        (["--configs", "tests/tiny_configs.py:x:y"], "--configs: "),
        (["--configs", ","], "--configs=',': name at least one config"),
        (["--cores", "0"], "--cores='0': expected core counts from 1 to"),
        (["--cores", "1,two"], "--cores='1,two': expected core counts from 1 to"),
        (["--num_sims", "1"], "--num_sims=1: must be >= 2"),
        (["--reference", "nowhere"], "--reference: "),
        (["--train_flags", "stages=il"], "--train_flags='stages=il': expected --flag=value"),
    ],
)
def test_bad_arguments_stop_in_one_line_before_any_work(argv, message):
    argv = ["--cores=1", *argv]  # this process may run on one CPU
    if message is None:
        assert bench.parse_args(argv).configs == ["edge"]
        return
    with pytest.raises(SystemExit) as stopped:
        bench.parse_args(argv)
    assert message in str(stopped.value) and "\n" not in str(stopped.value)


def test_the_table_gives_each_stage_its_wall_and_a_resumed_one_its_runs():
    stage = {"wall_seconds": 600.0, "epochs": 10, "runs": 1, "robot_samples_per_s": 1234.5}
    coverage = {
        "discounted_coverage_paired_diff": 0.01,
        "discounted_coverage_paired_ci95": [0.004, 0.016],
    }
    row = {
        "config": "edge",
        "cores": 2,
        "stages": {"il": stage, "apg": dict(stage, wall_seconds=1200.0, runs=2)},
        "train_seconds": 1830.0,
        "export_seconds": 10.0,
        "total_seconds": 1840.0,
        "table1": {"discounted_coverage": 0.76, "final_coverage": 0.99, "collisions": 0.02}
        | coverage,
        "vs_reference": None,
    }
    *_, line = bench.table([row]).splitlines()
    assert line == (
        "| edge | 2 | 10m00s | apg 20m00s (2 runs) | 0m30s | 0m10s | **30m40s** | 0.760 "
        "| 0.990 | 0.02 | +0.010 [+0.004, +0.016] | — | il 1,234; apg 1,234 |"
    )


def tiny_bench(tmp_path_factory) -> tuple[dict, str]:
    """(the JSON, stdout) of the whole bench on the tiny config, IL alone, one core, two
    worlds: a subprocess, started with the session in the background (tests/conftest.py)."""
    out = tmp_path_factory.mktemp("time_to_policy") / "bench.json"
    command = [
        sys.executable,
        "benchmarks/bench_time_to_policy.py",
        "--configs=tests/tiny_configs.py",
        "--cores=1",
        "--num_sims=2",
        "--train_flags=--config.stages=il",
        f"--out={out}",
        f"--keep={out.parent / 'kept'}",
    ]
    env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    done = subprocess.run(
        command, cwd=ROOT, env=env, check=True, capture_output=True, text=True, timeout=900
    )
    return json.loads(out.read_text()), done.stdout, out.parent / "kept"


@pytest.mark.slow
@pytest.mark.background.with_args(tiny_bench)  # (a function, as the argument)
def test_the_bench_trains_exports_and_evaluates_the_tiny_config(background):
    report, stdout, kept = background[tiny_bench].result()
    (row,) = report["rows"]
    assert (row["config"], row["cores"], row["policy"]) == ("tests/tiny_configs.py", 1, "gnn_il")
    il = row["stages"]["il"]
    assert (il["epochs"], il["runs"]) == (2, 1)
    assert 0 < il["wall_seconds"] < row["train_seconds"] < row["total_seconds"]
    # epochs × trajectories × N × T of the tiny config per wall second
    assert il["robot_samples_per_s"] == pytest.approx(2 * 2 * 6 * 8 / il["wall_seconds"])
    assert row["table1"]["num_sims"] == 2 and 0 <= row["table1"]["discounted_coverage"] <= 1
    assert row["vs_reference"] is None
    assert "tests/tiny_configs.py, 1 core | [il] finished 2 epochs" in stdout  # relayed
    assert report["table"] in stdout and report["meta"]["train_flags"] == ["--config.stages=il"]
    # --keep: the exported policy, with the Table I it scored
    assert sorted(os.listdir(kept)) == ["tiny_configs-cores1"]
    kept_table1 = json.loads((kept / "tiny_configs-cores1/evaluation/table1.json").read_text())
    (kept_row,) = [r for r in kept_table1["rows"] if r["policy"] == "gnn_il"]
    assert kept_row["discounted_coverage"] == row["table1"]["discounted_coverage"]
    assert os.path.isfile(kept / "tiny_configs-cores1/policies/il/record.json")
