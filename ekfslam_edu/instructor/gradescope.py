"""A Gradescope autograder for a class bigger than one machine: ``grade --gradescope-bundle OUT.zip``.

The zip holds Gradescope's two files (https://gradescope-autograders.readthedocs.io/en/latest/specs/):
``setup.sh`` (installs the course package and the learners' pinned stack into ``/autograder/venv``, then
makes ``/autograder/source`` readable by root only) and ``run_autograder`` (runs :func:`run` on
``/autograder``), plus ``grading.json`` (the exercises read from the instructor notebooks, the hidden
cases' seed, the isolation asked for, the time limit) and ``course/``: the committed package, data and
``binder/``, without notebooks or tests (no answer, no solution). :func:`run` grades the submission in
``/autograder/submission`` with the same sandboxed checks as ``grade``
(:func:`ekfslam_edu.instructor.grade_notebook.grade_learner`) and writes ``results/results.json``: one
test per exercise with its points, ``status`` passed/failed and the check's one-line reason.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import tarfile
import time
import zipfile
from pathlib import Path

from ekfslam_edu.instructor import grade_notebook, points, sandbox
from ekfslam_edu.util import atomic

SETUP = """#!/usr/bin/env bash
# Gradescope runs this once, as root, when it builds the autograder's image.
set -euo pipefail
apt-get install -y -q python3 python3-venv python3-pip util-linux
python3 -m venv /autograder/venv
/autograder/venv/bin/python -m pip install -q -r /autograder/source/course/binder/requirements.txt
/autograder/venv/bin/python -m pip install -q -e /autograder/source/course   # editable: nothing in site-packages
chmod -R go-rwx /autograder/source          # the seed and the course: root's only, never the learner's code
"""
RUN = """#!/usr/bin/env bash
# Gradescope runs this for every submission; the learner's code runs in sandboxes, the verdict here.
exec /autograder/venv/bin/python -m ekfslam_edu.instructor.gradescope /autograder
"""
COURSE_PARTS = ("ekfslam_edu/", "data/", "binder/", "pyproject.toml", "LICENSE", "README.md")


def _course_files(checkout: Path, zf: zipfile.ZipFile) -> int:
    """The committed package, data and ``binder/`` of ``checkout``'s HEAD into ``course/`` of the zip."""
    data = subprocess.run(["git", "archive", "--format=tar", "HEAD"], cwd=checkout, capture_output=True)
    if data.returncode != 0:
        raise ValueError(f"--notebooks: {checkout} is not a git checkout of the course (the bundle holds its "
                         "committed package)")
    n = 0
    with tarfile.open(fileobj=io.BytesIO(data.stdout)) as tar:
        for member in tar.getmembers():
            if member.isfile() and member.name.startswith(COURSE_PARTS) and "/tests/" not in member.name:
                zf.writestr(f"course/{member.name}", tar.extractfile(member).read())
                n += 1
    return n


def write_bundle(out, course: dict, *, seed: int, isolation: str, timeout: float, checkout: Path) -> int:
    """Write the autograder zip ``out``; returns the number of course files in it."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, text in (("setup.sh", SETUP), ("run_autograder", RUN)):
            info = zipfile.ZipInfo(name)
            info.external_attr = 0o755 << 16
            zf.writestr(info, text)
        zf.writestr("grading.json", json.dumps({"course": course, "seed": seed, "isolation": isolation,
                                                "timeout": timeout}, indent=1))
        n = _course_files(checkout, zf)
    atomic.write_bytes(out, buf.getvalue())
    return n


def _submission_folder(submission: Path, course: dict) -> Path:
    for folder in (submission, submission / "notebooks", *sorted(p for p in submission.rglob("*") if p.is_dir())):
        if any((folder / name).is_file() for name in course):
            return folder
    return submission


def results(rows, course, seconds: float) -> dict:
    """Gradescope's results.json for one learner's rows."""
    tests = []
    for k, r in enumerate(rows, start=1):
        worth = points.points(r["exercise"])
        tests.append({"name": f"{r['notebook'].removesuffix('.ipynb')}: {r['exercise']}", "number": str(k),
                      "score": worth if r["status"] == "passed" else 0, "max_score": worth,
                      "status": "passed" if r["status"] == "passed" else "failed",
                      "output": f"{r['status']}: {r['detail']}"[:2000], "visibility": "visible"})
    return {"score": sum(t["score"] for t in tests), "execution_time": round(seconds),
            "output": f"{sum(t['status'] == 'passed' for t in tests)} of {len(tests)} exercises passed",
            "tests": tests}


def run(root) -> int:
    """Grade ``root/submission`` (Gradescope's ``/autograder``) into ``root/results/results.json``."""
    root = Path(root)
    config = json.loads((root / "source" / "grading.json").read_text(encoding="utf-8"))
    course, start = config["course"], time.perf_counter()
    out = root / "results" / "results.json"
    have = sandbox.isolation_available()
    if config["isolation"] == "namespaces" and have != "namespaces":
        atomic.write_text(out, json.dumps({"score": 0, "output": "The autograder could not isolate the learner's "
                                           "code here (no Linux namespaces); ask the instructor.", "tests": []}))
        return 1
    folder = _submission_folder(root / "submission", course)
    spec = {"notebooks": [{"name": name, "path": str(folder / name), "exercises": ex} for name, ex in course.items()],
            "timeout": config["timeout"], "seed": config["seed"], "isolation": config["isolation"]}
    rows = grade_notebook.grade_learner(spec)
    atomic.write_text(out, json.dumps(results(rows, course, time.perf_counter() - start), ensure_ascii=False))
    return 0


if __name__ == "__main__":
    sys.exit(run(sys.argv[1]))
