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


def test_pyproject_lists_every_package_of_the_tree():
    listed = set(re.search(r"^packages = \[(.*)\]", _pyproject(), re.M).group(1).split(", "))
    found = setuptools.find_packages(ROOT, include=["umpjax*", "configs*"])
    assert {f'"{p}"' for p in found} | {'"umpjax._shipped"'} == listed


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
        assert "umpjax/py.typed" in archive.namelist()
        metadata = archive.read(f"umpjax-{umpjax.__version__}.dist-info/METADATA").decode()
    assert "License-Expression: MIT\n" in metadata and "License-File: LICENSE\n" in metadata
    target = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", target, wheel], check=True)
    env = os.environ | {"PYTHONPATH": str(target)}
    check = (
        "import umpjax, umpjax.storage.pretrained as p; from umpjax.storage import trained; "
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
