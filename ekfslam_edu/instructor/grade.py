"""Grade a class: ``python -m ekfslam_edu grade DIR... --out grades.csv [--jobs N] [--timeout S] [--seed K]
[--isolation {namespaces,none}] [--roster CSV --gradebook CSV --feedback DIR]`` (:mod:`~ekfslam_edu.instructor.gradebook`).

Each ``DIR`` is one learner's copy: a folder of the course's notebooks (or a checkout whose ``notebooks/``
holds them); the learner is the folder's name. The exercises are read from the instructor notebooks
(``--notebooks``, the checkout's by default): every function a solution block sits in, with the check its
cell calls. Each learner is graded by its own process (:mod:`ekfslam_edu.instructor.grade_notebook`), and
each exercise of theirs in a sandbox of its own (:mod:`ekfslam_edu.instructor.sandbox`, ``--isolation``):
the learner's code runs there, the check and its verdict here, with hidden seeded cases in and plain data
out. ``--timeout`` limits each notebook's run and each check; ``--jobs`` learners are graded at once.

The CSV has one row per learner, notebook and exercise: ``learner,notebook,exercise,status,detail`` with
status ``passed``, ``not solved``, ``wrong``, ``error`` or ``timeout``. A folder that is not a learner's copy
gets one line (and one ``error`` row) and the class goes on. Cells are capped and a leading ``= + - @`` is
quoted, so a spreadsheet never reads a learner's text as a formula. The table printed at the end counts the
exercises passed per learner and notebook.
"""

from __future__ import annotations

import csv
import io
import json
import os
import secrets
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ekfslam_edu.instructor import benchmark, gradebook, gradescope, grade_notebook, sandbox, student_edition
from ekfslam_edu.util import atomic, cli as _cli

COLUMNS = ("learner", "notebook", "exercise", "status", "detail")
STATUSES = ("passed", "not solved", "wrong", "error", "timeout")


def course_exercises(notebooks) -> dict[str, list[dict]]:
    """``{notebook file name: [exercise, …]}`` for every instructor notebook that has exercises."""
    notebooks = Path(notebooks)
    if not notebooks.is_dir():
        raise ValueError(f"--notebooks: {notebooks} is not a folder")
    course = {}
    for path in sorted(notebooks.glob("*.ipynb")):
        found = grade_notebook.find_exercises(student_edition.read_notebook(path))
        for e in found:
            e["exercise"] = grade_notebook.exercise_name(e["module"], e["check"])
        if found:
            course[path.name] = found
    if not course:
        raise ValueError(f"--notebooks: {notebooks} holds no exercise with a solution block (grading needs the "
                         "instructor edition)")
    return course


def learner_folder(path: Path, course) -> Path | None:
    """The folder holding ``path``'s copies of the course notebooks (itself or its ``notebooks/``), if any."""
    for folder in (path, path / "notebooks"):
        if folder.is_dir() and any((folder / name).is_file() for name in course):
            return folder
    return None


def printable(text: str) -> str:
    """``text`` safe to print and write as UTF-8: a file name's undecodable bytes become ``\\xNN``."""
    return str(text).encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def _learner_names(dirs: list[Path]) -> list[str]:
    names = [printable(d.resolve().name or str(d)) for d in dirs]
    return [n if names.count(n) == 1 else printable(str(d)) for n, d in zip(names, dirs, strict=True)]


def _run_worker(spec: dict, limit: float) -> list[dict]:
    """Grade one learner in a fresh Python process (trusted: the learner's code runs in its sandboxes);
    past ``limit`` seconds it is stopped."""
    with tempfile.TemporaryDirectory(prefix="grade-") as tmp:
        spec_path, out_path = Path(tmp) / "spec.json", Path(tmp) / "rows.json"
        spec_path.write_text(json.dumps(spec), encoding="utf-8")
        cmd = [sys.executable, "-m", "ekfslam_edu.instructor.grade_notebook", str(spec_path), str(out_path)]
        try:
            proc = subprocess.run(cmd, capture_output=True, timeout=limit)
        except subprocess.TimeoutExpired:
            return _every(spec, "timeout", f"grading this learner took over {limit:g} s")
        if proc.returncode != 0 or not out_path.is_file():
            err = proc.stderr.decode("utf-8", "replace").strip().splitlines()
            return _every(spec, "error", f"the grader failed: {(err or [f'exit status {proc.returncode}'])[-1][:300]}")
        return json.loads(out_path.read_text(encoding="utf-8"))


def _every(spec, status, detail):
    return [{"notebook": nb["name"], "exercise": e["exercise"], "status": status, "detail": detail}
            for nb in spec["notebooks"] for e in nb["exercises"]]


def grade_class(dirs, course, *, jobs: int = 1, timeout: float = 120.0, seed: int | None = None, say=print,
                isolation: str = "namespaces"):
    """Grade every learner folder of ``dirs``; returns the CSV rows (dicts with :data:`COLUMNS`)."""
    dirs = [Path(d) for d in dirs]
    tasks, rows = [], {}
    for learner, d in zip(_learner_names(dirs), dirs, strict=True):
        rows[learner] = []                                  # the CSV and the table keep the order of DIR...
        folder = learner_folder(d, course) if d.is_dir() else None
        if folder is None:
            why = "no such folder" if not d.exists() else f"not a learner's copy (no notebook of the course in it, e.g. {next(iter(course))})"
            say(f"{printable(str(d))}: {why}; skipped")
            rows[learner] = [{"learner": learner, "notebook": "", "exercise": "", "status": "error", "detail": why}]
            continue
        notebooks = [{"name": name, "path": os.fsdecode(folder / name), "exercises": ex} for name, ex in course.items()]
        tasks.append((learner, {"notebooks": notebooks, "timeout": timeout, "seed": seed, "isolation": isolation}))
    if not tasks:
        raise ValueError(f"DIR: none of the {len(dirs)} folder(s) is a learner's copy of the course")
    limit = 2 * timeout * sum(len(e) for e in course.values()) + 120
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        results = list(pool.map(lambda t: _run_worker(t[1], limit), tasks))
    for (learner, _), graded in zip(tasks, results, strict=True):
        rows[learner].extend({"learner": learner, **{k: r[k] for k in COLUMNS[1:]}} for r in graded)
    return [row for learner in rows for row in rows[learner]]


def table(rows, course) -> str:
    """Exercises passed per learner and notebook (``passed/total``), one line per learner."""
    heads = [name.split("_", 1)[0] for name in course]
    learners = list(dict.fromkeys(r["learner"] for r in rows))
    width = max([len("learner"), *map(len, learners)])
    lines = [f"{'learner':<{width}}  " + "  ".join(f"{h:>5}" for h in heads) + "  total"]
    total = sum(len(e) for e in course.values())
    for learner in learners:
        mine = [r for r in rows if r["learner"] == learner]
        if not any(r["notebook"] for r in mine):
            lines.append(f"{learner:<{width}}  skipped: {mine[0]['detail']}")
            continue
        cells = [f"{sum(r['status'] == 'passed' for r in mine if r['notebook'] == n)}/{len(course[n])}" for n in course]
        lines.append(f"{learner:<{width}}  " + "  ".join(f"{c:>5}" for c in cells)
                     + f"  {sum(r['status'] == 'passed' for r in mine)}/{total}")
    return "\n".join(lines)


CELL_LIMIT = 500


def cell(value) -> str:
    """A CSV cell a spreadsheet shows as text: capped, and a leading ``= + - @`` (or tab, CR) quoted with ``'``."""
    text = printable(" ".join(str(value).split()))
    if len(text) > CELL_LIMIT:
        text = text[:CELL_LIMIT] + f" … ({len(text) - CELL_LIMIT} more characters)"
    return "'" + text if text[:1] in ("=", "+", "-", "@", "\t", "\r") else text


def to_csv(rows) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: cell(r[k]) for k in COLUMNS} for r in rows)
    return buf.getvalue()


def _bundle(args) -> int:
    if args.dirs or args.out:
        raise ValueError("--gradescope-bundle: grades on Gradescope; give no DIR and no --out with it")
    zip_path = atomic.writable_file(args.gradescope_bundle, "--gradescope-bundle")
    course = course_exercises(args.notebooks)
    seed = secrets.randbelow(2**32) if args.seed is None else args.seed
    n = gradescope.write_bundle(zip_path, course, seed=seed, isolation=args.isolation, timeout=args.timeout,
                                checkout=Path(args.notebooks).resolve().parent)
    print(f"wrote {zip_path}: a Gradescope autograder for {sum(len(e) for e in course.values())} exercises in "
          f"{len(course)} notebooks ({n} course files, --isolation {args.isolation}, hidden cases --seed {seed})")
    return 0


def cli(argv) -> int:
    def main(argv):
        parser = _cli.Parser(prog="python -m ekfslam_edu grade",
                             description="Grade a class: execute each learner's notebooks and check their functions.")
        parser.add_argument("dirs", nargs="*", metavar="DIR", help="one folder of notebooks per learner")
        parser.add_argument("--out", default=None, help="the CSV to write (learner,notebook,exercise,status,detail)")
        parser.add_argument("--gradescope-bundle", default=None, metavar="ZIP",
                            help="instead of grading here, write a Gradescope autograder (setup.sh, run_autograder, "
                                 "the hidden cases' seed) that grades each submission with the same sandboxed checks")
        parser.add_argument("--jobs", type=_cli.positive_int, default=1, help="notebooks graded at once (default 1)")
        parser.add_argument("--timeout", type=_cli.positive_float, default=120.0,
                            help="seconds for one notebook's run (a run that times out is tried once more in a "
                                 "fresh kernel), and for each check (default 120)")
        parser.add_argument("--seed", type=_cli.int_range(0, 2**32 - 1), default=None,
                            help="the hidden cases' seed (default: drawn at random and printed)")
        parser.add_argument("--notebooks", default=str(student_edition.NOTEBOOKS),
                            help="the instructor notebooks the exercises are read from (default: the checkout's)")
        parser.add_argument("--benchmark", action="store_true",
                            help="instead of grading a class, grade this checkout's solved and student editions once "
                                 "each and print the CPU per learner and a 40-learner class's time against the targets")
        parser.add_argument("--roster", default=None, help="CSV with columns folder,id: the LMS id of each learner folder")
        parser.add_argument("--gradebook", default=None,
                            help="also write the wide CSV an LMS imports: id, folder, points per notebook, total")
        parser.add_argument("--feedback", default=None, metavar="DIR",
                            help="also write one short feedback file per learner (<id>.txt) into DIR")
        parser.add_argument("--isolation", choices=sandbox.LEVELS, default="namespaces",
                            help="namespaces (default: each exercise in Linux namespaces, as an unprivileged user "
                                 "when run as root, with limits) or none (a separate process with limits only)")
        args = _cli.parse_args(parser, argv)
        if args.gradescope_bundle is None and args.isolation == "namespaces" \
                and sandbox.isolation_available() != "namespaces":
            raise ValueError("--isolation namespaces: this machine cannot make Linux namespaces (unshare failed); "
                             "grade elsewhere, or accept process limits only with --isolation none")
        if grade_notebook.MISSING:
            raise ValueError(f"grade: {grade_notebook.MISSING} (grading needs the instructor's tools: "
                             "pip install -r requirements-test.txt)")
        if args.gradescope_bundle is not None:
            return _bundle(args)
        if args.benchmark:
            if args.dirs or args.out:
                raise ValueError("--benchmark: grades this checkout's own editions; give no DIR and no --out with it")
            seed = 2024 if args.seed is None else args.seed
            benchmark.run(grade_class, course_exercises(args.notebooks), jobs=args.jobs, timeout=args.timeout,
                          seed=seed, isolation=args.isolation)
            return 0
        if args.out is None:
            raise ValueError("--out: required (the CSV to write)")
        if not args.dirs:
            raise ValueError("DIR: at least one learner folder (or --gradescope-bundle ZIP)")
        out = atomic.writable_file(args.out, "--out")
        book = None if args.gradebook is None else atomic.writable_file(args.gradebook, "--gradebook")
        if args.feedback is not None:
            atomic.check_replaceable(args.feedback, True, "--feedback", "grade")
        roster = gradebook.read_roster(args.roster) if args.roster else {}
        course = course_exercises(args.notebooks)
        seed = secrets.randbelow(2**32) if args.seed is None else args.seed
        start = time.perf_counter()
        rows = grade_class(args.dirs, course, jobs=args.jobs, timeout=args.timeout, seed=seed, isolation=args.isolation)
        atomic.write_text(out, to_csv(rows))
        learners = list(dict.fromkeys(r["learner"] for r in rows))
        if book is not None:
            atomic.write_text(book, gradebook.gradebook_csv(rows, course, roster, cell))
        if args.feedback is not None:
            gradebook.write_feedback(args.feedback, rows, course, roster)
        unknown = [n for n in learners if roster and n not in roster]
        if unknown:
            print(f"{len(unknown)} folder(s) not in --roster, their id is the folder name: {', '.join(unknown[:5])}")
        seconds = time.perf_counter() - start
        graded = len({r["learner"] for r in rows if r["notebook"]})
        print(table(rows, course))
        print(f"graded {graded} learner(s) in {seconds:.0f} s ({seconds / max(graded, 1):.0f} s per learner with "
              f"--jobs {args.jobs}); hidden cases: --seed {seed}; wrote {out}")
        return 0
    return _cli.run_command(main, argv)
