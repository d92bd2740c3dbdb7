"""``python -m ekfslam_edu grade --benchmark [--jobs N]``: what grading a 40-learner class costs here.

It grades two learners of this checkout: a fully solved one (the instructor edition: every notebook runs,
each exercise in its sandbox) and an unchanged student edition (nothing runs: every function is the stub),
and measures the CPU time of all the processes involved (``RUSAGE_CHILDREN``: each sandboxed worker is
reaped). It prints the CPU per learner against issue 25's target (40 s), and the wall time a class of 40
solved learners needs with ``--jobs`` on this machine's cores, against the target of 15 minutes; every
exercise's verdict is printed too, so a run that got faster by getting wrong shows.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

from ekfslam_edu.instructor import student_edition

TARGET_CPU, TARGET_CLASS, CLASS = 40.0, 15 * 60.0, 40


def _cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run(grade_class, course, *, jobs: int, timeout: float, seed: int, isolation: str, say=print) -> dict:
    """Grade the instructor and the student edition once each; print and return the measures."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="grade-bench-") as tmp:
        student = Path(tmp) / "student"
        student_edition.write_student_edition(student, student_edition.NOTEBOOKS)
        for name, folder in (("solved", student_edition.NOTEBOOKS), ("unsolved", student)):
            cpu, wall = _cpu(), time.perf_counter()
            rows = grade_class([folder], course, jobs=1, timeout=timeout, seed=seed, say=lambda s: None,
                               isolation=isolation)
            out[name] = {"cpu": _cpu() - cpu, "wall": time.perf_counter() - wall,
                         "passed": sum(r["status"] == "passed" for r in rows), "rows": rows}
    total = sum(len(e) for e in course.values())
    solved, unsolved = out["solved"], out["unsolved"]
    cores = min(jobs, os.cpu_count() or 1)
    class_wall = CLASS * solved["cpu"] / cores
    say(f"solved learner: {solved['passed']}/{total} exercises passed, CPU {solved['cpu'] / TARGET_CPU:.2f} × "
        f"the {TARGET_CPU:g} s target")
    say(f"unchanged student edition: {unsolved['passed']}/{total} passed, CPU {unsolved['cpu'] / TARGET_CPU:.2f} × "
        "the target")
    say(f"a class of {CLASS} solved learners with --jobs {jobs} on {cores} core(s): "
        f"{class_wall / TARGET_CLASS:.2f} × the {TARGET_CLASS / 60:g} min target")
    for r in solved["rows"]:
        if r["status"] != "passed":
            say(f"  not passed: {r['notebook']} {r['exercise']}: {r['status']}: {r['detail'][:200]}")
    out["class_wall"] = class_wall
    return out
