"""Grade one learner's notebook: execute it, take the learner's functions out, check them in a clean process.

``python -m ekfslam_edu.instructor.grade_notebook SPEC.json RESULT.json`` is what ``grade`` runs once per learner
(see :mod:`ekfslam_edu.instructor.grade`). The exercises are found in the instructor notebook
(:func:`find_exercises`: a function whose body holds a solution block, and the ``chNN_….check_…(name)``
call in the same cell). The learner's notebook runs in a Jupyter kernel (nbclient) up to the last cell that
defines one of those functions, under one time limit for the whole notebook; then the kernel pickles the
functions (cloudpickle) and exits (a notebook whose functions are all still the stub is not run). Then this
process, where no learner code ran, installs the reference guards
(:mod:`ekfslam_edu.course.references`), loads the functions and runs the exercise checks on them, with
the checks' random cases drawn from a hidden seed. Printed ``✓`` lines in the notebook count for nothing.

Each exercise gets one status: ``passed``, ``not solved``, ``wrong``, ``error`` or ``timeout``, and a one-line
``detail``.
"""

from __future__ import annotations

import ast
import contextlib
import copy
import importlib
import io
import json
import os
import pickle
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:                   # the instructor's tools (requirements-test.txt), not in the learners' stack
    import cloudpickle
    import nbclient
    import nbformat
    from IPython.core.inputtransformer2 import TransformerManager
    MISSING = None
except ImportError as exc:  # pragma: no cover - only in a learners' environment; `grade` says so in one line
    MISSING = exc

from ekfslam_edu.course import references
from ekfslam_edu.instructor import student_edition

CHECK_CALL = re.compile(r"\b(ch\d\d\w*)\.(check_\w+)\(\s*(\w+)\s*[,)]")
TOP = re.compile(r"^(?:async\s+)?(?:def|class)\s+(\w+)\b")
EXTRACT = '''def __grade_dump(names, path):
    import pickle, cloudpickle
    present = {name: globals()[name] for name in names if name in globals()}
    try:                                   # one pickle: the functions keep sharing what they share (a class
        whole = cloudpickle.dumps(present)  # that calls my_observe calls the my_observe that is checked)
        found = {name: ("ok", "") for name in present}
    except Exception:
        whole, found = None, {}
        for name, obj in present.items():
            try:
                found[name] = ("alone", cloudpickle.dumps(obj))
            except Exception as exc:
                found[name] = ("unpicklable", f"{type(exc).__name__}: {exc}")
    found.update({name: ("missing", "") for name in names if name not in present})
    with open(path, "wb") as f:
        pickle.dump({"whole": whole, "found": found}, f)
__grade_dump(__NAMES__, __PATH__)
'''


class GradeTimeout(BaseException):
    """The check of one exercise ran out of time (a ``BaseException``: the learner's ``except`` lets it by)."""


def _graded_functions(source: str) -> list[str]:
    """The top-level functions and classes of a cell whose body holds a solution block (``my_observe``, or
    ``MyEKFSLAM`` for a solution in one of its methods)."""
    names, current = [], None
    for line in source.split("\n"):
        m = TOP.match(line)
        if m:
            current = m.group(1)
        elif line[:1] not in ("", " ", "\t", "#", ")", "]", "}"):
            current = None                                   # back at top level: not inside a definition
        if student_edition.marker(line) == student_edition.BEGIN and current and current not in names:
            names.append(current)
    return names


def find_exercises(nb: dict) -> list[dict]:
    """``[{"function", "module", "check"}]``: each function a cell asks the learner to write, with its check."""
    found = []
    for cell in nb.get("cells", []):
        if cell.get("cell_type") != "code":
            continue
        source = "".join(cell.get("source", ""))
        graded = _graded_functions(source)
        for module, check, arg in CHECK_CALL.findall(source):
            if arg in graded and not any(e["function"] == arg and e["check"] == check for e in found):
                found.append({"function": arg, "module": module, "check": check})
    return found


def exercise_name(module: str, check: str) -> str:
    """The ``@exercise`` name of ``ekfslam_edu.exercises.<module>.<check>`` (``check`` without ``check_``)."""
    try:
        return getattr(importlib.import_module(f"ekfslam_edu.exercises.{module}"), check).exercise
    except (ImportError, AttributeError):
        return check.removeprefix("check_")


def _defining_cell(nb, name: str):
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code" and re.search(rf"^(?:def|class)\s+{re.escape(name)}\b", "".join(cell.source), re.M):
            return k, cell
    return None, None


def _cell_error(cell) -> str | None:
    for out in cell.get("outputs", []):
        if out.get("output_type") == "error":
            return " ".join(f"{out.get('ename')}: {out.get('evalue')}".split())[:300]
    return None


def execute(path: Path, names: list[str], timeout: float, dump: Path):
    """Run the learner's notebook in a kernel up to the last cell defining one of ``names``, then pickle
    them into ``dump``. Returns ``(executed notebook or None, status, detail)``."""
    try:
        nb = nbformat.read(path, as_version=4)
    except Exception as exc:  # an unreadable file is this learner's error, not the class's
        return None, "error", f"{path.name}: not a notebook ({type(exc).__name__}: {' '.join(str(exc).split())[:200]})"
    cells = [_defining_cell(nb, n)[0] for n in names]
    if all(k is None for k in cells):
        return nb, "ok", ""
    nb.cells = nb.cells[:max(k for k in cells if k is not None) + 1]
    nb.cells.append(nbformat.v4.new_code_cell(EXTRACT.replace("__NAMES__", repr(names)).replace("__PATH__", repr(str(dump)))))
    pristine = copy.deepcopy(nb)
    for attempt in (1, 2):            # a second, fresh kernel: a rare stall of kernel and client is not the learner's
        run = copy.deepcopy(pristine)
        deadline = time.monotonic() + timeout
        client = nbclient.NotebookClient(run, kernel_name="python3", allow_errors=True, startup_timeout=120,
                                         timeout_func=lambda cell, end=deadline: max(1, int(end - time.monotonic()) + 1),
                                         resources={"metadata": {"path": str(path.parent)}})
        try:
            client.execute()
        except nbclient.exceptions.CellTimeoutError:
            if attempt == 2:
                return run, "timeout", f"the notebook did not finish within {timeout:g} s (twice, each in a fresh kernel)"
            continue
        except Exception as exc:  # a dead kernel, a kernel that would not start
            return run, "error", f"the notebook could not be run: {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        return run, "ok", ""


@contextlib.contextmanager
def hidden_cases(seed: int | None):
    """The checks' ``np.random.default_rng(k)`` draws from ``[k, seed]`` instead: cases the learner never saw."""
    if seed is None:
        yield
        return
    original = np.random.default_rng

    def salted(s=None, *args, **kwargs):
        return original([s, seed] if isinstance(s, (int, np.integer)) else s, *args, **kwargs)

    np.random.default_rng = salted
    try:
        yield
    finally:
        np.random.default_rng = original


def _alarm(seconds: float):
    def ring(signum, frame):
        raise GradeTimeout()
    if hasattr(signal, "setitimer"):                       # POSIX; elsewhere the outer process limit holds
        signal.signal(signal.SIGALRM, ring)
        signal.setitimer(signal.ITIMER_REAL, seconds)


def _disarm():
    if hasattr(signal, "setitimer"):
        signal.setitimer(signal.ITIMER_REAL, 0)


def check_one(func, module: str, check: str, timeout: float) -> tuple[str, str]:
    """Run ``ekfslam_edu.exercises.<module>.<check>(func)``; return ``(status, detail)``."""
    try:
        check_fn = getattr(importlib.import_module(f"ekfslam_edu.exercises.{module}"), check)
    except (ImportError, AttributeError):
        return "error", f"no check ekfslam_edu.exercises.{module}.{check} in this version of the package"
    failed = importlib.import_module("ekfslam_edu.exercises").ExerciseFailed
    printed = io.StringIO()
    try:
        _alarm(timeout)
        with contextlib.redirect_stdout(printed):
            result = check_fn(func)
    except GradeTimeout:
        return "timeout", f"the check did not finish within {timeout:g} s"
    except failed as exc:
        return "wrong", " ".join(str(exc).split())
    except Exception as exc:
        return "error", f"the check raised {type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
    finally:
        _disarm()
    lines = [line for line in printed.getvalue().splitlines() if line.startswith(("✓", "not solved yet"))]
    detail = lines[-1] if lines else ""
    return ("passed", detail) if result else ("not solved", detail.split(". When you have written it")[0])


def _is_stub(nb, name: str) -> bool:
    """Whether every definition of function ``name`` in ``nb`` is the student edition's stub (its body only
    raises ``NotImplementedError``) and no cell binds the name otherwise: then it cannot pass, unexecuted."""
    defs = 0
    for cell in nb.get("cells", []):
        if cell.get("cell_type") != "code":
            continue
        try:                                       # IPython's own translation of `%magic` and `!shell` lines
            tree = ast.parse(TransformerManager().transform_cell("".join(cell.get("source", ""))))
        except SyntaxError:
            return False
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.name == name:
                body = [n for n in node.body if not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]
                raises = len(body) == 1 and isinstance(body[0], ast.Raise) and "NotImplementedError" in ast.unparse(body[0])
                if isinstance(node, ast.ClassDef) or not raises:
                    return False
                defs += 1
            elif isinstance(node, ast.Name) and node.id == name and not isinstance(node.ctx, ast.Load):
                return False                                        # `my_observe = …` somewhere
            elif isinstance(node, ast.alias) and name in (node.name, node.asname):
                return False                                        # `from … import … as my_observe`
    return defs > 0


def run_notebook(path: Path, exercises: list[dict], timeout: float, dump: Path):
    """Execute one learner notebook and take its graded functions out: ``(nb, status, detail, found)``."""
    if not path.is_file():
        return None, "not solved", f"{path.name} is not in the learner's folder", {}
    names = list(dict.fromkeys(e["function"] for e in exercises))
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, "error", f"{path.name}: not a notebook ({' '.join(str(exc).split())[:200]})", {}
    if isinstance(raw, dict) and all(_is_stub(raw, n) for n in names):      # the unchanged stubs: nothing to run
        return None, "ok", "", {"whole": None, "found": {n: ("stub", "") for n in names}}
    nb, status, detail = execute(path, names, timeout, dump)
    found = pickle.loads(dump.read_bytes()) if status == "ok" and dump.is_file() else {"whole": None, "found": {}}
    return nb, status, detail, found


def _load(dumped: dict) -> dict:
    """The learner's objects of one notebook, loaded together when they were pickled together."""
    loaded = {}
    if dumped.get("whole") is not None:
        try:
            loaded = {n: ("ok", obj) for n, obj in cloudpickle.loads(dumped["whole"]).items()}
        except Exception as exc:
            loaded = {n: ("unloadable", f"{type(exc).__name__}: {exc}") for n in dumped["found"]}
    for name, (kind, payload) in dumped["found"].items():
        if kind == "alone":
            try:
                loaded[name] = ("ok", cloudpickle.loads(payload))
            except Exception as exc:
                loaded[name] = ("unloadable", f"{type(exc).__name__}: {exc}")
        elif name not in loaded:
            loaded[name] = (kind, payload)
    return loaded


def _grade(e, found, nb, timeout) -> tuple[str, str]:
    kind, payload = found.get(e["function"], ("missing", ""))
    if kind == "stub":
        return "not solved", f"not solved yet — {e['function']} still raises NotImplementedError"
    if kind == "unpicklable":
        return "error", f"{e['function']} could not be taken out of the notebook: {payload}"
    if kind == "unloadable":
        return "error", f"{e['function']} could not be loaded: {payload}"
    if kind == "ok":
        return check_one(payload, e["module"], e["check"], timeout)
    k, cell = _defining_cell(nb, e["function"])
    error = _cell_error(cell) if cell is not None else None
    if error:
        return "error", f"{e['function']} is not defined: cell {k} raised {error}"
    return "not solved", f"{e['function']} is not defined in the notebook"


def grade_learner(spec: dict) -> list[dict]:
    """Grade one learner: ``spec["notebooks"]`` = ``[{"name", "path", "exercises"}]``. Every notebook is run
    first (each in its own kernel); then the guards go in and all functions are checked here."""
    timeout, runs = spec["timeout"], []
    with tempfile.TemporaryDirectory(prefix="grade-") as tmp:
        for k, item in enumerate(spec["notebooks"]):
            runs.append(run_notebook(Path(item["path"]), item["exercises"], timeout, Path(tmp) / f"{k}.pickle"))
    references.install_guards()                 # before loading: the references they name resolve to guards
    rows = []
    with hidden_cases(spec.get("seed")):
        for item, (nb, status, detail, dumped) in zip(spec["notebooks"], runs, strict=True):
            found = _load(dumped)
            for e in item["exercises"]:
                got = (status, detail) if status != "ok" else _grade(e, found, nb, timeout)
                rows.append({"notebook": item["name"], "exercise": e["exercise"], "status": got[0], "detail": got[1]})
    return rows


def main(argv=None) -> int:
    spec_path, out_path = (argv if argv is not None else sys.argv[1:])[:2]
    spec = json.loads(Path(spec_path).read_text(encoding="utf-8"))
    os.environ.setdefault("MPLBACKEND", "Agg")
    rows = grade_learner(spec)
    Path(out_path).write_text(json.dumps(rows, ensure_ascii=False), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
