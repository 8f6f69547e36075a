"""The package as others install it: its version, its packages and package data, the
console scripts of a built wheel, its typing marker and license fields, and the shipped
policy loaded from it."""

import os
import re
import subprocess
import sys
import zipfile

import pytest
import setuptools

import umpjax
from umpjax import configs
from umpjax.storage import pretrained

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _pyproject():
    with open(os.path.join(ROOT, "pyproject.toml"), encoding="utf-8") as f:
        return f.read()


def test_the_version_is_pyprojects_and_the_changelogs_newest():
    assert re.search(r'^version = "([^"]+)"', _pyproject(), re.M).group(1) == umpjax.__version__
    with open(os.path.join(ROOT, "CHANGELOG.md"), encoding="utf-8") as f:
        assert re.search(r"^## (\S+)", f.read(), re.M).group(1) == umpjax.__version__
    with open(os.path.join(ROOT, "CITATION.cff"), encoding="utf-8") as f:
        assert f"version: {umpjax.__version__}\n" in f.read()


def test_pyproject_lists_every_package_of_the_tree_and_no_top_level_but_umpjax():
    listed = set(re.search(r"^packages = \[(.*)\]", _pyproject(), re.M).group(1).split(", "))
    found = setuptools.find_packages(ROOT, include=["umpjax*"])
    assert {f'"{p}"' for p in found} | {'"umpjax._shipped"'} == listed
    assert {p.strip('"').split(".")[0] for p in listed} == {"umpjax"}
    assert not os.path.exists(os.path.join(ROOT, "configs"))  # in the package: umpjax/configs


def test_shipped_configs_and_policies_are_found_by_name(tmp_path, monkeypatch):
    from umpjax.evaluation import plans
    from umpjax.evaluation.params import EvalParams

    monkeypatch.chdir(tmp_path)  # no checkout here
    shipped = os.path.join(ROOT, "umpjax", "configs", "il_rl.py")
    for given in ("il_rl.py", "configs/il_rl.py", os.path.join(ROOT, "configs", "il_rl.py")):
        assert os.path.samefile(configs.resolve(given), shipped), given
    (tmp_path / "il_rl.py").write_text("")  # a file of one's own comes first
    assert configs.resolve("il_rl.py") == "il_rl.py"
    assert configs.resolve("other/il_rl.py") == "other/il_rl.py"  # not a configs folder
    assert configs.names() == ["evaluate.py", "il.py", "il_rl.py"]
    assert pretrained.resolve("edge") == pretrained.path("edge")
    assert pretrained.resolve("runs/edge") == "runs/edge" and pretrained.resolve("") == ""
    (tmp_path / "edge").mkdir()  # a directory of that name comes first
    assert pretrained.resolve("edge") == "edge"
    monkeypatch.chdir(ROOT)
    plan = plans.make_plan(EvalParams(policies=("capt", "gnn_apg"), checkpoint="edge"))
    assert plan.checkpoint == os.path.realpath(pretrained.path("edge"))


def test_python_m_runs_the_commands_and_umpjax_commands_is_not_one(tmp_path):
    commands = [["umpjax.train", "--help"], ["umpjax.evaluate", "--help"], ["umpjax.commands"]]
    runs = [
        subprocess.Popen(
            [sys.executable, "-m", *c], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        for c in commands
    ]
    (train, _), (evaluate, _), (_, error) = (run.communicate(timeout=300) for run in runs)
    assert [run.returncode for run in runs] == [0, 0, 1]
    assert b"--config=il_rl.py[:VARIANT]" in train and b"il_rl.py:edge" in train
    assert b"--config=evaluate.py[:VARIANT]" in evaluate and b"--import" in evaluate
    assert error.decode().startswith("error: umpjax.commands is not a command; run python -m")


def test_every_dependency_has_a_tested_upper_bound_and_an_exact_version():
    with open(os.path.join(ROOT, "constraints.txt"), encoding="utf-8") as f:
        pinned = {
            re.split("==", line)[0].lower().replace("_", "-")
            for line in f
            if line.strip() and not line.startswith("#")
        }
    block = re.search(r"^dependencies = \[(.*?)\]", _pyproject(), re.M | re.S).group(1)
    for requirement in re.findall(r'"([^"]+)"', block):
        name = re.match(r"[A-Za-z0-9_.-]+", requirement).group(0).lower().replace("_", "-")
        assert "<" in requirement and ">=" in requirement, requirement
        assert name in pinned, f"{name} is not in constraints.txt"
    assert "umpjax" not in pinned


def test_the_shipped_policy_is_found_by_name():
    assert pretrained.names() == sorted(pretrained.names()) and "cpu" in pretrained.names()
    assert os.path.samefile(pretrained.path("cpu"), os.path.join(ROOT, "pretrained", "cpu"))
    with pytest.raises(FileNotFoundError, match=r"pretrained='gpu': no such shipped policy"):
        pretrained.path("gpu")


@pytest.mark.slow
def test_a_built_wheel_has_the_console_scripts_and_the_shipped_policy(tmp_path):
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "-w", tmp_path / "dist", ROOT], check=True)
    (wheel,) = (tmp_path / "dist").iterdir()
    with zipfile.ZipFile(wheel) as archive:  # PEP 561's marker; PEP 639's license fields
        files = archive.namelist()
        metadata = archive.read(f"umpjax-{umpjax.__version__}.dist-info/METADATA").decode()
    assert "umpjax/py.typed" in files
    assert "License-Expression: MIT\n" in metadata and "License-File: LICENSE\n" in metadata
    assert {name.split("/")[0] for name in files} == {
        "umpjax",
        f"umpjax-{umpjax.__version__}.dist-info",
    }
    assert "umpjax/configs/il_rl.py" in files and "umpjax/_shipped/edge/config.json" in files
    target = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", target, wheel], check=True)
    env = os.environ | {"PYTHONPATH": str(target)}
    check = (
        "import umpjax, umpjax.storage.pretrained as p; from umpjax.learning import trained; "
        f"assert umpjax.__file__.startswith({str(target)!r}), umpjax.__file__; "
        "print(trained.load_actor_params(p.path('cpu'), 'apg')[2]['epoch'])"
    )
    commands = [[sys.executable, "-c", check], [target / "bin" / "umpjax-evaluate", "--help"]]
    runs = [
        subprocess.Popen(c, cwd=tmp_path, env=env, stdout=subprocess.PIPE, text=True)
        for c in commands
    ]
    (loaded, _), (usage, _) = (run.communicate(timeout=300) for run in runs)
    assert runs[0].returncode == 0 and loaded.strip() == "200"
    assert "num_sims = 50" in usage and "--workdir" in usage
    for name in ("train", "report", "export"):  # the same frame (tests/test_confighelp.py)
        with open(target / "bin" / f"umpjax-{name}", encoding="utf-8") as f:
            assert f"from umpjax.commands import {name}" in f.read()
