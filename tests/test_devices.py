"""The same runs on one device and on four (forced host devices, each run a subprocess):
evaluation gives the same results.json numbers, bit for bit; a tiny IL and TD3 training
matches epoch by epoch within float tolerance (the update's gradient is reduced over four
shards of the batch: another order of float sums); checkpoints cross device counts."""

import contextlib
import csv
import json
import os
import pathlib
import secrets
import socket
import subprocess
import sys
import threading
import time
from typing import NamedTuple

import jax
import numpy as np
import pytest

from umpjax.learning import stages
from umpjax.learning.hparams import TrainingParams
from umpjax.runtime import devices
from umpjax.storage import checkpoints
from umpjax.training import train_and_evaluate, world_from_config

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from scale_run import training_config  # noqa: E402


class Subprocesses:
    """Runs of tests/scale_run.py, each in the background with its stdout and stderr in
    files of `logs`, in the environment of the moment this is made (tests running
    meanwhile may change this process's); on leaving, none is left running (nor the port
    of a multi-process run), whether they ended, failed or hung."""

    def __init__(self, logs):
        self.logs, self.environ = logs, dict(os.environ)
        self.started = {}  # each process: the start of its files' names

    def start(self, device_count: int, *args, **env) -> subprocess.Popen:
        """scale_run.py with `args` on `device_count` forced host devices."""
        env = dict(
            self.environ,
            JAX_PLATFORMS="cpu",
            # The suite's flags (tests/conftest.py) and the device count.
            XLA_FLAGS=" ".join(
                [
                    self.environ.get("XLA_FLAGS", ""),
                    f"--xla_force_host_platform_device_count={device_count}",
                ]
            ).strip(),
            PYTHONPATH=os.path.dirname(HERE),
            **env,
        )
        logs = self.logs / str(len(self.started))
        with open(f"{logs}.out", "w") as stdout, open(f"{logs}.err", "w") as stderr:
            process = subprocess.Popen(
                [sys.executable, os.path.join(HERE, "scale_run.py"), *map(str, args)],
                cwd=HERE,
                env=env,
                stdout=stdout,
                stderr=stderr,
            )
        self.started[process] = logs
        return process

    def finish(self, *processes, timeout=1800) -> list[tuple[str, str]]:
        """(stdout, stderr) of each of `processes` once all have ended, within `timeout`
        seconds in all; a failed one fails with its command and the end of its stderr."""
        deadline = time.monotonic() + timeout
        for process in processes:
            process.wait(timeout=max(0, deadline - time.monotonic()))
        outputs = []
        for process in processes:
            stdout, stderr = (open(f"{self.started[process]}.{s}").read() for s in ("out", "err"))
            assert process.returncode == 0, (process.args, stderr[-2000:])
            outputs.append((stdout, stderr))
        return outputs

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        for process in self.started:
            process.kill()
            process.wait()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


# What a stranger to a two-process run sends process 0, each on a connection of its own:
# garbage, main's old hello as process 1 (main answered it ok, and process 1 was turned
# away), and well-formed hellos without the run's key as process 1, of 2 and of 3.
STRANGERS = (
    b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",
    b"umpjax-distributed 2 1\n",
    f"hello 2 1 {'0' * 32} {'1' * 64}\n".encode(),
    f"hello 3 1 {'0' * 32} {'2' * 64}\n".encode(),
)


def play_the_stranger(port: int, timeout: float = 600) -> tuple[list[bytes], threading.Thread]:
    """Connects to process 0 at `port` once it listens, and sends each of `STRANGERS`
    (what each was answered), then holds one more connection open saying nothing (on a
    thread, until process 0 closes it): a third process that is not the run's."""
    deadline, answers = time.monotonic() + timeout, []
    for line in STRANGERS:
        while True:
            try:
                connection = socket.create_connection(("localhost", port), timeout=10)
                break
            except OSError:
                assert time.monotonic() < deadline, "process 0 never listened"
                time.sleep(0.2)
        with connection:
            connection.sendall(line)
            answer = b""
            with contextlib.suppress(OSError):  # closed (reset), or silent: 10 s
                while chunk := connection.recv(4096):
                    answer += chunk
            answers.append(answer)
    silent = socket.create_connection(("localhost", port), timeout=60)

    def wait():
        with silent, contextlib.suppress(OSError):
            while silent.recv(4096):
                pass

    thread = threading.Thread(target=wait, daemon=True)
    thread.start()
    return answers, thread


class Runs(NamedTuple):
    one: pathlib.Path  # OUT of a run on one device
    four: pathlib.Path  # on four devices, and OUT/cross: one's checkpoint evaluated there
    two_processes: pathlib.Path  # two processes of two devices ("distributed")
    seeds: pathlib.Path  # OUT of `scale_run.py seeds`
    seeds_stderr: str
    seeds_stdout: str
    process_0_stderr: str  # of the two processes' process 0
    stranger: list[bytes]  # what each of `STRANGERS` was answered


def scale_runs(tmp_path_factory) -> Runs:
    """Every run of this module's slow tests, as many at a time as they allow (each keeps
    about one core busy, compiling or loading what it compiled): the seeds' run beside
    the one-device run, then beside the runs that evaluate the one-device checkpoint;
    started with the session, in the background (tests/conftest.py)."""
    out = {name: tmp_path_factory.mktemp(name) for name in Runs._fields[:4]}
    with Subprocesses(tmp_path_factory.mktemp("logs")) as runs:
        seeds = runs.start(1, "seeds", out["seeds"])
        runs.finish(runs.start(1, out["one"]))
        # the four-device run evaluates, besides its own, the checkpoint of one device
        others = [runs.start(4, out["four"], out["one"])]
        # Two processes of one run, and a stranger who tries to join while process 0
        # waits for process 1.
        port, token = free_port(), secrets.token_hex()
        for i in range(2):
            if i == 1:
                stranger, silent = play_the_stranger(port)
            others.append(
                runs.start(
                    2,
                    "distributed",
                    out["two_processes"],
                    out["one"],
                    JAX_COORDINATOR_ADDRESS=f"localhost:{port}",
                    JAX_NUM_PROCESSES="2",
                    JAX_PROCESS_ID=str(i),
                    UMPJAX_RUN_TOKEN=token,
                )
            )
        (seeds_stdout, seeds_stderr), _, (_, process_0_stderr), _ = runs.finish(seeds, *others)
        silent.join(timeout=60)
    return Runs(*out.values(), seeds_stderr, seeds_stdout, process_0_stderr, stranger)


@pytest.fixture(scope="module")
def runs(background):
    return background[scale_runs].result()


uses_runs = pytest.mark.background.with_args(scale_runs)  # (a function, as the argument)


def rows(path):
    with open(os.path.join(path, "results.json")) as f:
        return {row["policy"]: row for row in json.load(f)["rows"]}


def history(out, stage, train="train"):
    with open(os.path.join(out, train, "logs", f"{stage}.csv")) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


NUMBERS = ("discounted_coverage", "collisions", "near_collisions", "final_coverage")


@pytest.mark.slow
@uses_runs
def test_evaluation_on_four_devices_equals_one_device(runs):
    one, four = runs.one, runs.four
    a, b = rows(one / "eval"), rows(four / "eval")
    # lsap, and one device's checkpoint of gnn_td3 evaluated on four devices: bit for bit.
    b["gnn_td3"] = rows(four / "cross")["gnn_td3"]
    for policy in ("lsap", "gnn_td3"):
        for metric in NUMBERS + tuple(f"{m}_std" for m in NUMBERS[:3]):
            assert a[policy][metric] == b[policy][metric], (policy, metric)


@pytest.mark.slow
@uses_runs
def test_training_on_four_devices_matches_one_device_epoch_by_epoch(runs):
    one, four = runs.one, runs.four
    for stage in ("il", "td3"):
        a, b = history(one, stage), history(four, stage)
        assert len(a) == len(b) == 2
        for row_a, row_b in zip(a, b):
            for name in row_a:
                np.testing.assert_allclose(
                    row_a[name], row_b[name], rtol=1e-4, atol=1e-5, err_msg=f"{stage} {name}"
                )


def assert_same_il_checkpoint(a, b):
    """The IL learner checkpoints of the runs `a` and `b`, restored here on one device,
    hold the same policy within float tolerance."""
    assert devices.count() == 1
    config = training_config()
    world = world_from_config(config)
    like = stages.abstract_state(stages.make_stage(TrainingParams.from_config(config), "il"), world)
    (state_a, record_a), (state_b, record_b) = [
        checkpoints.restore(checkpoints.manager(str(out / "train"), "il"), like) for out in (a, b)
    ]
    assert record_a["epoch"] == record_b["epoch"] == 2
    jax.tree.map(
        lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5),
        state_a.policy_params,
        state_b.policy_params,
    )


@pytest.mark.slow
@uses_runs
def test_a_checkpoint_of_four_devices_restores_on_one(runs):
    assert_same_il_checkpoint(runs.one, runs.four)


def test_a_batch_that_does_not_split_is_one_line_naming_both_numbers(monkeypatch, tmp_path):
    monkeypatch.setattr(devices, "count", lambda: 4)
    config = training_config()
    config.il.batch_size = 6
    with pytest.raises(ValueError, match=r"^il.batch_size=6: does not split over 4 devices"):
        train_and_evaluate(config, str(tmp_path / "run"))
    assert not os.path.exists(tmp_path / "run"), "refused before anything is written"
    assert devices.round_up(7) == 8


def test_num_seeds_0_is_one_line(tmp_path):
    config = training_config()
    config.num_seeds = 0
    with pytest.raises(ValueError, match=r"^num_seeds=0: must be an integer >= 1$"):
        train_and_evaluate(config, str(tmp_path))


@pytest.mark.slow
@uses_runs
def test_num_seeds_trains_each_seed_as_its_own_run_in_one_compile(runs):
    out, log = runs.seeds, runs.seeds_stderr
    # One program for both chunks and the 3 seeds; once more for the resumed run.
    assert log.count("Compiling jit(seeds_chunk)") == 2
    losses = []
    for seed in range(3):
        together = history(out / "seeds" / f"seed_{seed}", "il", train="")
        alone = history(out / f"single_{seed}", "il", train="")
        # A vmapped program may round differently from an unbatched one.
        for row_together, row_alone in zip(together, alone, strict=True):
            for name in row_alone:
                np.testing.assert_allclose(
                    row_together[name], row_alone[name], rtol=1e-4, atol=1e-5, err_msg=name
                )
        losses.append(together[-1]["loss"])
    assert len(set(losses)) == 3, "the seeds trained alike"


@pytest.mark.slow
@uses_runs
def test_each_seed_logs_its_own_tensorboard_stream(runs):
    """Every seed's workdir holds its own events: its scalars (its CSV's numbers), its
    one-seed config as text, and the stage-end curves, GIF and hparams."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = runs.seeds
    assert not os.path.exists(out / "seeds" / "logs"), "the seeds' parent logs nothing itself"
    losses = []
    for seed in range(3):
        logs = out / "seeds" / f"seed_{seed}" / "logs"
        rows = history(out / "seeds" / f"seed_{seed}", "il", train="")
        run = EventAccumulator(str(logs / "il"), size_guidance={"images": 0, "tensors": 0})
        run.Reload()
        loss = run.Scalars("il/loss")
        assert [e.step for e in loss] == [int(r["epoch"]) for r in rows]
        np.testing.assert_allclose([e.value for e in loss], [r["loss"] for r in rows], rtol=1e-6)
        losses.append(loss[-1].value)
        text = run.Tensors("config/text_summary")[0].tensor_proto.string_val[0].decode()
        logged = json.loads(text.strip("`\n"))
        assert (logged["seed"], logged["num_seeds"]) == (seed, 1)
        assert set(run.Tags()["images"]) == {"training_curves", "rollout"}
        assert os.listdir(logs / "il" / "hparams"), "no hparams entry"
    assert len(set(losses)) == 3, "the seeds' streams hold the same numbers"


@pytest.mark.slow
@uses_runs
def test_evaluating_several_seeds_reports_their_mean_and_interval(runs):
    out = runs.seeds
    row = rows(out / "eval")["gnn_il"]
    assert row["num_seeds"] == 3 and row["num_sims"] == 7
    means = row["discounted_coverage_seeds"]
    assert len(means) == 3
    assert row["discounted_coverage"] == pytest.approx(np.mean(means))
    low, high = row["discounted_coverage_seed_ci95"]
    assert low <= np.mean(means) <= high
    assert row["discounted_coverage_std"] >= 0  # the per-simulation spread, beside it


@pytest.mark.slow
@uses_runs
def test_a_run_killed_between_two_seeds_saves_resumes_where_they_all_were(runs):
    """Seed 1 lacks IL's last step (seeds 0 and 2 have it): the run resumes every seed from
    the step all reached, writes the last one again, and ends as the uninterrupted run,
    to the bit (the same program on the same machine)."""
    out, log, stdout = runs.seeds, runs.seeds_stderr, runs.seeds_stdout
    assert f"[il] resumed from epoch 1 in {out / 'resumed'}" in stdout
    deleted = [line for line in log.splitlines() if line.startswith("warning: deleting")]
    assert len(deleted) == 2 and all("resumes from step 1" in line for line in deleted)
    for seed in range(3):
        resumed = out / "resumed" / f"seed_{seed}"
        assert history(resumed, "il", train="") == history(
            out / "seeds" / f"seed_{seed}", "il", train=""
        )
        assert sorted(os.listdir(resumed / "checkpoints" / "il")) == ["1", "2"]


@pytest.mark.slow
@uses_runs
def test_two_processes_of_two_devices_give_the_single_process_numbers(runs):
    one, two = runs.one, runs.two_processes
    for metric in NUMBERS:  # the evaluations, a baseline's and a learned policy's: bit for bit
        assert rows(two / "eval")["lsap"][metric] == rows(one / "eval")["lsap"][metric]
        assert rows(two / "cross")["gnn_td3"][metric] == rows(one / "eval")["gnn_td3"][metric]
    for row_a, row_b in zip(history(one, "il"), history(two, "il"), strict=True):
        for name in row_a:
            np.testing.assert_allclose(row_a[name], row_b[name], rtol=1e-4, atol=1e-5)
    # The checkpoint of 2 processes x 2 devices restores on one device.
    assert_same_il_checkpoint(one, two)


@pytest.mark.slow
@uses_runs
def test_a_stranger_neither_joins_nor_stops_the_run(runs):
    """The two processes' numbers are one process's (the test above) although a stranger
    tried to join them: each of its connections was dropped with one warning line."""
    assert all(b"ok" not in answer for answer in runs.stranger), runs.stranger
    dropped = [line for line in runs.process_0_stderr.splitlines() if "dropped a" in line]
    assert len(dropped) == len(STRANGERS) + 1, dropped  # and the silent one
    for line in dropped:
        assert line.startswith("warning: coordinator_address=localhost:"), line
        assert line.endswith("; the meeting goes on"), line


def test_a_coordinator_that_never_answers_is_one_line(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            os.path.join(os.path.dirname(HERE), "train.py"),
            "--config=" + os.path.join(HERE, "tiny_configs.py"),
            f"--workdir={tmp_path}",
            f"--coordinator_address=localhost:{free_port()}",
            "--num_processes=2",
            "--process_id=1",
            "--distributed_timeout=2",
        ],
        env=dict(
            os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=os.path.dirname(HERE), UMPJAX_RUN_TOKEN="t"
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1
    assert (
        result.stderr.strip().splitlines()[-1].startswith("error: coordinator_address=localhost:")
    ), result.stderr[-2000:]
    assert "no coordinator answered process 1 of 2 within 2 s" in result.stderr
