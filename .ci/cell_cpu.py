"""The CPU time each notebook cell takes: execute notebooks and report every cell over a threshold.

    python .ci/cell_cpu.py                                  # the whole series, notebooks/NN_*.ipynb
    python .ci/cell_cpu.py notebooks/08_real_robot_data.ipynb --threshold 3 --show 2

Each notebook runs top to bottom in a fresh kernel (nbclient, started in the notebook's folder, as nbval
does); nothing is written back. A cell's time is the CPU time (user + sys) of the kernel process and all its
descendants, read with psutil just before the cell is sent and just after its reply and outputs are in: CPU,
not wall time, so another job on the machine changes it little. One line per cell at or above ``--show``
seconds (default: the threshold), ``notebook cell# seconds first-line``, where ``cell#`` counts every cell
from 0 (markdown included, as the issues do); then one total line per notebook. Exit status 1 when a cell
exceeds ``--threshold`` (default 3 s, issue 26's budget) or a notebook fails, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tree_cpu(pid: int) -> float:
    """User + sys seconds of process ``pid`` and every descendant, live or already waited for."""
    import psutil

    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0.0
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
        except (psutil.NoSuchProcess, psutil.ZombieProcess):
            continue                                   # ended between the listing and the read
        total += t.user + t.system + t.children_user + t.children_system
    return total


def cell_times(path: Path, timeout: int = 600) -> list[tuple[int, float, str]]:
    """``[(cell index, CPU seconds, first line)]`` for every code cell of notebook ``path``, in order."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    start: dict[int, float] = {}
    times: list[tuple[int, float, str]] = []

    def pid() -> int:
        return client.km.provisioner.pid if client.km.provisioner is not None else client.km.kernel.pid

    def before(cell, cell_index, **_):
        start[cell_index] = _tree_cpu(pid())

    def after(cell, cell_index, **_):
        first = next((ln for ln in cell.source.splitlines() if ln.strip()), "")
        times.append((cell_index, _tree_cpu(pid()) - start[cell_index], first.strip()))

    client.on_cell_execute = before
    client.on_cell_executed = after
    client.execute()
    return times


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python .ci/cell_cpu.py",
                                     description="Report notebook cells by CPU time; fail on any over the threshold.")
    parser.add_argument("notebooks", nargs="*", help="notebooks to run (default: the series, notebooks/NN_*.ipynb)")
    parser.add_argument("--threshold", type=float, default=3.0, help="fail when a cell takes more CPU seconds (3)")
    parser.add_argument("--show", type=float, default=None, help="list cells from this many seconds (the threshold)")
    args = parser.parse_args(argv)
    show = args.threshold if args.show is None else args.show
    if args.threshold <= 0 or show < 0:
        print("error: --threshold must be positive and --show not negative", file=sys.stderr)
        return 2
    paths = [Path(p) for p in args.notebooks] or sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    for p in paths:
        if not p.is_file() or p.suffix != ".ipynb":
            print(f"error: {p}: not a notebook file", file=sys.stderr)
            return 2
    os.environ.setdefault("MPLBACKEND", "Agg")
    over, failed = [], []
    for p in paths:
        try:
            times = cell_times(p.resolve())
        except Exception as e:                          # a failing cell: name it in one line, go on
            first = str(e).strip().splitlines()
            print(f"error: {p.name}: {type(e).__name__}: {first[-1] if first else ''}", file=sys.stderr)
            failed.append(p.name)
            continue
        for i, sec, first in times:
            if sec >= show:
                print(f"{p.stem} c{i} {sec:.2f} {first}", flush=True)
            if sec > args.threshold:
                over.append((p.stem, i, sec))
        print(f"{p.stem} total {sum(s for _, s, _ in times):.1f} s CPU in {len(times)} code cells, the longest "
              f"{max((s for _, s, _ in times), default=0.0):.2f} s", flush=True)
    if over or failed:
        print(f"cell_cpu: {len(over)} cell(s) over {args.threshold:g} s of CPU"
              + (f"; failed: {', '.join(failed)}" if failed else ""), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
