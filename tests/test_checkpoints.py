"""Checkpoints survive damage: restore falls back to the newest intact step, naming the
unreadable ones; with no intact step, or a garbage config.json, it is one line."""

import glob
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tiny_configs import tiny_config
from umpjax.learning import trained
from umpjax.learning.hparams import TrainingParams
from umpjax.storage import checkpoints

STATE = {"a": jnp.arange(1000.0), "b": {"c": jnp.ones((30, 30))}}


def _data_files(step_dir):
    return sorted(
        glob.glob(os.path.join(step_dir, "state", "ocdbt.process_0", "d", "*")), key=os.path.getsize
    )


def _zero_every_file(step_dir):
    for path in glob.glob(os.path.join(step_dir, "**", "*"), recursive=True):
        if os.path.isfile(path):
            open(path, "w").close()


DAMAGE = {
    "a data chunk deleted": lambda step: os.remove(_data_files(step)[-1]),
    "a data chunk truncated": lambda step: open(_data_files(step)[-1], "r+b").truncate(100),
    "state/ removed": lambda step: shutil.rmtree(os.path.join(step, "state")),
    "files truncated to 0 bytes": _zero_every_file,
}


def _two_steps(workdir):
    mngr = checkpoints.manager(workdir, "il")
    for step in (1, 2):
        checkpoints.save(mngr, step, jax.tree.map(lambda x: x * step, STATE), {"epoch": step})
    return mngr


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_latest_step_falls_back_to_the_previous_one(tmp_path, damage):
    mngr = _two_steps(str(tmp_path))
    DAMAGE[damage](os.path.join(checkpoints.stage_dir(str(tmp_path), "il"), "2"))
    warnings = []
    state, record = checkpoints.restore(
        checkpoints.manager(str(tmp_path), "il"), STATE, warn=warnings.append
    )
    assert record == {"epoch": 1}
    np.testing.assert_array_equal(state["a"], STATE["a"])
    (warning,) = warnings
    assert f"{mngr.directory}/2 is unreadable" in warning and "using step 1" in warning
    assert "\n" not in warning


def test_no_intact_step_is_one_line(tmp_path):
    _two_steps(str(tmp_path))
    for step in ("1", "2"):
        _zero_every_file(os.path.join(checkpoints.stage_dir(str(tmp_path), "il"), step))
    with pytest.raises(ValueError) as error:
        checkpoints.restore(
            checkpoints.manager(str(tmp_path), "il"), STATE, warn=lambda message: None
        )
    message = str(error.value)
    assert "no intact step" in message and "1:" in message and "2:" in message
    assert "\n" not in message


def test_a_state_of_another_shape_is_not_mistaken_for_damage(tmp_path):
    _two_steps(str(tmp_path))
    other = {"a": jnp.arange(999.0), "b": STATE["b"]}
    with pytest.raises(ValueError, match="does not fit"):
        checkpoints.restore(
            checkpoints.manager(str(tmp_path), "il"), other, warn=lambda message: None
        )


def test_discarding_the_steps_after_a_fallback_lets_training_write_them_again(tmp_path):
    _two_steps(str(tmp_path))
    mngr = checkpoints.manager(str(tmp_path), "il")
    checkpoints.discard_after(mngr, 1, warn=lambda message: None)
    assert mngr.all_steps() == [1]
    checkpoints.save(mngr, 2, STATE, {"epoch": 2})
    assert mngr.latest_step() == 2


def test_a_garbage_config_json_is_one_line_naming_the_file(tmp_path):
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ValueError) as error:
        checkpoints.read_config(str(tmp_path))
    assert str(tmp_path / "config.json") in str(error.value)
    assert "\n" not in str(error.value)


def test_a_policy_with_non_finite_parameters_is_refused(tmp_path):
    from umpjax.learning.imitation.learner import make_imitation

    config = tiny_config()
    state = make_imitation(TrainingParams.from_config(config)).init(jax.random.PRNGKey(0))
    nan = state._replace(policy_params=jax.tree.map(lambda x: x * jnp.nan, state.policy_params))
    checkpoints.save(checkpoints.manager(str(tmp_path), "il"), 1, nan, {"epoch": 1, "history": []})
    checkpoints.write_config(str(tmp_path), config)
    with pytest.raises(ValueError, match=r"il/1: the policy's parameters are not finite"):
        trained.load_actor_params(str(tmp_path), "il")


def test_a_stage_records_its_wall_time_summed_over_the_runs_that_trained_it(tmp_path):
    """`StageCheckpoints` keeps in each record the stage's wall seconds so far and how many
    runs trained it: a resumed stage adds its own piece to those before it."""
    from umpjax.seed_stack import Seeds
    from umpjax.stage_checkpoints import StageCheckpoints

    seeds, no_rows = Seeds(0, (str(tmp_path),)), lambda i, history: None

    def records():
        return checkpoints.restore(checkpoints.manager(str(tmp_path), "il"), STATE)[1]

    first = StageCheckpoints("il", str(tmp_path), seeds, None)
    first.restore([STATE], print)
    first.save(1, STATE, [[{"epoch": 1}]], no_rows)
    once = records()
    assert once["runs"] == 1 and once["wall_seconds"] > 0
    again = StageCheckpoints("il", str(tmp_path), seeds, None)  # the run killed, started again
    again.restore([STATE], print)
    again.save(2, STATE, [[{"epoch": 1}, {"epoch": 2}]], no_rows)
    twice = records()
    assert twice["runs"] == 2 and twice["wall_seconds"] > once["wall_seconds"]
