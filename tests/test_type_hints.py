"""Every public function of the library's core (``models``, ``filter``, ``association``, ``runs``) annotates its
arguments and its return value, and the annotations resolve (issue 23: the spec and its callers are typed)."""

from __future__ import annotations

import ast
import importlib
import inspect
import typing
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ekfslam_edu"
CORE = ("models", "filter", "association", "runs")


def _public_functions():
    """``(module, qualified name, node)`` of every public function and public class's public method (and
    ``__init__``) at a module's top level."""
    for layer in CORE:
        for path in sorted((PACKAGE / layer).glob("*.py")):
            module = f"ekfslam_edu.{layer}.{path.stem}".removesuffix(".__init__")
            for node in ast.parse(path.read_text(encoding="utf-8")).body:
                if isinstance(node, ast.FunctionDef) and not node.name.startswith("_"):
                    yield module, node.name, node
                elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                    for f in node.body:
                        if isinstance(f, ast.FunctionDef) and (not f.name.startswith("_") or f.name == "__init__"):
                            yield module, f"{node.name}.{f.name}", f


FUNCTIONS = list(_public_functions())


def _unannotated(node: ast.FunctionDef) -> list[str]:
    a = node.args
    args = [x for x in (*a.posonlyargs, *a.args, *a.kwonlyargs) if x.arg not in ("self", "cls")]
    args += [x for x in (a.vararg, a.kwarg) if x is not None]
    missing = [x.arg for x in args if x.annotation is None]
    if node.returns is None and node.name != "__init__":
        missing.append("return")
    return missing


def test_the_core_has_public_functions_to_check():
    assert len(FUNCTIONS) > 200


MODULES = sorted({m for m, _, _ in FUNCTIONS})


@pytest.mark.parametrize("module", MODULES)
def test_every_public_function_of_the_core_is_annotated(module):
    missing = [f"{name} (line {node.lineno}): {_unannotated(node)}" for m, name, node in FUNCTIONS
               if m == module and _unannotated(node)]
    assert not missing, f"{module}: public functions without annotations: {missing}"


@pytest.mark.parametrize("module", MODULES)
def test_the_annotations_resolve(module):
    mod = importlib.import_module(module)
    for m, name, _ in FUNCTIONS:
        if m != module:
            continue
        obj = mod
        for part in name.split("."):
            obj = inspect.getattr_static(obj, part)
        if isinstance(obj, property):
            obj = obj.fget
        obj = obj.__func__ if isinstance(obj, (classmethod, staticmethod)) else obj
        typing.get_type_hints(obj, globalns=vars(mod))      # a name that does not resolve raises NameError
