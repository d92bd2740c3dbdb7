"""``python -m ekfslam_edu bench --run``: where ``run`` on one MR.CLAM robot spends its time, measured.

The whole command is timed in fresh interpreters (wall and CPU, the best of ``repeats``), beside the issue's
target of 2 s; then its phases, in CPU seconds (a shared machine's load moves the wall clock, much less
the CPU): the imports (a fresh interpreter importing the command; the figure is drawn on matplotlib's Agg
canvas without pyplot, so pyplot is no longer among them), reading the robot's files
(column by column, and the cell-by-cell reference reading of the same text, as a ratio), the run (the
filter loop, dead reckoning, truth, the sensor's limit; dead reckoning also alone), the summary and the
figure. Each phase is also given as a share of the whole. Times depend on the machine; the shares and
ratios are what carry over.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from collections.abc import Sequence

from ekfslam_edu.datasets import mrclam, mrclam_files
from ekfslam_edu.models.motion import dead_reckoning
from ekfslam_edu.runs import mrclam_run, report

TARGET_S = 2.0
# the columns of each MR.CLAM file, as mrclam.load_robot reads them
TABLES = {"Barcodes": (("subject", "barcode"), ("subject", "barcode")),
          "Landmark_Groundtruth": (("subject", "x", "y", "x_std", "y_std"), ("subject",)),
          "Odometry": (("t", "v", "omega"), ()), "Groundtruth": (("t", "x", "y", "theta"), ()),
          "Measurement": (("t", "barcode", "r", "phi"), ("barcode",))}


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_subprocess(argv: Sequence[str], repeats: int = 1) -> tuple[float, float]:
    """Best wall and CPU seconds of ``python ARGV`` over ``repeats`` runs (fails loudly if it fails)."""
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        cpu0, t0 = _child_cpu(), time.perf_counter()
        subprocess.run([sys.executable, *argv], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        best_wall, best_cpu = min(best_wall, time.perf_counter() - t0), min(best_cpu, _child_cpu() - cpu0)
    return best_wall, best_cpu


def _seconds(f):
    """CPU seconds of ``f()`` in this process, and its value."""
    t0 = time.process_time()
    out = f()
    return time.process_time() - t0, out


def parse_ratio(folder: str | Path, robot: int) -> tuple[float, float]:
    """Seconds to read the robot's five files column by column (:func:`mrclam_files.read_dat`) and cell by
    cell (:func:`mrclam_files.read_cells`, the reference), from text already in memory; asserts they agree."""
    fast = slow = 0.0
    for stem, (columns, integer) in TABLES.items():
        path = mrclam_files.find_dat(Path(folder), stem if stem[0] in "BL" else f"Robot{robot}_{stem}")
        text = mrclam_files.read_text(path)
        t_fast, a = _seconds(lambda text=text, path=path, c=columns, i=integer:
                             mrclam_files.read_table(text, path, c, i))
        t_slow, b = _seconds(lambda text=text, path=path, c=columns, i=integer:
                             mrclam_files.read_cells(text, path, c, i))
        if a.keys() != b.keys() or any((a[k] != b[k]).any() for k in a):
            raise AssertionError(f"{path}: the column-wise reading differs from the cell-by-cell one")
        fast, slow = fast + t_fast, slow + t_slow
    return fast, slow


def run_phases(folder: str | Path | None = None, robot: int = 1, repeats: int = 1) -> dict:
    """Seconds of ``run FOLDER --robot N`` as a whole (fresh interpreters) and per phase (see the module)."""
    folder = Path(mrclam.DEFAULT_DATASET if folder is None else folder)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        out["command_wall"], out["command_cpu"] = timed_subprocess(
            ["-m", "ekfslam_edu", "run", str(folder), "--robot", str(robot), "--no-progress", "--out", tmp], repeats)
    out["imports"] = timed_subprocess(["-c", "import ekfslam_edu.runs.commands"], repeats)[1]
    out["load"], raw = _seconds(lambda: mrclam.load_robot(folder, robot))
    out["parse_columns"], out["parse_cells"] = parse_ratio(folder, robot)
    config = mrclam_run.load_config()
    out["run"], result = _seconds(lambda: mrclam_run.run_mrclam(raw, config))
    st = result.stream
    out["dead_reckoning"], _ = _seconds(lambda: dead_reckoning(result.poses[0], st.ds_l, st.ds_r, raw.wheelbase))
    out["summary"], _ = _seconds(lambda: report.summarize(result))
    out["figure"], _ = _seconds(lambda: report.figure_png(result))
    return out


PHASES = (("imports", "imports (a fresh interpreter and the command's modules)"),
          ("load", "load the robot (read and check its files)"),
          ("run", "the run (filter loop, dead reckoning, truth, sensor limit)"), ("summary", "the summary"),
          ("figure", "the figure (draw and PNG)"))


def format_phases(out: dict, robot: int) -> str:
    wall, cpu = out["command_wall"], out["command_cpu"]
    verdict = "met" if wall <= TARGET_S else "NOT met"
    parts = sum(out[k] for k, _ in PHASES)
    lines = [f"run on MR.CLAM robot {robot} with known ids: {wall:.2f} s wall, {cpu:.2f} s CPU "
             f"(target ≤ {TARGET_S:.0f} s wall on a quiet 2-core machine: {verdict})",
             f"its phases, measured one by one in CPU seconds ({parts:.2f} s in all):"]
    lines += [f"   {what:<60} {out[k]:6.2f} s  {100 * out[k] / parts:4.0f} %" for k, what in PHASES]
    lines.append(f"   {'of the run, dead reckoning alone':<60} {1e3 * out['dead_reckoning']:6.0f} ms")
    lines.append(f"reading the files column by column: {out['parse_columns']:.3f} s, "
                 f"{out['parse_cells'] / out['parse_columns']:.1f}× faster than cell by cell "
                 f"({out['parse_cells']:.3f} s), the same tables")
    return "\n".join(lines)
