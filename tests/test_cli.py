"""Fuzzing the command lines: every bad value of a training or evaluation field is refused
with exit status ≠ 0, one line on stderr and no traceback, and leaves an existing workdir
as it was.

The tables of bad values (tests/test_hparams.py, tests/test_evaluation.py) run in process
through the functions that train.py and evaluate.py call (a JAX start costs seconds per
subprocess); a handful of real command lines check the frame around them (umpjax.cli).
"""

import os
import subprocess
import sys

import jax
import pytest
from test_evaluation import BAD_EVALUATION_FIELDS, tiny_params
from test_hparams import BAD_TRAINING_FIELDS, with_field

from tiny_configs import tiny_config
from umpjax import cli
from umpjax.evaluation import evaluation
from umpjax.storage import checkpoints
from umpjax.training import train_and_evaluate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _listing(workdir):
    out = {}
    for root, _, files in os.walk(workdir):
        for name in files:
            with open(os.path.join(root, name), "rb") as f:
                out[os.path.relpath(os.path.join(root, name), workdir)] = f.read()
    return out


def _existing_workdir(tmp_path_factory) -> str:
    """A workdir that a run already wrote into (its config and a result)."""
    workdir = str(tmp_path_factory.mktemp("existing"))
    checkpoints.write_config(workdir, tiny_config())
    with open(os.path.join(workdir, "results.json"), "w") as f:
        f.write('{"rows": []}')
    return workdir


@pytest.fixture(scope="module")
def existing_workdir(tmp_path_factory):
    return _existing_workdir(tmp_path_factory)


@pytest.mark.parametrize(
    "field, value, message",
    BAD_TRAINING_FIELDS,
    ids=[f"{f}={v!r}" for f, v, _ in BAD_TRAINING_FIELDS],
)
def test_train_refuses_a_bad_field_and_writes_nothing(existing_workdir, field, value, message):
    before = _listing(existing_workdir)
    with pytest.raises(ValueError) as error:
        train_and_evaluate(with_field(tiny_config(), field, value), existing_workdir)
    assert message in str(error.value) and "\n" not in str(error.value)
    assert _listing(existing_workdir) == before


@pytest.mark.parametrize("overrides, named", BAD_EVALUATION_FIELDS)
def test_evaluate_refuses_a_bad_field_and_writes_nothing(existing_workdir, overrides, named):
    before = _listing(existing_workdir)
    with pytest.raises(ValueError) as error:
        evaluation.evaluate(tiny_params(**overrides), existing_workdir, log=lambda *a: None)
    assert named in str(error.value) and "\n" not in str(error.value)
    assert _listing(existing_workdir) == before


def test_train_refuses_n_agents_it_cannot_hold_in_memory(existing_workdir):
    config = tiny_config()
    config.world.n_agents = 100_000
    with pytest.raises(
        ValueError,
        match=r"world.n_agents=100000: needs about .* GB at its "
        r"peak \(estimate\), more than the",
    ):
        train_and_evaluate(config, existing_workdir)


# (script and arguments, cwd: None for the repository, the start of the one stderr line)
COMMANDS = [
    (["train.py", "--config.nagents=5"], None, "error: config.nagents: no such config field"),
    (
        ["train.py", "--config.td3.ramp_epochs=0"],
        "elsewhere",  # finds configs/il_rl.py
        "error: td3.ramp_epochs=0: must be an integer >= 1",
    ),
    (
        ["train.py", "--config.seed=99999999999999999999"],
        None,
        "error: seed=99999999999999999999: must be an integer between 0 and 4294967295",
    ),
    (["train.py", "--config.il.epochs=2.5"], None, "error: flag --config.il.epochs=2.5:"),
    (
        ["evaluate.py", "--config=configs/evaluate.py", "--config.nagents=3"],
        None,
        "error: config.nagents: no such config field; did you mean n_agents?",
    ),
    (
        ["evaluate.py", "--config=configs/evaluate.py", "--config.horizon=100000000"],
        None,
        "error: horizon=100000000: must be an integer between 1 and 100000",
    ),
    (
        ["evaluate.py", "--config=configs/evaluate.py", "--config.n_agents=100000"],
        None,
        "error: n_agents=100000, horizon=200: a compiled call of 50 simulations: needs about",
    ),
    (
        ["evaluate.py", "--config=configs/evaluate.py", "--compile_cache=README.md"],
        None,
        f"error: compile_cache={os.path.join(ROOT, 'README.md')!r}: is a file",
    ),
    # config files of a user (`CONFIG_FILES`, written in the other directory)
    (
        ["train.py", "--config=syntax.py"],
        "elsewhere",
        "error: syntax.py, line 2: SyntaxError: invalid syntax",
    ),
    (
        ["evaluate.py", "--config=raises.py:x"],
        "elsewhere",
        "error: raises.py, line 3: KeyError: 'x'",
    ),
    (
        ["train.py", "--config=none.py"],
        "elsewhere",
        "error: none.py: defines no get_config(); a config file's get_config(variant=None)",
    ),
    (["train.py", "--config=absent.py"], "elsewhere", "error: config='absent.py': no such file"),
    (
        ["evaluate.py", "--config=void.py"],
        "elsewhere",
        "error: void.py: get_config() returned NoneType, not a config",
    ),
]
CONFIG_FILES = {
    "syntax.py": "def get_config():\n    return {'a': 1,,}\n",
    "raises.py": "def get_config(variant=None):\n    known = {'a': 1}\n    return known[variant]\n",
    "none.py": "CONFIG = {}\n",
    "void.py": "def get_config():\n    pass\n",
}


def command_lines(tmp_path_factory):
    """(listing, (stderr, exit status) of each of COMMANDS, listing again): each command
    line given an existing workdir, all at once (each pays for starting JAX), started
    with the session in the background (tests/conftest.py); the listings are the
    workdir's before and after."""
    workdir, elsewhere = _existing_workdir(tmp_path_factory), tmp_path_factory.mktemp("cwd")
    for name, text in CONFIG_FILES.items():
        (elsewhere / name).write_text(text)
    before = _listing(workdir)
    # The compile cache this process uses, or off where it could not be written (its
    # warning would be a second line).
    env = os.environ | {cli.COMPILE_CACHE_ENV: jax.config.jax_compilation_cache_dir or "off"}
    runs = [
        subprocess.Popen(
            [sys.executable, os.path.join(ROOT, args[0]), *args[1:], f"--workdir={workdir}"],
            cwd=str(elsewhere) if cwd else ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for args, cwd, _ in COMMANDS
    ]
    ends = [(run.communicate(timeout=300)[1], run.returncode) for run in runs]
    return before, ends, _listing(workdir)


@pytest.mark.background.with_args(command_lines)  # (a function, as the argument)
def test_the_command_lines_print_one_line_and_fail(background):
    before, ends, after = background[command_lines].result()
    for (args, _, expected), (stderr, returncode) in zip(COMMANDS, ends, strict=True):
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert returncode != 0, args
        assert len(lines) == 1 and lines[0].startswith(expected), (args, stderr)
    assert after == before


def test_the_compile_cache_refuses_a_file_and_warns_on_an_unwritable_directory(tmp_path, capsys):
    a_file = tmp_path / "cache"
    a_file.write_text("")
    with pytest.raises(ValueError, match=r"compile_cache=.*cache': is a file; give a directory"):
        cli.enable_compile_cache(str(a_file))
    assert cli.enable_compile_cache(str(a_file / "below")) is None  # not a directory
    assert "cannot write there" in capsys.readouterr().err
    assert cli.enable_compile_cache("off") is None


def test_a_second_process_loads_what_the_first_compiled(tmp_path):
    program = (
        "import jax, jax.numpy as jnp; from umpjax import cli; "
        f"cli.enable_compile_cache({str(tmp_path)!r}); "
        "hits = []; "
        "jax.monitoring.register_event_listener(lambda e, **k: hits.append(e)); "
        "jax.jit(lambda x: jnp.sin(x) * 2)(jnp.ones(3)).block_until_ready(); "
        "print('/jax/compilation_cache/cache_hits' in hits)"
    )
    runs = [
        subprocess.run(
            [sys.executable, "-c", program], capture_output=True, text=True, cwd=ROOT, check=True
        ).stdout.split()[-1]
        for _ in range(2)
    ]
    assert runs == ["False", "True"] and os.listdir(tmp_path)
