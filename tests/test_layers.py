"""The package's house rules, read from its source: layers import only downward, no import hides inside a
function, no private name crosses modules, and every module stays small with a short docstring."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ekfslam_edu"
# bottom first; a module may import from its own layer or any layer before it
LAYERS = ["util", "models", "filter", "association", "vision", "datasets", "evaluation", "smoothing", "runs", "course",
          "exercises", "instructor"]
MAX_LINES = 400
MAX_DOCSTRING_LINES = 25


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        yield ".".join(("ekfslam_edu", *rel.with_suffix("").parts)).removesuffix(".__init__"), path


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def _imports(tree):
    """(node, imported module, imported names) for every import of the package."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("ekfslam_edu"):
            yield node, node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("ekfslam_edu"):
                    yield node, a.name, []


MODULES = list(_modules())


@functools.cache
def _tree(path: Path) -> ast.Module:
    """The module's syntax tree, parsed once for all the tests below (none of them changes it)."""
    return ast.parse(path.read_text(encoding="utf-8"))


def _targets(module, names):
    """The modules an import reaches: ``from ekfslam_edu.models import motion`` reaches ``…models.motion``."""
    known = {m for m, _ in MODULES}
    return [f"{module}.{n}" if f"{module}.{n}" in known else module for n in names] or [module]


@pytest.mark.parametrize("module, path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_run_downward_and_at_module_level(module, path):
    tree = _tree(path)
    own = _layer(module)
    toplevel = {id(n) for n in tree.body}
    for node, target, names in _imports(tree):
        assert id(node) in toplevel, (
            f"{module} line {node.lineno}: imports {target} inside a function (an import cycle hidden?)")
        if own is None:
            continue
        for reached in _targets(target, names):
            layer = _layer(reached)
            assert layer is None or layer <= own, (
                f"{module} ({LAYERS[own]}) imports {reached} ({LAYERS[layer]}), a layer above it")
        for name in names:
            assert not name.startswith("_"), f"{module} line {node.lineno}: imports the private name {name}"


def test_no_import_cycle():
    graph = {}
    for module, path in MODULES:
        tree = _tree(path)
        graph[module] = {t for _, target, names in _imports(tree) for t in _targets(target, names)
                         if t != module and not module.startswith(t + ".")}
    state = {}

    def visit(m, stack):
        state[m] = "open"
        for n in graph.get(m, ()):
            if state.get(n) == "open":
                raise AssertionError("import cycle: " + " → ".join([*stack[stack.index(n):], n]))
            if n not in state:
                visit(n, [*stack, n])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [m])


@pytest.mark.parametrize("module, path", MODULES, ids=[m for m, _ in MODULES])
def test_module_is_small_with_a_short_docstring(module, path):
    text = path.read_text(encoding="utf-8")
    assert text.count("\n") <= MAX_LINES, f"{module}: {text.count(chr(10))} lines (at most {MAX_LINES})"
    doc = ast.get_docstring(_tree(path), clean=False) or ""
    assert doc.count("\n") + 1 <= MAX_DOCSTRING_LINES, f"{module}: docstring of {doc.count(chr(10)) + 1} lines"


def test_no_private_attribute_of_another_object():
    """No module reaches a private name of another of the package's modules (``module._x``)."""
    for module, path in MODULES:
        tree = _tree(path)
        imported = {a.asname or a.name for n, _, _ in _imports(tree) for a in n.names}   # the package's own
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and isinstance(node.value, ast.Name) and node.value.id in imported):
                raise AssertionError(f"{module} line {node.lineno}: {node.value.id}.{node.attr} is another "
                                     "module's private name")
