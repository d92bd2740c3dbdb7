"""The learner's side of grading, run inside the sandbox: ``python -m ekfslam_edu.instructor.sandbox_worker
NOTEBOOK NAMES_JSON RFD WFD LIMITS_JSON [all]`` with the wire on file descriptors RFD (in) and WFD (out).

It runs the notebook's code cells in one IPython shell, in order, up to the last cell defining one of the
names: only those that cell and the names need (:mod:`~ekfslam_edu.instructor.needed_cells`; every one with a
sixth argument ``all``). Errors do not stop it (a cell that fails is the learner's); then it sends ``{"ready": {name: value or
["missing", why]}}`` and serves the grader's calls until the grader closes the wire. Whatever this process
does, it can only answer with plain data: the verdict is made outside (:mod:`ekfslam_edu.instructor.grade_notebook`).
"""

from __future__ import annotations

import json
import re
import sys

from IPython.core.interactiveshell import InteractiveShell

from ekfslam_edu.instructor import needed_cells, sandbox, wire


class Shell(InteractiveShell):
    """IPython without a front end: ``%matplotlib`` is a no-op (the backend is Agg)."""

    def enable_gui(self, gui=None):
        return None


def notebook_cells(path: str) -> list[str]:
    with open(path, encoding="utf-8") as f:
        nb = json.load(f)
    return ["".join(c.get("source", "")) if isinstance(c.get("source"), list) else str(c.get("source", ""))
            for c in nb.get("cells", []) if isinstance(c, dict) and c.get("cell_type") == "code"]


def defining_cells(cells: list[str], names: list[str]) -> list[int]:
    """The indices of the code cells that define (``def``/``class`` at the cell's top level) one of ``names``."""
    return [k for k, src in enumerate(cells)
            if any(re.search(rf"^(?:async\s+)?(?:def|class)\s+{re.escape(n)}\b", src, re.M) for n in names)]


def run(path: str, names: list[str], every_cell: bool = False) -> dict:
    cells = notebook_cells(path)
    defining = defining_cells(cells, names)
    last = max(defining) if defining else -1
    run_these = range(last + 1)
    if not every_cell and last >= 0:
        try:
            run_these = needed_cells.needed(cells, last, names)
        except Exception:  # noqa: BLE001 - an analysis that fails on this notebook runs every cell
            pass
    shell = Shell.instance()
    shell.register_magic_function(lambda line: None, "line", "matplotlib")    # Agg already; no GUI here
    errors = {}
    for k in run_these:
        src = cells[k]
        result = shell.run_cell(src, store_history=False, silent=True)
        if result.error_in_exec is not None or result.error_before_exec is not None:
            exc = result.error_in_exec or result.error_before_exec
            errors[k] = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
    ready = {}
    for n in names:
        if n in shell.user_ns:
            ready[n] = shell.user_ns[n]
        else:
            cell = next((k for k in defining if re.search(rf"^(?:def|class)\s+{re.escape(n)}\b", cells[k], re.M)), None)
            why = f"cell {cell} raised {errors[cell]}" if cell in errors else ""
            ready[n] = ["missing", why]
    return ready


def main(argv) -> int:
    sandbox.set_limits(json.loads(argv[4]))              # before any learner code
    endpoint = wire.Endpoint(int(argv[2]), int(argv[3]), trusted=False)
    try:
        ready = run(argv[0], json.loads(argv[1]), every_cell=argv[5:6] == ["all"])
    except BaseException as exc:  # the notebook could not even be read: say so, as data
        endpoint.send({"failed": f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"})
        return 1
    endpoint.send({"ready": endpoint.encode(ready)})
    while True:
        try:
            message = endpoint.receive()
        except wire.WireError:
            return 0
        endpoint.serve_one(message)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
