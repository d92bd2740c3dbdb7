"""Grade one learner: each exercise in a sandbox, each verdict made here, on plain data.

``python -m ekfslam_edu.instructor.grade_notebook SPEC.json RESULT.json`` is what ``grade`` runs once per
learner (see :mod:`ekfslam_edu.instructor.grade`). The exercises are found in the instructor notebook
(:func:`find_exercises`: a function whose body holds a solution block, and the ``chNN_….check_…(name)``
call in the same cell). For each exercise a sandbox (:mod:`ekfslam_edu.instructor.sandbox`) gets its own
copy of the learner's folder and a copy of the package without that exercise's answers, and runs, of the
notebook's code cells up to the one defining the function, those that cell needs
(:mod:`~ekfslam_edu.instructor.needed_cells`; ``spec["cells"] = "all"``: every one); a function still the
stub is not run. Under ``namespaces`` these sandboxes are forked, one at a time, from one
:class:`~ekfslam_edu.instructor.sandbox.Zygote` per learner (numpy, IPython, matplotlib imported once). The
check runs in this process, where no learner code runs: its hidden cases (the checks' seeds salted with
``--seed``) go to the learner's function over the wire and plain data comes back
(:mod:`ekfslam_edu.instructor.wire`). Printed ``✓`` lines in the notebook count for nothing.

Each exercise gets one status: ``passed``, ``not solved``, ``wrong``, ``error`` or ``timeout``, and a one-line
``detail``; a missing, linked, conflicted or non-JSON notebook gets its own.
"""

from __future__ import annotations

import ast
import contextlib
import importlib
import io
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:                   # the instructor's tools (requirements-test.txt), not in the learners' stack
    from IPython.core.inputtransformer2 import TransformerManager
    MISSING = None
except ImportError as exc:  # pragma: no cover - only in a learners' environment; `grade` says so in one line
    MISSING = exc

from ekfslam_edu.instructor import sandbox, student_edition, wire

CHECK_CALL = re.compile(r"\b(ch\d\d\w*)\.(check_\w+)\(\s*(\w+)\s*[,)]")
TOP = re.compile(r"^(?:async\s+)?(?:def|class)\s+(\w+)\b")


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


def check_one(func, module: str, check: str, endpoint, timeout: float) -> tuple[str, str]:
    """Run ``ekfslam_edu.exercises.<module>.<check>(func)`` here, ``func`` living in the sandbox behind
    ``endpoint``; return ``(status, detail)``. Each answer must come within ``timeout`` seconds."""
    try:
        check_fn = getattr(importlib.import_module(f"ekfslam_edu.exercises.{module}"), check)
    except (ImportError, AttributeError):
        return "error", f"no check ekfslam_edu.exercises.{module}.{check} in this version of the package"
    failed = importlib.import_module("ekfslam_edu.exercises").ExerciseFailed
    printed = io.StringIO()
    endpoint.deadline = time.monotonic() + timeout
    try:
        with contextlib.redirect_stdout(printed):
            result = check_fn(func)
    except wire.WireTimeout:
        return "timeout", f"the check did not finish within {timeout:g} s"
    except wire.WireError as exc:
        return "error", f"the learner's code broke off: {exc}"
    except failed as exc:
        return "wrong", " ".join(str(exc).split())
    except Exception as exc:
        return "error", f"the check raised {type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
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


CONFLICT = re.compile(r"^(<{7}|>{7}|={7})( |$)", re.M)
LIMITS = {"memory": 4 * 2**30, "output": 64 * 2**20, "processes": 64}


def read_learner_notebook(path: Path):
    """``(notebook dict or None, status, detail)``: missing, a link, conflicted, not JSON each say so."""
    if path.is_symlink():
        return None, "error", f"{path.name} is a symbolic link; hand in the notebook itself"
    if not path.exists():
        return None, "not solved", f"{path.name} is not in the learner's folder"
    if not path.is_file():
        return None, "error", f"{path.name} is not a file"
    try:
        text = path.read_bytes()[:200 * 2**20].decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        return None, "error", f"{path.name}: not a notebook ({type(exc).__name__})"
    if CONFLICT.search(text):
        return None, "error", f"{path.name} holds git merge-conflict markers (<<<<<<<): resolve them (nbdime) first"
    try:
        nb = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        return None, "error", f"{path.name}: not a notebook (invalid JSON: {' '.join(str(exc).split())[:120]})"
    if not isinstance(nb, dict) or not isinstance(nb.get("cells"), list):
        return None, "error", f"{path.name}: not a notebook (no list of cells)"
    return nb, "ok", ""


def copy_learner(folder: Path, dest: Path, limit: int = 200 * 2**20) -> None:
    """The learner's regular files of ``folder`` into ``dest`` (links and special files left out)."""
    dest.mkdir()
    total = 0
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if p.is_symlink() or any(part.startswith(".git") for part in rel.parts):
            continue
        if p.is_dir():
            (dest / rel).mkdir(parents=True, exist_ok=True)
        elif p.is_file() and total + p.stat().st_size <= limit:
            total += p.stat().st_size
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(p, dest / rel)


def grade_exercise(e: dict, folder: Path, notebook: str, spec: dict, scratch: Path,
                   zygote: sandbox.Zygote | None = None) -> tuple[str, str]:
    """One exercise in a sandbox of its own: its own copy of the learner's folder, the package without the
    exercise's answers; the check runs here on the plain data that comes back. With ``zygote``
    (:class:`~ekfslam_edu.instructor.sandbox.Zygote`) the sandbox is forked from the learner's, else started."""
    timeout = spec["timeout"]
    here = zygote.folder() if zygote is not None else scratch
    copy_learner(folder, here / "learner")
    package = sandbox.package_copy(here / "pkg", e["exercise"], link=sandbox.read_only_copy(spec["isolation"]))
    limits = {**LIMITS, **spec.get("limits", {}), "cpu": int(spec.get("cpu", 2 * timeout + 10))}
    if zygote is not None:
        proc = None
        try:
            rfd, wfd = zygote.start(here, notebook, [e["function"]], limits, spec.get("cells", "needed"))
        except OSError as exc:
            return "error", f"the notebook could not be run: {' '.join(str(exc).split())[:200]}"
    else:
        proc, rfd, wfd = sandbox.start(spec["isolation"], scratch, package, here / "learner", notebook,
                                       [e["function"]], limits, spec.get("cells", "needed"))
    endpoint = wire.Endpoint(rfd, wfd, trusted=True)
    endpoint.deadline = time.monotonic() + timeout
    timed_out = False
    try:
        message = endpoint.receive()
        if "ready" not in message:
            return "error", f"the notebook could not be run: {str(message.get('failed', 'no answer'))[:200]}"
        ready = endpoint.decode(message["ready"])
        got = ready.get(e["function"]) if isinstance(ready, dict) else None
        if isinstance(got, list) and got[:1] == ["missing"]:
            why = got[1] if len(got) > 1 and got[1] else ""
            return ("error", f"{e['function']} is not defined: {why}") if why else \
                ("not solved", f"{e['function']} is not defined in the notebook")
        with hidden_cases(spec.get("seed")):
            return check_one(got, e["module"], e["check"], endpoint, timeout)
    except wire.WireTimeout:
        timed_out = True
        return "timeout", f"the notebook did not define {e['function']} within {timeout:g} s"
    except wire.WireError as exc:
        return "error", f"the notebook could not be run: {exc}"
    finally:
        for fd in (rfd, wfd):
            os.close(fd)                                # an idle worker ends on its own when the wire closes
        grace = 0.0 if timed_out or endpoint.timed_out else 2.0
        if zygote is not None:
            zygote.end(grace)                           # every process of this exercise gone before the next
            shutil.rmtree(here, ignore_errors=True)
        else:
            sandbox.stop(proc, grace=grace)


def grade_learner(spec: dict) -> list[dict]:
    """Grade one learner: ``spec["notebooks"]`` = ``[{"name", "path", "exercises"}]``; each exercise in its
    own sandbox (:func:`grade_exercise`), forked from one zygote per learner under ``namespaces`` (unless
    ``spec["zygote"]`` is false), each bad notebook its own status."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="grade-learner-") as tmp, contextlib.ExitStack() as stack:
        zygote = None
        for item in spec["notebooks"]:
            path = Path(item["path"])
            nb, status, detail = read_learner_notebook(path)
            names = list(dict.fromkeys(e["function"] for e in item["exercises"]))
            stubs = {n for n in names if nb is not None and _is_stub(nb, n)}
            for e in item["exercises"]:
                if nb is None:
                    got = (status, detail)
                elif e["function"] in stubs:
                    got = ("not solved", f"not solved yet — {e['function']} still raises NotImplementedError")
                else:
                    try:
                        if spec["isolation"] == "namespaces" and spec.get("zygote", True) \
                                and (zygote is None or not zygote.alive()):
                            zygote = sandbox.Zygote(Path(tmp) / f"zygote-{len(rows)}")   # only for a learner
                            stack.callback(zygote.close)                                    # with code to run
                    except OSError as exc:
                        why = " ".join(str(exc).split())[:200]
                        rows.append({"notebook": item["name"], "exercise": e["exercise"], "status": "error",
                                     "detail": f"the sandbox could not be started: {why}"})
                        continue
                    try:
                        with tempfile.TemporaryDirectory(prefix="grade-") as scratch:
                            got = grade_exercise(e, path.parent, path.name, spec, Path(scratch), zygote)
                    except (OSError, ValueError) as exc:      # an unreadable file of the learner's: this exercise only
                        got = ("error", f"the learner's folder could not be copied: {' '.join(str(exc).split())[:200]}")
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
