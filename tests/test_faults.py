"""Faults a hostile user or machine causes (issue 24): Ctrl-C, a full disk (an injected
ENOSPC), damaged files, bad exports. Each is one line, or the correct result, and leaves
every earlier checkpoint readable and no temporary behind."""

import errno
import glob
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from orbax.checkpoint._src.handlers import json_checkpoint_handler
from PIL import Image

from tiny_configs import tiny_config
from umpjax import cli, training
from umpjax.learning import trained
from umpjax.storage import checkpoints, workdirs

STATE = {"a": jnp.arange(6.0), "b": {"c": jnp.ones((2, 3))}}


def _leftovers(workdir) -> list[str]:
    """Temporaries and lock files under `workdir`."""
    return [
        path
        for path in glob.glob(os.path.join(workdir, "**"), recursive=True)
        if "tmp" in os.path.basename(path) or ".lock" in os.path.basename(path)
    ]


@pytest.fixture(scope="module")
def interrupted_run(tmp_path_factory):
    """(workdir, the Interrupted) of a 2-epoch IL run that got SIGINT during its second
    checkpoint's save."""
    workdir = str(tmp_path_factory.mktemp("interrupted"))
    config = tiny_config()
    config.stages = "il"
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    save = checkpoints.save

    def save_then_signal(mngr, epoch, state, record):
        if epoch == 2:
            os.kill(os.getpid(), signal.SIGINT)  # lands inside the save
        save(mngr, epoch, state, record)

    workdirs.handle_interrupts()
    checkpoints.save = save_then_signal
    try:
        with pytest.raises(workdirs.Interrupted) as interrupt:
            training.train_and_evaluate(config, workdir)
    finally:
        checkpoints.save = save
        for s, handler in previous.items():
            signal.signal(s, handler)
    return workdir, interrupt.value


def test_sigint_during_a_save_finishes_the_step_and_stops_in_one_line(interrupted_run):
    workdir, interrupt = interrupted_run
    assert str(interrupt) == "interrupted at il epoch 2; the same command resumes"
    assert interrupt.signum == signal.SIGINT
    assert checkpoints.manager(workdir, "il").all_steps() == [1, 2]
    _, _, record = trained.load_actor_params(workdir, "il")
    assert record["epoch"] == 2
    assert _leftovers(workdir) == []


@pytest.fixture
def own_compile_cache(tmp_path):
    """The persistent compile cache in `tmp_path` while the test runs."""
    from jax._src import compilation_cache

    previous = jax.config.jax_compilation_cache_dir
    assert cli.enable_compile_cache(str(tmp_path)) == str(tmp_path)
    yield tmp_path
    jax.config.update("jax_compilation_cache_dir", previous)
    compilation_cache.reset_cache()


def test_a_swapped_compile_cache_entry_is_skipped_with_a_warning(own_compile_cache, capsys):
    x = np.arange(3.0, dtype=np.float32)

    def compiled(fn):  # a new jit: compiled again, or loaded from the disk cache
        result = jax.jit(fn)(x)
        return result, set(os.listdir(own_compile_cache))

    _, first = compiled(lambda x: x + 1.0)
    (plus_one,) = first
    for other in (lambda x: x * 2.0, lambda x: (x.sum(), x[:2])):  # same outputs, others
        _, files = compiled(other)
        (swapped,) = files - first
        shutil.copy(own_compile_cache / swapped, own_compile_cache / plus_one)
        result, _ = compiled(lambda x: x + 1.0)
        np.testing.assert_array_equal(result, x + 1.0)  # JAX alone: x * 2, or AssertionError
        assert capsys.readouterr().err == (
            f"warning: compile cache entry {own_compile_cache / plus_one}: holds the program "
            f"filed under {swapped.removesuffix('-umpjax-cache')} (a swapped or copied "
            f"entry); removed, compiling the program again\n"
        )
        np.testing.assert_array_equal(compiled(lambda x: x + 1.0)[0], x + 1.0)  # filed again
        assert capsys.readouterr().err == ""
        os.remove(own_compile_cache / swapped)
    with open(own_compile_cache / plus_one, "r+b") as f:
        f.truncate(100)
    np.testing.assert_array_equal(compiled(lambda x: x + 1.0)[0], x + 1.0)
    assert "is damaged or not an entry of umpjax; removed" in capsys.readouterr().err


def test_a_full_disk_under_the_compile_cache_is_one_warning_line_of_ours(
    own_compile_cache, capsys, monkeypatch, recwarn
):
    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(workdirs, "atomic_write", full)
    x = np.arange(3.0, dtype=np.float32)
    for fn in (lambda x: x - 3.0, lambda x: x * 5.0):  # two new programs, one warning
        jax.jit(fn)(x).block_until_ready()
    assert capsys.readouterr().err == (
        f"warning: compile cache {own_compile_cache}: cannot write an entry (No space left "
        f"on device); programs compile as without the cache\n"
    )
    assert [str(w.message) for w in recwarn if "compilation cache" in str(w.message)] == []
    assert os.listdir(own_compile_cache) == []


def test_a_command_interrupted_exits_130_with_one_line(monkeypatch, capfd):
    """In this process: no watchdog (`stop_within`, which tests/test_training.py checks in
    a command's), and `stop`'s os._exit raises SystemExit."""

    def main(argv):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(30)

    def exit_status(status):
        raise SystemExit(status)

    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    monkeypatch.setattr(sys, "argv", ["command", "--compile_cache=off"])
    monkeypatch.setattr(workdirs, "stop_within", lambda seconds, tell_others: None)
    monkeypatch.setattr(workdirs, "_stopping", threading.Lock())
    monkeypatch.setattr(os, "_exit", exit_status)
    try:
        with pytest.raises(SystemExit) as done:
            cli.run(main)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    assert done.value.code == 130
    assert capfd.readouterr().err == "interrupted; the same command resumes\n"


def test_sigterm_during_a_stage_s_final_logging_stops_in_one_line_and_resumes(
    interrupted_run, tmp_path, monkeypatch, capsys
):
    """The run of `interrupted_run` stopped after its last checkpoint, before the stage's
    final logging: rerun, it logs the stage's end; interrupted there again (SIGTERM while
    the GIF is drawn), it stops in one line with nothing half-written, and the same
    command then finishes it."""
    from matplotlib.animation import PillowWriter

    workdir = str(tmp_path / "w")
    shutil.copytree(interrupted_run[0], workdir)
    os.makedirs(os.path.join(workdir, "logs", ".staging-killed"))  # a killed run's
    csv_before = open(os.path.join(workdir, "logs", "il.csv")).read()
    grab_frame, frames = PillowWriter.grab_frame, []

    def grab_then_signal(self, **kwargs):
        frames.append(1)
        if len(frames) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        grab_frame(self, **kwargs)

    monkeypatch.setattr(PillowWriter, "grab_frame", grab_then_signal)
    config = tiny_config()
    config.stages = "il"
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    workdirs.handle_interrupts()
    try:
        with pytest.raises(workdirs.Interrupted) as interrupt:
            training.train_and_evaluate(config, workdir)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    monkeypatch.undo()
    assert str(interrupt.value) == "interrupted at il epoch 2; the same command resumes"
    assert interrupt.value.signum == signal.SIGTERM
    gif = os.path.join(workdir, "logs", "il", "rollout_il.gif")
    assert not os.path.exists(gif) and not os.path.exists(os.path.join(workdir, "training_il.png"))
    assert _leftovers(workdir) == [] and not glob.glob(f"{workdir}/**/.staging-*", recursive=True)
    out = capsys.readouterr().out
    assert f"removed {workdir}/logs/.staging-killed, left by a run that was killed" in out
    assert "[il] complete (2/2 epochs); logging its end" in out

    training.train_and_evaluate(config, workdir)  # the same command
    assert "[il] complete (2/2 epochs); logging its end" in capsys.readouterr().out
    assert os.path.exists(os.path.join(workdir, "training_il.png"))
    assert Image.open(gif).n_frames > 2  # every frame
    assert checkpoints.manager(workdir, "il").all_steps() == [1, 2]
    assert open(os.path.join(workdir, "logs", "il.csv")).read() == csv_before


def test_a_full_disk_during_a_save_is_one_line_and_keeps_the_earlier_steps(tmp_path, monkeypatch):
    mngr = checkpoints.manager(str(tmp_path), "il")
    checkpoints.save(mngr, 1, STATE, {"epoch": 1})

    def full(self, x, directory):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(json_checkpoint_handler.JsonCheckpointHandler, "_save_fn", full)
    with pytest.raises(OSError) as error:
        checkpoints.save(mngr, 2, STATE, {"epoch": 2})
    message = str(error.value)
    assert f"checkpoint {mngr.directory}/2: cannot be written (no space left on device)" in message
    assert "\n" not in message
    monkeypatch.undo()
    assert os.listdir(mngr.directory) == ["1"]
    state, record = checkpoints.restore(checkpoints.manager(str(tmp_path), "il"), STATE)
    assert record == {"epoch": 1}
    np.testing.assert_array_equal(state["a"], STATE["a"])


def test_a_failed_atomic_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = str(tmp_path / "results.json")
    workdirs.write_json_atomic(path, {"rows": [1]})
    with pytest.raises(TypeError):
        workdirs.write_json_atomic(path, {"rows": [object()]})  # fails halfway through
    assert json.load(open(path)) == {"rows": [1]}
    assert os.listdir(tmp_path) == ["results.json"]


def test_a_gif_that_fails_while_drawn_leaves_the_earlier_one_whole(tmp_path, monkeypatch):
    from matplotlib.animation import PillowWriter

    from umpjax.reporting import gifs

    positions = np.linspace([[1.0, 1.0], [3.0, 1.0]], [[3.0, 3.0], [1.0, 3.0]], 13)  # (13, 2, 2)
    path = str(tmp_path / "rollout_x.gif")
    draw = (positions, positions[-1], 0.1, 0.3, 4.0, 1, path)
    gifs.animate_rollout(*draw)
    before = open(path, "rb").read()
    grab_frame, frames = PillowWriter.grab_frame, []

    def full_at_the_second_frame(self, **kwargs):
        frames.append(1)
        if len(frames) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        grab_frame(self, **kwargs)

    monkeypatch.setattr(PillowWriter, "grab_frame", full_at_the_second_frame)
    with pytest.raises(OSError, match="No space left on device"):
        gifs.animate_rollout(*draw)
    assert open(path, "rb").read() == before  # not a GIF of the one frame drawn
    assert os.listdir(tmp_path) == ["rollout_x.gif"]


# The one atomic write (`workdirs.staged`): no other module moves files into place or makes
# temporaries of its own; `results_files.set_aside` renames a damaged file, it writes none.
_MOVES = re.compile(
    r"\b(os\.replace|os\.rename|shutil\.move|tempfile\.mkdtemp|tempfile\.mkstemp)\("
)
_MOVES_ALLOWED = {
    "umpjax/storage/workdirs.py": ["tempfile.mkdtemp", "os.replace"],  # staged
    "umpjax/evaluation/results_files.py": ["os.replace"],  # set_aside
}


def test_files_are_moved_into_place_by_the_one_atomic_write_only():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    found = {}
    for path in sorted(glob.glob(os.path.join(root, "umpjax", "**", "*.py"), recursive=True)):
        with open(path, encoding="utf-8") as f:
            calls = _MOVES.findall(f.read())
        if calls:
            found[os.path.relpath(path, root).replace(os.sep, "/")] = calls
    assert found == _MOVES_ALLOWED, "write through workdirs.staged"


def test_lock_owner_names_a_running_owner_only(tmp_path):
    with open("/proc/sys/kernel/pid_max") as f:
        gone = int(f.read()) + 1  # no process has it
    assert workdirs.lock_owner(str(tmp_path)) is None  # no lock
    for text, owner in ((f"{os.getpid()}\n", os.getpid()), (f"{gone}\n", None), ("x", None)):
        (tmp_path / workdirs.LOCK).write_text(text)
        assert workdirs.lock_owner(str(tmp_path)) == owner
    with workdirs.lock(str(tmp_path / "held")):
        assert workdirs.lock_owner(str(tmp_path / "held")) == os.getpid()


def test_no_module_uses_the_private_functions_of_another():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    private = re.compile(
        r"\b(workdirs|checkpoints|trained|devices|meeting|secret|lifelines|plans|cells|results"
        r"|evaluation|results_files|charts|figures|gifs|grid|paper|stats|tables|training_curves"
        r")\._[a-z]\w*"
    )
    found = []
    for path in sorted(glob.glob(os.path.join(root, "umpjax", "**", "*.py"), recursive=True)):
        with open(path, encoding="utf-8") as f:
            found += [f"{os.path.relpath(path, root)}: {m[0]}" for m in private.finditer(f.read())]
    assert found == []


@pytest.fixture(scope="module")
def exported(interrupted_run, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("exports") / "out")
    assert trained.export_policies(interrupted_run[0], out) == ["il"]
    return out


def test_a_full_disk_during_an_export_is_one_line_and_leaves_nothing(
    interrupted_run, tmp_path, monkeypatch
):
    save_policy = checkpoints.save_policy

    def full(*args):
        save_policy(*args)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(checkpoints, "save_policy", full)
    with pytest.raises(OSError, match="No space left on device"):
        trained.export_policies(interrupted_run[0], str(tmp_path / "out"))
    assert os.listdir(tmp_path) == []


def test_export_refuses_what_it_cannot_do(interrupted_run, exported, tmp_path):
    workdir = interrupted_run[0]
    with pytest.raises(ValueError, match="is an exported workdir already"):
        trained.export_policies(exported, str(tmp_path / "again"))
    with pytest.raises(ValueError, match="inside .*checkpoints, a workdir's own checkpoints"):
        trained.export_policies(workdir, os.path.join(workdir, "checkpoints", "il", "9"))
    top = tmp_path / "seeds"
    top.mkdir()
    config = tiny_config()
    config.update(stages="il", num_seeds=2)
    checkpoints.write_config(str(top), config)
    for seed in (0, 1):
        shutil.copytree(workdir, top / f"seed_{seed}")
    with pytest.raises(ValueError, match=f"name one seed, e.g. {top}/seed_0"):
        trained.export_policies(str(top), str(tmp_path / "out"))
    assert checkpoints.trained_stages(str(top)) == ["il"]  # what the report evaluates
    assert not (tmp_path / "out").exists() and not (tmp_path / "again").exists()


def test_export_names_its_own_flag_for_a_workdir_that_is_not_one(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"^workdir='.*nowhere': no such directory; pass"):
        trained.export_policies(str(tmp_path / "nowhere"), str(tmp_path / "out"))
    with pytest.raises(FileNotFoundError, match=r"^workdir='.*': no config.json there; pass"):
        trained.export_policies(str(tmp_path), str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_export_respects_a_training_s_lock_and_names_its_process(interrupted_run, tmp_path):
    workdir = str(tmp_path / "running")
    shutil.copytree(interrupted_run[0], workdir)
    (tmp_path / "running" / ".lock").write_text(f"{os.getpid()}\n")  # as if training now
    with pytest.raises(ValueError, match=f"in use by process {os.getpid()}, a training still"):
        trained.export_policies(workdir, str(tmp_path / "out"))
    top = tmp_path / "seeds"  # a seed of a multi-seed training, whose lock is the top's
    config = tiny_config()
    config.update(stages="il", num_seeds=2)
    checkpoints.write_config(str(top), config)
    shutil.copytree(interrupted_run[0], top / "seed_0")
    (top / ".lock").write_text(f"{os.getpid()}\n")
    with pytest.raises(ValueError, match=f"in use by process {os.getpid()}"):
        trained.export_policies(str(top / "seed_0"), str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()
    # the paper's report too: before any evaluation, nothing written
    from umpjax import paper_report

    with pytest.raises(ValueError, match=f"in use by process {os.getpid()}, a training still"):
        paper_report.write_report(workdir, num_sims=2, out=str(tmp_path / "paper"))
    assert not (tmp_path / "paper").exists()


# tensorstore's reads still running when orbax gave up end in a closed event loop
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_export_refuses_an_unreadable_newest_step_in_one_line(interrupted_run, tmp_path, capsys):
    workdir = str(tmp_path / "damaged")
    shutil.copytree(interrupted_run[0], workdir)
    newest = os.path.join(checkpoints.stage_dir(workdir, "il"), "2")
    for path in glob.glob(f"{newest}/**/d/*", recursive=True):
        open(path, "w").close()
    with pytest.raises(ValueError) as error:
        trained.export_policies(workdir, str(tmp_path / "out"))
    assert str(error.value).startswith(f"checkpoint {newest} is unreadable (")
    assert "; nothing exported: the newest intact step, 1, is older than the logs" in str(
        error.value
    )
    assert "\n" not in str(error.value) and capsys.readouterr().err == ""
    assert not (tmp_path / "out").exists()


def test_load_policy_of_a_config_without_a_block_names_the_file_and_the_block(exported, tmp_path):
    out = str(tmp_path / "edited")
    shutil.copytree(exported, out)
    config = json.load(open(os.path.join(out, "config.json")))
    del config["network"]
    json.dump(config, open(os.path.join(out, "config.json"), "w"))
    with pytest.raises(ValueError) as error:
        trained.load_policy(out)
    assert str(error.value) == (
        f"{out}/config.json: not a training config written by train.py (no 'network' block)"
    )


def test_an_exported_workdir_missing_its_final_stage_is_refused(exported, tmp_path):
    out = str(tmp_path / "partial")
    shutil.copytree(exported, out)
    config = json.load(open(os.path.join(out, "config.json")))
    config["stages"] = "il,td3"  # as if policies/td3 had been lost
    json.dump(config, open(os.path.join(out, "config.json"), "w"))
    with pytest.raises(FileNotFoundError, match=r"without .*policies/td3: it is incomplete"):
        trained.load_actor_params(out)
    assert trained.load_actor_params(out, "il")[2]["epoch"] == 2


DAMAGE = {
    "truncated data": lambda p: [open(f, "r+b").truncate(10) for f in glob.glob(f"{p}/params/d/*")],
    "emptied data": lambda p: [
        open(f, "w").close() for f in glob.glob(f"{p}/params/**/d/*", recursive=True)
    ],
    "garbled _METADATA": lambda p: open(f"{p}/params/_METADATA", "w").write("{garbled"),
    "garbled record.json": lambda p: open(f"{p}/record.json", "w").write("{garbled"),
}
NAMED = {
    "truncated data": "params: unreadable",
    "emptied data": "is empty",
    "garbled _METADATA": "_METADATA is not valid JSON",
    "garbled record.json": "record.json: unreadable",
}


# tensorstore's reads still running when orbax gave up end in a closed event loop
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_exported_policy_is_one_line_naming_the_file(exported, tmp_path, damage):
    out = str(tmp_path / "damaged")
    shutil.copytree(exported, out)
    DAMAGE[damage](checkpoints.policy_dir(out, "il"))
    with pytest.raises(ValueError) as error:
        trained.load_actor_params(out, "il")
    assert NAMED[damage] in str(error.value) and "\n" not in str(error.value)


def test_a_hand_edited_config_json_is_one_line(interrupted_run, tmp_path):
    workdir = str(tmp_path / "edited")
    shutil.copytree(interrupted_run[0], workdir)
    config = json.load(open(os.path.join(workdir, "config.json")))
    config["world"] = "x"
    json.dump(config, open(os.path.join(workdir, "config.json"), "w"))
    with pytest.raises(ValueError, match=r"config.json: not a training config of this version"):
        training.train_and_evaluate(tiny_config(), workdir)


def test_num_seeds_too_large_for_memory_is_blamed_on_num_seeds(tmp_path):
    config = tiny_config()
    config.num_seeds = 1_000_000
    with pytest.raises(ValueError, match=r"^num_seeds=1000000: needs about .* lower num_seeds$"):
        training.train_and_evaluate(config, str(tmp_path / "w"))
    assert not (tmp_path / "w").exists()


def test_load_policy_inside_jit_is_one_line(exported):
    with pytest.raises(RuntimeError, match="called inside jax.jit; load the policy once outside"):
        jax.jit(lambda x: trained.load_policy(exported) and x)(1.0)


@pytest.mark.parametrize(
    "field, value, allowed",
    [
        ("alpha", float("nan"), "alpha=nan: must be a finite number >= 0"),
        ("beta", 0.0, "beta=0.0: must be a finite number > 0"),
        ("warm_eps_start", -1.0, "warm_eps_start=-1.0: must be None or a finite number > 0"),
    ],
)
def test_env_refuses_bad_parameters_in_one_line(field, value, allowed):
    from umpjax.learning.env import Env

    with pytest.raises(ValueError, match=f"^{re.escape(allowed)}$"):
        Env(**{field: value})


@pytest.fixture(scope="module")
def env_step():
    from umpjax.learning.env import Env
    from umpjax.sim.world import WorldParams

    env = Env(WorldParams(n_agents=6, density=1.0, horizon=8))
    _, state = env.reset(jax.random.PRNGKey(0))
    return env, state, jax.jit(env.step)


def test_env_refuses_actions_of_another_shape_in_one_line(env_step):
    env, state, step = env_step
    for actions in (jnp.zeros((5, 2)), jnp.zeros((6, 3)), jnp.zeros(12)):
        with pytest.raises(
            ValueError, match=r"^actions: float32 of shape .*must be numbers of shape \(6, 2\)"
        ):
            step(jax.random.PRNGKey(1), state, actions)


def test_env_zeroes_and_flags_non_finite_actions(env_step):
    env, state, step = env_step
    actions = jnp.full((6, 2), 0.1).at[0, 0].set(jnp.nan).at[1, 1].set(jnp.inf)
    observations, after, rewards, _, info = step(jax.random.PRNGKey(1), state, actions)
    np.testing.assert_array_equal(
        info["nonfinite_actions"], [True, True, False, False, False, False]
    )
    assert np.isfinite(after.world.positions).all() and np.isfinite(rewards).all()
    np.testing.assert_array_equal(after.world.positions[:2], state.world.positions[:2])
    spec = env.observation_spec().neighbors
    assert (
        spec.low
        <= int(observations.neighbors.min())
        <= int(observations.neighbors.max())
        <= spec.high
    )


def test_the_gradient_through_a_step_is_finite_at_a_zero_action(env_step):
    from umpjax.sim import world

    env, state, _ = env_step

    def end(actions):
        return world.step(state.world, actions, env.params).positions.sum()

    grad = jax.grad(end)(jnp.zeros((6, 2)))
    assert np.isfinite(grad).all()


def test_clip_speed_is_bitwise_the_plain_norms_on_random_actions():
    from umpjax.sim import world

    def plain(action, max_speed):
        speed = jnp.linalg.norm(action, axis=-1, keepdims=True)
        return action * jnp.minimum(1.0, max_speed / jnp.maximum(speed, 1e-12))

    actions = (
        jax.random.normal(jax.random.PRNGKey(3), (3, 4096, 2))
        * jnp.array([1e-6, 0.5, 1e3])[:, None, None]
    )
    actions = actions.at[0, :3].set(0.0).at[1, 0, 0].set(0.0).at[2, 0].set(jnp.nan)
    for fn in (lambda f: f, lambda f: jax.jit(f, static_argnums=1)):
        assert (
            np.asarray(fn(world.clip_speed)(actions, 0.5)).tobytes()
            == np.asarray(fn(plain)(actions, 0.5)).tobytes()
        )


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


KEY = b"k" * 32  # the key of the meetings of these tests


def _meet(processes: list[tuple[int, int]], timeout_s: float = 3) -> list:
    """What `meeting.rendezvous` returns or raises on each (num_processes, process_id),
    run side by side on one port (threads), with the run's key."""
    from umpjax.runtime import meeting

    port, results = _free_port(), {}

    def one(index, num_processes, process_id):
        try:
            results[index] = meeting.rendezvous(
                "localhost", port, num_processes, process_id, timeout_s, KEY
            )
        except ValueError as error:
            results[index] = error

    threads = [threading.Thread(target=one, args=(i, *p)) for i, p in enumerate(processes)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=timeout_s + 10)
    return [results[i] for i in range(len(processes))]


def test_processes_that_all_meet_go_on_connected():
    met = _meet([(3, 0), (3, 2), (3, 1)])
    assert [sorted(connections) for connections in met] == [[1, 2], [0], [0]]  # the lifelines
    for connections in met:
        for connection in connections.values():
            connection.close()


def test_process_0_alone_is_one_line_within_the_timeout():
    (error,) = _meet([(2, 0)], timeout_s=1)
    assert "0 of the 1 other processes joined process 0 within 1 s (1 missing: process_id 1)" in (
        str(error)
    )


def test_a_mismatched_num_processes_stops_every_process_in_one_line():
    errors = _meet([(2, 0), (3, 1)])
    for error in errors:
        assert "process 1 has num_processes=3, process 0 has num_processes=2" in str(error)
        assert "\n" not in str(error)


def test_a_foreign_listener_and_a_port_in_use_are_one_line(monkeypatch):
    from umpjax.runtime import meeting

    monkeypatch.setenv("UMPJAX_RUN_TOKEN", "a secret")

    with socket.socket() as foreign:
        foreign.bind(("127.0.0.1", 0))
        foreign.listen()
        port = foreign.getsockname()[1]

        def answer():
            connection, _ = foreign.accept()
            with connection:
                connection.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")

        server = threading.Thread(target=answer)
        server.start()
        with pytest.raises(ValueError, match="is not process 0 of this run"):
            meeting.rendezvous("localhost", port, 2, 1, 3, KEY)
        server.join()
        with pytest.raises(ValueError, match=f"cannot serve on localhost port {port} .*pick a"):
            meeting.initialize(f"localhost:{port}", 2, 0, 5)


def _lifeline(start_timeout_s=None):
    """Process 0's `lifelines.Lifelines` to a process 1 (the other end of a socket pair,
    returned), with what it stops with recorded instead of exiting."""
    from umpjax.runtime import lifelines

    ours, theirs = socket.socketpair()
    stops, stopped = [], threading.Event()

    def on_stop(line):
        stops.append(line)
        stopped.set()

    watched = lifelines.Lifelines("coordinator_address=h:1", 2, 0, {1: ours}, on_stop=on_stop)
    watched.start(start_timeout_s)
    if start_timeout_s is None:
        watched.started()
    return theirs, stops, stopped


@pytest.mark.parametrize(
    "end, said",
    [
        (b"", "process 1 of 2 stopped (its connection to process 0 closed before the run ended"),
        (b"stopped error: workdir='w': is a file\n", "process 1 of 2 stopped (error: workdir="),
    ],
)
def test_a_process_that_stops_after_the_meeting_stops_the_others_in_one_line(end, said):
    theirs, stops, stopped = _lifeline()
    theirs.sendall(end)
    theirs.close()
    assert stopped.wait(10)
    (line,) = stops
    assert line.startswith(f"error: coordinator_address=h:1: {said}") and "\n" not in line
    assert line.endswith("stopping process 0 too: run every process's command again to resume")


def test_a_process_that_says_bye_is_done_not_dead():
    theirs, stops, stopped = _lifeline()
    theirs.sendall(b"bye\n")
    theirs.close()
    assert not stopped.wait(0.5) and stops == []


def test_a_jax_distributed_start_that_never_ends_is_one_line():
    theirs, stops, stopped = _lifeline(start_timeout_s=0.2)
    assert stopped.wait(10)
    assert stops == [
        "error: coordinator_address=h:1: jax.distributed did not start the 2 processes within "
        "0.2 s of their meeting (a process stopped, or the network blocks the port); stopping "
        "process 0"
    ]
    theirs.close()


def test_train_py_stops_in_one_line_when_its_peer_dies_after_the_meeting(tmp_path):
    """Process 1 meets process 0 (train.py), then dies before jax.distributed connects:
    jaxlib would abort process 0 at its timeout with a C++ stack."""
    from umpjax.runtime import meeting, secret

    port = _free_port()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    process = subprocess.Popen(
        [
            sys.executable,
            os.path.join(root, "train.py"),
            "--config=" + os.path.join(root, "tests", "tiny_configs.py"),
            f"--workdir={tmp_path / 'w'}",
            f"--coordinator_address=localhost:{port}",
            "--num_processes=2",
            "--process_id=0",
            "--distributed_timeout=30",
            "--compile_cache=off",
        ],
        env=dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=root, UMPJAX_RUN_TOKEN="t"),
        stderr=subprocess.PIPE,
        text=True,
    )
    key = secret.run_key("t", "", "localhost", "localhost")  # process 0's, from its token
    try:
        (connection,) = meeting.rendezvous("localhost", port, 2, 1, 60, key).values()
        connection.close()  # dies without a word
        _, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 1, stderr[-2000:]
    assert stderr.splitlines() == [
        f"error: coordinator_address=localhost:{port}: process 1 of 2 stopped (its connection "
        f"to process 0 closed before the run ended: killed or crashed, see its output); "
        f"stopping process 0 too: run every process's command again to resume"
    ]


def test_a_write_thread_not_yet_running_is_waited_for_not_a_runtime_error():
    """A failed save waits for orbax's write threads; one created but not yet started
    (joining it raises RuntimeError) is waited for until it runs and ends."""
    import threading

    ran = []
    writer = threading.Thread(target=lambda: ran.append(time.sleep(0.05)))
    threading.Timer(0.05, writer.start).start()
    checkpoints._join_by(writer, time.monotonic() + 5)
    assert ran and not writer.is_alive()
