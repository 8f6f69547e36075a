"""`--help` of train.py and evaluate.py (umpjax/confighelp.py): every field of the typed
params with its default, allowed values and meaning, and every config variant."""

import os
import re
import subprocess
import sys

from umpjax import confighelp
from umpjax.configs import il_rl
from umpjax.evaluation.params import default_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_every_field_has_its_declared_help_and_allowed_values():
    rows = confighelp.training_fields() + confighelp.evaluation_fields()
    assert rows and all(meaning and allowed for _, _, allowed, meaning in rows)
    # every field of the shipped configs is listed, and only those
    assert {r[0] for r in confighelp.training_fields()} == set(_flat_names(il_rl.get_config()))


def _flat_names(config, prefix=""):
    for name, value in config.items():
        if hasattr(value, "items"):
            yield from _flat_names(value, f"{prefix}{name}.")
        else:
            yield prefix + name


def test_each_field_shows_its_configs_default_and_its_validators_range():
    training = {name: (d, a) for name, d, a, _ in confighelp.training_fields()}
    assert training["stages"] == (
        "il,td3",
        "registered stages (docs/design.md §2), comma-separated, in order",
    )
    assert training["il.epochs"] == (161, "an integer >= 1")
    assert training["world.k"] == (3, "an integer, 1 <= k < N")
    assert training["apg.collision_gamma"] == (0.99, "a finite number in [0, 1]")
    evaluating = {name: (d, a) for name, d, a, _ in confighelp.evaluation_fields()}
    assert evaluating["num_sims"] == (50, "an integer >= 1")
    assert evaluating["gif"] == (True, "True or False")
    # a field checked against the others says so in its declaration
    assert evaluating["reference"] == (
        "",
        "one of policies (num_sims >= 2), or '' for no paired differences",
    )
    assert set(evaluating) == set(default_config())


def test_the_variants_list_the_fields_they_change():
    text = confighelp.training_help()
    assert "  il_rl.py:cpu  apg.average_epochs=20" in text
    assert "  il.py:quick" in text and "stages='il,apg'" in text
    assert "  evaluate.py:grid  density='0.2,0.5,1,2,5'" in confighelp.evaluation_help()
    assert il_rl.get_config("cpu").world.n_agents == 50 and "world.n_agents=50" in text


MINE = """from umpjax.configs import il, il_rl

VARIANTS = (*il_rl.VARIANTS, "il")


def get_config(variant=None):
    config = il.get_config() if variant == "il" else il_rl.get_config(variant)
    config.il.epochs = 7
    return config
"""


def test_the_help_of_a_config_file_lists_its_own_defaults(tmp_path):
    path = tmp_path / "mine.py"
    path.write_text(MINE)
    text = confighelp.training_help(str(path))
    assert "il.epochs = 7" in text and "il.epochs = 161" not in text
    # a long path may put the variant's fields on the next line
    assert f"--config={path}[:VARIANT]" in text and re.search(
        rf"{re.escape(str(path))}:cpu\s", text
    )
    assert "td3.epochs = 40" in confighelp.training_help(f"{path}:quick")
    assert "td3.epochs = " not in confighelp.training_help(f"{path}:il")  # no td3 block
    evaluating = confighelp.evaluation_help(os.path.join(ROOT, "configs", "evaluate.py:grid"))
    assert "n_agents = '20,50,100,200,500'" in evaluating


def test_train_py_help_prints_the_fields_and_the_flags_and_exits_0(tmp_path):
    (tmp_path / "mine.py").write_text(MINE)
    runs = [
        subprocess.Popen(
            [sys.executable, os.path.join(ROOT, "train.py"), *args, "--help"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=str(tmp_path),
        )
        for args in ([], ["--config=mine.py"])
    ]
    (default, _), (mine, _) = [run.communicate(timeout=300) for run in runs]
    assert [run.returncode for run in runs] == [0, 0]
    assert "il.epochs = 161" in default and "epochs of imitation learning" in default
    assert "--workdir" in default and "--[no]allow_config_change" in default
    assert "il.epochs = 7" in mine and "il.epochs = 161" not in mine
