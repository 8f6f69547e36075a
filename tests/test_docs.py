"""The design is written down in the repository: every reference to docs/design.md names a
section that exists there, and nothing cites the old out-of-tree specification."""

import contextlib
import importlib
import importlib.util
import io
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DESIGN = os.path.join(ROOT, "docs", "design.md")
SOURCES = ("umpjax", "tests", "benchmarks", "docs", "examples")
TOP_LEVEL = ("README.md", "train.py", "evaluate.py", "Makefile", "pyproject.toml")
OLD_SPEC = re.compile(r"\b" + "SP" + r"EC\b")  # split so that this file does not match itself
# "docs/design.md §3", "design.md §3, §4", "design.md §9 and §10", "design.md#observation"
SECTION_LIST = re.compile(r"design\.md((?:\s*(?:,|and)?\s*§\s*\d+)+)")
ANCHOR = re.compile(r"design\.md#([A-Za-z0-9_-]+)")


def _files():
    paths = [os.path.join(ROOT, name) for name in TOP_LEVEL]
    for folder in SOURCES:
        for dirpath, _, names in os.walk(os.path.join(ROOT, folder)):
            paths += [os.path.join(dirpath, n) for n in names if n.endswith((".py", ".md"))]
    return [p for p in paths if os.path.isfile(p)]


def _read(path):
    with open(path, encoding="utf-8") as f:
        return f.read()


def _design():
    text = _read(DESIGN)
    numbers = {int(n) for n in re.findall(r"^#{1,6}\s+(\d+)\.\s", text, flags=re.M)}
    anchors = set(re.findall(r'<a id="([^"]+)"></a>', text))
    return text, numbers, anchors


def _references(text):
    numbers = [
        int(n) for group in SECTION_LIST.findall(text) for n in re.findall(r"§\s*(\d+)", group)
    ]
    return numbers, ANCHOR.findall(text)


def test_design_sections_are_numbered_in_order_and_each_has_an_anchor():
    text, numbers, anchors = _design()
    assert sorted(numbers) == list(range(1, len(numbers) + 1)), sorted(numbers)
    headings = re.findall(r'<a id="([^"]+)"></a>\n\n#{1,6}\s+(\d+)\.\s', text)
    assert len(headings) == len(numbers), "every numbered section needs an <a id> anchor"
    assert len(anchors) == len(numbers)


def test_nothing_cites_the_old_out_of_tree_specification():
    cites = [
        f"{os.path.relpath(path, ROOT)}:{i + 1}"
        for path in _files()
        for i, line in enumerate(_read(path).splitlines())
        if OLD_SPEC.search(line)
    ]
    assert not cites, f"cite docs/design.md instead, at {', '.join(cites)}"


def test_every_reference_to_docs_design_md_names_a_section_that_exists():
    _, numbers, anchors = _design()
    broken = []
    for path in _files():
        text = _read(path)
        cited, linked = _references(text)
        if path == DESIGN:  # its own cross-references: "§9", "(#observation)"
            cited = [int(n) for n in re.findall(r"§(\d+)", text)]
            linked = re.findall(r"\]\(#([A-Za-z0-9_-]+)\)", text)
        broken += [f"{os.path.relpath(path, ROOT)}: §{n}" for n in sorted(set(cited) - numbers)]
        broken += [f"{os.path.relpath(path, ROOT)}: #{a}" for a in sorted(set(linked) - anchors)]
    assert not broken, f"no such section in docs/design.md: {'; '.join(broken)}"


# --------------------------------------------------------------------------- the front door

README = os.path.join(ROOT, "README.md")
EXPERIMENTS = os.path.join(ROOT, "docs", "experiments.md")
API = os.path.join(ROOT, "docs", "api.md")
# The docs' examples read it to run fewer simulations than they show.
DOC_SIMS = {"UMPJAX_DOC_SIMS": "2"}


def _blocks(path, language):
    return re.findall(rf"```{language}\n(.*?)```", _read(path), flags=re.S)


def _command_lines(path):
    """The shell blocks' commands, continuation lines joined, comments dropped."""
    lines = []
    for block in _blocks(path, "bash"):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0].split(" # ")[0].strip()
            if line and not line.startswith("#"):
                lines += [command.strip() for command in line.split("&&")]
    return lines


def test_the_readme_is_a_front_door_of_at_most_250_lines():
    text = _read(README)
    assert len(text.splitlines()) <= 250
    # The quickstart is on the first screen: the shipped policy against the baselines.
    first_screen = "\n".join(text.splitlines()[:45])
    joined = " ".join(first_screen.replace("\\\n", " ").split())
    assert "--config.checkpoint=pretrained/edge --config.reference=capt" in joined
    assert "lsap,capt,gnn_apg,hop0,hop1" in first_screen


def _slug(heading):
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def test_every_relative_link_of_the_docs_resolves():
    broken = []
    for path in (README, EXPERIMENTS, API, DESIGN):
        for target in re.findall(r"\]\(([^)\s]+)\)", _read(path)):
            if re.match(r"[a-z]+://", target):
                continue
            file, _, anchor = target.partition("#")
            resolved = os.path.normpath(os.path.join(os.path.dirname(path), file)) if file else path
            if not os.path.exists(resolved):
                broken.append(f"{os.path.relpath(path, ROOT)}: {target}")
            elif anchor and resolved.endswith(".md"):
                text = _read(resolved)
                anchors = set(re.findall(r'<a id="([^"]+)"></a>', text))
                anchors |= {_slug(h) for h in re.findall(r"^#+ (.*)$", text, flags=re.M)}
                if anchor not in anchors:
                    broken.append(f"{os.path.relpath(path, ROOT)}: {target}")
    assert not broken, broken


def test_the_module_map_lists_every_module():
    text, _, _ = _design()
    section = text[text.index("## 2. Module map") : text.index('<a id="world"></a>')]
    missing = []
    for dirpath, _, names in os.walk(os.path.join(ROOT, "umpjax")):
        for name in names:
            module = os.path.relpath(os.path.join(dirpath, name), ROOT)
            if name.endswith(".py") and name != "__init__.py" and f"`{module}`" not in section:
                missing.append(module)
    assert not missing, f"docs/design.md §2 does not list {', '.join(sorted(missing))}"


def _overrides(line):
    """{'il.epochs': '20', ...} of a command line's --config.<field>=value flags."""
    return dict(re.findall(r"--config\.([\w.]+)=(\S+)", line))


def _apply(config, overrides):
    for name, value in overrides.items():
        *blocks, field = name.split(".")
        target = config
        for block in blocks:
            target = target[block]
        assert field in target, f"--config.{name}: no such field"
        default = target[field]
        if isinstance(default, bool):
            value = value == "True"
        elif isinstance(default, (int, float)):
            value = type(default)(float(value)) if isinstance(default, int) else float(value)
        target[field] = value
    return config


def _config_file(line, default):
    match = re.search(r"--config=configs/(\w+)\.py(?::(\w+))?", line)
    module, variant = (match.group(1), match.group(2)) if match else (default, None)
    return importlib.import_module(f"umpjax.configs.{module}").get_config(variant)


def test_the_readmes_command_lines_name_configs_fields_and_targets_that_exist():
    from umpjax.evaluation import plans
    from umpjax.evaluation.params import EvalParams
    from umpjax.learning import hparams

    commands = _command_lines(README)
    assert commands
    for line in commands:
        if "train.py" in line and "--help" not in line:
            config = _apply(_config_file(line, "il_rl"), _overrides(line))
            hparams.TrainingParams.from_config(config)  # every value valid
        elif "evaluate.py" in line and "--help" not in line:
            config = _apply(_config_file(line, "evaluate"), _overrides(line))
            if config.checkpoint:  # a workdir of the repository, or one of a training to run
                config.checkpoint = os.path.join(ROOT, config.checkpoint)
            if os.path.isdir(config.checkpoint) or not config.checkpoint:
                plans.make_plan(EvalParams.from_config(config))
        elif line.startswith("make "):
            run = subprocess.run(["make", "-n", *line.split()[1:]], cwd=ROOT, capture_output=True)
            assert run.returncode == 0, (line, run.stderr)
        elif line.startswith("python -m "):
            assert importlib.util.find_spec(line.split()[2]), line


def _run_python_blocks(path, tmp_path, monkeypatch):
    """Every python block of `path`, in order, in one namespace, run in tmp_path."""
    monkeypatch.chdir(tmp_path)
    for name, value in DOC_SIMS.items():
        monkeypatch.setenv(name, value)
    namespace = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for block in _blocks(path, "python"):
            exec(compile(block, path, "exec"), namespace)
    return out.getvalue(), namespace


@pytest.mark.slow
def test_the_readmes_python_block_runs_and_prints_what_it_says(tmp_path, monkeypatch):
    printed, _ = _run_python_blocks(README, tmp_path, monkeypatch)
    shape, coverage = printed.splitlines()
    assert shape == "(2, 201, 200, 2)"
    assert 0.70 < float(coverage) < 0.92  # 0.818 with 8 simulations


@pytest.mark.slow
def test_the_api_examples_run(tmp_path, monkeypatch, restored_registries):
    printed, namespace = _run_python_blocks(API, tmp_path, monkeypatch)
    assert [r["policy"] for r in namespace["results"]["rows"]] == ["capt", "gnn_apg"] * 2
    # Extend umpjax: the baseline on both layouts, paired with CAPT, with the metric
    mine = [(r["policy"], r["scenario"]) for r in namespace["mine"]["rows"]]
    assert mine == [(p, s) for s in ("uniform", "halves") for p in ("capt", "nearest_goal")]
    assert "nearest_goal halves" in printed and "vs CAPT), worst gap" in printed
    assert "['shrink'] GNN (shrink)" in printed
    assert "Actor 200 200" in printed and "random: c(T) = 0.10, done True" in printed
    assert "il,apg ['il', 'apg'] 50" in printed and "apg 200 epochs; last: 0.755" in printed
    assert os.path.getsize(tmp_path / "runs" / "api-rollout.gif") > 0


@pytest.mark.slow
def test_the_quickstart_runs_as_written_with_fewer_simulations(tmp_path):
    (line,) = [c for c in _command_lines(README) if "runs/quickstart" in c]
    args = line.split()[1:] + ["--config.num_sims=2", "--config.gif=False"]
    args = [f"--workdir={tmp_path}" if a.startswith("--workdir") else a for a in args]
    run = subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stderr
    table = run.stdout[run.stdout.index("| policy |") :]
    rows = [line.split(" | ")[0].lstrip("| ") for line in table.splitlines()[2:] if line[:1] == "|"]
    assert rows == ["lsap", "capt", "gnn_apg", "hop0", "hop1"], table
