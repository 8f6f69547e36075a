"""The package's layers (docs/design.md §2): each subpackage imports only from itself and the
layers below it, the programs directly in umpjax/ from any layer, nothing imports in a cycle,
and the module map of docs/design.md lists every module. Read from the source (ast), so that
a lazy import inside a function counts too. No module is over 450 lines, and no function
over 80 of its own."""

import ast
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.join(ROOT, "umpjax")
# Bottom first; the modules directly in umpjax/ (the programs) sit above them all.
LAYERS = (
    "runtime",
    "solver",
    "sim",
    "policies",
    "storage",
    "learning",
    "reporting",
    "evaluation",
    "configs",
)


def _modules() -> dict[str, str]:
    """Dotted name -> path of every module of the package."""
    found = {}
    for dirpath, _, names in os.walk(PACKAGE):
        for name in names:
            if name.endswith(".py"):
                path = os.path.join(dirpath, name)
                parts = os.path.relpath(path, ROOT)[: -len(".py")].split(os.sep)
                found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


MODULES = _modules()


def _imports(path: str) -> set[str]:
    """The umpjax modules that `path` imports, at its top or inside a function."""
    with open(path, encoding="utf-8") as f:
        tree = ast.parse(f.read())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("umpjax")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("umpjax"):
            for a in node.names:  # `from umpjax.sim import world` imports umpjax.sim.world
                name = f"{node.module}.{a.name}"
                out.add(name if name in MODULES else node.module)
    return out & set(MODULES)


def _layer(module: str) -> int:
    parts = module.split(".")
    return (
        LAYERS.index(parts[1])
        if len(parts) > 2 or parts[1:] and parts[1] in LAYERS
        else len(LAYERS)
    )


GRAPH = {module: _imports(path) for module, path in MODULES.items()}


def test_every_subpackage_is_a_layer():
    packages = {
        m.split(".")[1] for m, p in MODULES.items() if p.endswith("__init__.py") and "." in m
    }
    assert packages == set(LAYERS), "add a new subpackage to LAYERS and to docs/design.md §2"


def test_imports_go_down_the_layers_only():
    upward = [
        f"{module} ({LAYERS[_layer(module)] if _layer(module) < len(LAYERS) else 'program'}) "
        f"imports {imported}"
        for module, imports in sorted(GRAPH.items())
        for imported in sorted(imports)
        if _layer(imported) > _layer(module)
    ]
    assert not upward, upward


def test_no_module_imports_itself_through_others():
    done, path = set(), []

    def visit(module):
        if module in path:
            raise AssertionError(f"import cycle: {' -> '.join(path[path.index(module) :])}")
        if module not in done:
            path.append(module)
            for imported in GRAPH[module]:
                visit(imported)
            path.pop()
            done.add(module)

    for module in sorted(GRAPH):
        visit(module)


def test_the_module_map_of_docs_design_md_lists_every_module():
    with open(os.path.join(ROOT, "docs", "design.md"), encoding="utf-8") as f:
        text = f.read()
    section = text[text.index("## 2. Module map") : text.index("## 3.")]
    listed = set(re.findall(r"^\| \**`(umpjax/[a-z0-9_/]*(?:\.py)?)`", section, flags=re.M))
    files = {os.path.relpath(p, ROOT).replace(os.sep, "/") for p in MODULES.values()}
    files = {f.removesuffix("__init__.py") for f in files}  # a package: its folder
    assert not files - listed, f"add to docs/design.md §2: {sorted(files - listed)}"
    assert not listed - files, f"no such module, in docs/design.md §2: {sorted(listed - files)}"


def test_importing_the_report_and_the_export_defines_no_flags():
    """Their flags are defined by their `main`, the command, not by the import."""
    import importlib

    from absl import flags

    from umpjax import export, paper_report

    for module in (paper_report, export):
        importlib.reload(module)  # a flag defined at import would be defined again here
        assert module.__name__ not in flags.FLAGS.flags_by_module_dict(), module.__name__


def _calls_on_import(tree: ast.Module) -> list[ast.Call]:
    """The calls that run when the module is imported: outside its functions and its
    `if __name__ == "__main__":` block."""
    calls = []

    class Visitor(ast.NodeVisitor):
        def visit_FunctionDef(self, node):  # its body runs when called
            pass

        visit_AsyncFunctionDef = visit_Lambda = visit_FunctionDef

        def visit_If(self, node):
            if "__main__" not in ast.unparse(node.test):
                self.generic_visit(node)

        def visit_Call(self, node):
            calls.append(node)
            self.generic_visit(node)

    Visitor().visit(tree)
    return calls


def test_importing_any_module_defines_no_flag():
    """A command defines its flags when it runs (`commands`, `paper_report.main`, `export.main`;
    `cli.run` defines --compile_cache), so that importing a module defines none."""
    defining = re.compile(r"^(DEFINE|define_|mark_flag|declare_key_flag|adopt_module_key_flags)")
    found = []
    for module, path in sorted(MODULES.items()):
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read())
        for call in _calls_on_import(tree):
            name = call.func.attr if isinstance(call.func, ast.Attribute) else ""
            name = call.func.id if isinstance(call.func, ast.Name) else name
            if defining.match(name):
                found.append(f"{module}:{call.lineno}: {ast.unparse(call.func)}")
    assert not found, found


# The longest module and the longest function of the package, in lines (a function's own:
# without the functions and classes nested in it, which count apart).
MODULE_LINES, FUNCTION_LINES = 450, 80
# Modules still over MODULE_LINES, each with its reason.
LONG_MODULES: dict[str, str] = {}


def _own_lines(function: ast.AST) -> int:
    """The lines of `function` less those of the functions and classes nested in it."""

    def nested(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                yield child
            else:
                yield from nested(child)

    span = function.end_lineno - function.lineno + 1
    return span - sum(n.end_lineno - n.lineno + 1 for n in nested(function))


def test_no_module_is_over_450_lines():
    long = {}
    for module, path in sorted(MODULES.items()):
        with open(path, encoding="utf-8") as f:
            count = len(f.read().splitlines())
        if count > MODULE_LINES:
            long[module] = count
    assert set(long) == set(LONG_MODULES), f"over {MODULE_LINES} lines: {long}"


def test_no_function_is_over_80_lines_of_its_own():
    long = []
    for module, path in sorted(MODULES.items()):
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if _own_lines(node) > FUNCTION_LINES:
                    long.append(f"{module}.{node.name}: {_own_lines(node)} lines")
    assert not long, long
