"""The design is written down in the repository: every reference to docs/design.md names a
section that exists there, and nothing cites the old out-of-tree specification."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DESIGN = os.path.join(ROOT, "docs", "design.md")
SOURCES = ("umpjax", "configs", "tests", "benchmarks", "docs")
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
