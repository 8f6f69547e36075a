"""`make gpu-check` (benchmarks/gpu_check.py) runs end to end at toy sizes on the CPU."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def quick_check(tmp_path_factory) -> dict:
    """The report of `gpu_check.py --quick`, run as a subprocess, started with the session
    in the background (tests/conftest.py)."""
    out = tmp_path_factory.mktemp("gpu_check") / "check.json"
    env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    subprocess.run(
        [sys.executable, "benchmarks/gpu_check.py", "--quick", "--out", str(out)],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        timeout=900,
    )
    return json.loads(out.read_text())


@pytest.mark.slow
@pytest.mark.background.with_args(quick_check)  # (a function, as the argument)
def test_gpu_check_quick_writes_every_part(background):
    report = background[quick_check].result()
    assert report["devices"][0]["platform"] == "cpu"
    assert [(r["batch"], r["n"]) for r in report["auction_vs_hungarian"]] == [(4, 8)]
    for row in report["auction_vs_hungarian"]:
        assert row["auction"]["ms_per_problem"] > 0
        assert row["optax_hungarian"]["ms_per_problem"] > 0
    assert [r["n_agents"] for r in report["lsap_rollout"]] == [8]
    assert all(r["robot_steps_per_s"] > 0 for r in report["lsap_rollout"])
    assert report["training"]["il_epoch"]["seconds"] > 0
    assert report["training"]["td3_chunk"]["epochs"] == 1
