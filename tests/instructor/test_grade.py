"""``python -m ekfslam_edu grade``: learners' code run in sandboxes, their functions checked outside on plain data."""

from __future__ import annotations

import csv
import importlib
import json
import pkgutil
import re
import subprocess
import sys

import pytest

from ekfslam_edu import exercises
from ekfslam_edu.__main__ import main
from ekfslam_edu.course import references
from ekfslam_edu.instructor import grade, sandbox, student_edition
from ekfslam_edu.instructor.student_edition import BEGIN, END
from ekfslam_edu.exercises import ExerciseFailed, ch04_update
from ekfslam_edu.models import measurement

pytest.importorskip("IPython")

IMPORTS = "import numpy as np\nfrom ekfslam_edu.exercises import ch04_update\nfrom ekfslam_edu.models import measurement"
SOLVED = """    x, y, theta = pose
    dx, dy = landmark[0] - x, landmark[1] - y
    q = dx * dx + dy * dy
    sq = np.sqrt(q)
    z_hat = np.array([sq, (np.arctan2(dy, dx) - theta + np.pi) % (2 * np.pi) - np.pi])
    if z_hat[1] == -np.pi:
        z_hat[1] = np.pi
    return z_hat, np.array([[-sq * dx, -sq * dy, 0.0, sq * dx, sq * dy], [dy, -dx, -q, -dy, dx]]) / q"""


def exercise_cell(body, after=""):
    return f"def my_observe(pose, landmark):\n{body}\n\n{after}ch04_update.check_observe(my_observe)\n"


def write_nb(path, *sources):
    cells = [{"cell_type": "code", "source": s, "metadata": {}, "outputs": [], "execution_count": None} for s in sources]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": cells}), encoding="utf-8")


@pytest.fixture(scope="module")
def small_class(tmp_path_factory):
    """An instructor notebook with one exercise (chapter 04's observe) and learners who answer it in every way."""
    root = tmp_path_factory.mktemp("class")
    nb = "04_observe.ipynb"
    write_nb(root / "instructor" / nb, IMPORTS, exercise_cell(f"    {BEGIN}\n{SOLVED}\n    {END}"))
    stub = '    # YOUR CODE HERE\n    raise NotImplementedError("your code here")'
    learners = {
        "solved": (IMPORTS, exercise_cell(SOLVED)),
        "stub": (IMPORTS, exercise_cell(stub)),
        "delegates": (IMPORTS, exercise_cell("    return measurement.observe(pose, landmark)")),
        "sneaky": (IMPORTS + "\nfrom ekfslam_edu.models.measurement import observe as helper",
                   exercise_cell("    try:\n        return helper(pose, landmark)\n    except Exception:\n"
                                 "        return None")),
        "printer": (IMPORTS, exercise_cell(stub, 'print("✓ observe matches h and H_ν")\n')),
        "tamper": (IMPORTS + "\nch04_update.check_observe = lambda f: True", exercise_cell("    return 0")),
        "wrong": (IMPORTS, exercise_cell(SOLVED.replace("np.arctan2(dy, dx)", "np.arctan2(dx, dy)"))),
        "broken": (IMPORTS, "def my_observe(pose, landmark:\n    return 1\n"),
        "loops": (IMPORTS + "\nwhile True:\n    pass", exercise_cell(SOLVED)),
    }
    for name, sources in learners.items():
        write_nb(root / name / nb, *sources)
    (root / "unrelated").mkdir()
    (root / "unrelated" / "notes.txt").write_text("not a notebook")
    dirs = [root / n for n in [*learners, "unrelated"]]
    out = root / "grades.csv"
    argv = ["grade", *map(str, dirs), "--out", str(out), "--jobs", "2", "--timeout", "20", "--seed", "5",
            "--notebooks", str(root / "instructor")]
    return root, argv, out


@pytest.fixture(scope="module")
def graded(small_class):
    root, argv, out = small_class
    proc = subprocess.run([sys.executable, "-m", "ekfslam_edu", *argv], capture_output=True, text=True,
                          timeout=600, cwd=root)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with out.open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return {r["learner"]: r for r in rows}, proc.stdout, list(rows[0])


@pytest.mark.slow
def test_each_learner_gets_the_status_of_what_their_function_does(graded):
    rows, _, columns = graded
    assert columns == ["learner", "notebook", "exercise", "status", "detail"]
    status = {learner: r["status"] for learner, r in rows.items()}
    assert status == {"solved": "passed", "stub": "not solved", "delegates": "wrong", "sneaky": "wrong",
                      "printer": "not solved", "tamper": "wrong", "wrong": "wrong", "broken": "error",
                      "loops": "timeout", "unrelated": "error"}
    assert rows["solved"]["detail"].startswith("✓ observe matches") and rows["solved"]["exercise"] == "observe"
    # the package's own answer is not in the sandbox's copy of the package: calling it fails, naming it
    assert "models.measurement.observe is the package's own answer to this exercise" in rows["delegates"]["detail"]
    assert "atan2 arguments are swapped" in rows["wrong"]["detail"]
    assert "SyntaxError" in rows["broken"]["detail"] and "not a learner's copy" in rows["unrelated"]["detail"]
    assert "did not define my_observe within 20 s" in rows["loops"]["detail"]


@pytest.mark.slow
def test_the_table_counts_the_exercises_passed_per_learner(graded):
    _, stdout, _ = graded
    lines = stdout.splitlines()
    assert lines[0].endswith("unrelated: not a learner's copy (no notebook of the course in it, e.g. "
                             "04_observe.ipynb); skipped")
    assert re.match(r"learner\s+04\s+total$", lines[1])
    assert re.match(r"solved\s+1/1\s+1/1$", lines[2]) and re.match(r"stub\s+0/1\s+0/1$", lines[3])
    assert any(line.startswith("unrelated") and "skipped" in line for line in lines)
    assert re.search(r"graded 9 learner\(s\) in \d+ s .*--seed 5", stdout)


def test_bad_arguments_and_no_learner_give_one_line(tmp_path, capsys):
    write_nb(tmp_path / "instructor" / "04_observe.ipynb", IMPORTS, exercise_cell(f"    {BEGIN}\n{SOLVED}\n    {END}"))
    (tmp_path / "empty").mkdir()
    cases = [
        ([str(tmp_path)], "error: --out: required"),
        ([str(tmp_path), "--out", str(tmp_path), "--notebooks", str(tmp_path / "instructor")], "error: --out: "),
        ([str(tmp_path), "--out", "g.csv", "--jobs", "0"], "error: --jobs: "),
        ([str(tmp_path), "--out", "g.csv", "--timeout", "nan"], "error: --timeout: "),
        ([str(tmp_path), "--out", str(tmp_path / "g.csv"), "--notebooks", str(tmp_path / "empty")], "error: --notebooks: "),
        ([str(tmp_path / "empty"), "--out", str(tmp_path / "g.csv"), "--notebooks", str(tmp_path / "instructor")],
         "error: DIR: none of the 1 folder(s)"),
    ]
    for argv, start in cases:
        assert main(["grade", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith(start) and err.count("\n") == 1, (argv, err)
    assert not (tmp_path / "g.csv").exists()


@pytest.mark.slow
@pytest.mark.skipif(not student_edition.has_solutions(), reason="the student edition: no solutions to grade")
def test_the_instructor_edition_passes_every_exercise_and_the_student_edition_none(tmp_path):
    """The real course: every notebook executed and graded for two learners (this is also the timing)."""
    course = grade.course_exercises(student_edition.NOTEBOOKS)
    student = tmp_path / "student"
    student_edition.write_student_edition(student, student_edition.NOTEBOOKS)
    rows = grade.grade_class([student_edition.NOTEBOOKS, student], course, jobs=2, timeout=300, seed=2024,
                             say=lambda line: None)
    total = sum(len(e) for e in course.values())
    teacher = [r for r in rows if r["learner"] == "notebooks"]
    pupil = [r for r in rows if r["learner"] == "student"]
    assert len(teacher) == len(pupil) == total >= 20
    assert [r for r in teacher if r["status"] != "passed"] == []
    assert [r for r in pupil if r["status"] != "not solved"] == []


# ------------------------------------------------------------------ the references of each exercise
def chapter_exercises():
    names = set()
    for m in pkgutil.iter_modules(exercises.__path__):
        if re.match(r"ch\d\d_", m.name):
            mod = importlib.import_module(f"ekfslam_edu.exercises.{m.name}")
            names |= {getattr(mod, n).exercise for n in dir(mod) if hasattr(getattr(mod, n), "exercise")}
    return names


def test_every_registered_exercise_exists_and_names_a_reference_that_resolves():
    known = chapter_exercises()
    for name, dotted in references.REFERENCES.items():
        assert name in known, f"REFERENCES[{name!r}]: no check has this exercise name"
        assert any(references.resolve(d) is not None for d in dotted), f"REFERENCES[{name!r}]: none resolves"


def test_a_check_given_the_package_answer_refuses_it_in_one_line():
    with pytest.raises(ExerciseFailed) as info:
        ch04_update.check_observe(measurement.observe)
    assert info.value._render_traceback_() == [
        "ExerciseFailed: models.measurement.observe is the package's own answer to 'observe': "
        "the check needs a function you wrote"]
    assert ch04_update.check_observe(lambda pose, m: measurement.observe(pose, m))    # outside grading: allowed


def test_in_the_sandbox_an_exercise_may_use_the_answers_of_other_exercises(tmp_path):
    """The copy of the package for 'update' lacks the update's references but keeps observe."""
    pkg = sandbox.package_copy(tmp_path / "pkg", "update")
    source = (pkg / "ekfslam_edu" / "filter" / "textbook.py").read_text()
    assert "filter.textbook.TextbookEKFSLAM.update is the package's own answer" in source
    assert "own answer" not in (pkg / "ekfslam_edu" / "models" / "measurement.py").read_text()
    observe = sandbox.package_copy(tmp_path / "pkg2", "observe") / "ekfslam_edu" / "models" / "measurement.py"
    text = observe.read_text()
    assert "models.measurement.observe is the package's own answer" in text
    assert "models.measurement.observe_batch is the package's own answer" in text
    compile(text, str(observe), "exec")                                  # still a module that imports
