"""Running only the cells an exercise needs changes no verdict: learners graded both ways (every code cell up
to the exercise's, as grading did before, and only the needed ones) get the same status and detail for every
exercise. The learners: the solved instructor edition (every notebook), the unchanged student edition, and
learners who make each known mistake of ``tests/instructor/mistake_variants.py`` (the slips behind
``ekfslam_edu/exercises/mistakes/*.json``) in the notebooks that grade it."""

from __future__ import annotations

import inspect
import json
import textwrap

import pytest

from ekfslam_edu.exercises import ch11_association
from ekfslam_edu.instructor import grade, grade_notebook, sandbox, student_edition
from ekfslam_edu.instructor.student_edition import BEGIN, END
from tests.instructor import mistake_variants as MV

pytest.importorskip("IPython")
pytestmark = pytest.mark.slow

SEED, TIMEOUT = 11, 120
COURSE = grade.course_exercises(student_edition.NOTEBOOKS)
ISOLATION = sandbox.isolation_available()


def both_ways(folder, notebooks=None):
    """``(rows with every cell, rows with the needed cells)`` of the learner in ``folder``."""
    items = [{"name": name, "path": str(folder / name), "exercises": ex} for name, ex in COURSE.items()
             if notebooks is None or name in notebooks]
    spec = {"notebooks": items, "timeout": TIMEOUT, "seed": SEED, "isolation": ISOLATION}
    return (grade_notebook.grade_learner({**spec, "cells": "all"}),
            grade_notebook.grade_learner({**spec, "cells": "needed"}))


def answer_with(nb: dict, function: str, prelude: str, body: str) -> int:
    """Replace ``function``'s solution block in ``nb`` by ``body`` and put ``prelude`` at the top of its cell;
    returns how many cells changed."""
    changed = 0
    for cell in nb["cells"]:
        source = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
        if cell["cell_type"] != "code" or f"def {function}(" not in source:
            continue
        out, current, skipping = [], None, False
        for line in source.split("\n"):
            m = grade_notebook.TOP.match(line)
            if m:
                current = m.group(1)
            if current == function and student_edition.marker(line) == BEGIN:
                indent = line[:len(line) - len(line.lstrip())]
                out.extend(indent + b for b in body.split("\n"))
                skipping = True
                continue
            if skipping:
                skipping = student_edition.marker(line) != END
                continue
            out.append(line)
        cell["source"] = prelude + "\n\n" + "\n".join(out)
        changed += 1
    return changed


def mistaken_learner(root, name, notebooks, function, variant, call):
    """A copy of the instructor's ``notebooks`` whose ``function`` computes ``variant`` (its source in the
    cell, as a learner would write it) with one slip: ``call`` is the body's one line."""
    folder = root / name
    folder.mkdir()
    imports = ("import numpy as np\nfrom ekfslam_edu.filter import textbook\nfrom ekfslam_edu.models import measurement\n"
               "from ekfslam_edu.models.geometry import wrap_angle\nfrom ekfslam_edu.exercises import ch11_association")
    prelude = imports + "\n\n\n" + textwrap.dedent(inspect.getsource(variant))
    for nb_name in notebooks:
        nb = student_edition.read_notebook(student_edition.NOTEBOOKS / nb_name)
        assert answer_with(nb, function, prelude, call) >= 1, (nb_name, function)
        (folder / nb_name).write_text(json.dumps(nb), encoding="utf-8")
    return folder


def assert_same(rows_all, rows_needed):
    assert [(r["notebook"], r["exercise"]) for r in rows_all] == [(r["notebook"], r["exercise"]) for r in rows_needed]
    for a, b in zip(rows_all, rows_needed, strict=True):
        assert (a["status"], a["detail"]) == (b["status"], b["detail"]), (a["notebook"], a["exercise"])


def test_the_instructor_edition_passes_everything_both_ways():
    every, needed = both_ways(student_edition.NOTEBOOKS)
    assert_same(every, needed)
    assert all(r["status"] == "passed" for r in needed), [r for r in needed if r["status"] != "passed"]


def test_the_student_edition_passes_nothing_both_ways(tmp_path):
    student_edition.write_student_edition(tmp_path / "student", student_edition.NOTEBOOKS)
    every, needed = both_ways(tmp_path / "student")
    assert_same(every, needed)
    assert not any(r["status"] == "passed" for r in needed)


UPDATE_NOTEBOOKS = ("04_measurement_update.ipynb", "06_full_ekf_slam.ipynb")


@pytest.mark.parametrize("slip", sorted(MV.UPDATE_SLIPS))
def test_each_update_slip_gets_the_same_verdict_both_ways(tmp_path, slip):
    flags = ", ".join(f"{k}={v!r}" for k, v in MV.UPDATE_SLIPS[slip].items())
    folder = mistaken_learner(tmp_path, slip, UPDATE_NOTEBOOKS, "my_update", MV.update_variant,
                              f"return update_variant(mean, cov, index, z, Q, {flags})")
    every, needed = both_ways(folder, UPDATE_NOTEBOOKS)
    assert_same(every, needed)
    update = [r for r in needed if r["exercise"] == "update"]
    assert len(update) == 2 and all(r["status"] == "wrong" for r in update), update


@pytest.mark.parametrize("slip", sorted(ch11_association.SEARCH_SLIPS))
def test_each_search_slip_gets_the_same_verdict_both_ways(tmp_path, slip):
    nb = ("11_data_association.ipynb",)
    folder = mistaken_learner(tmp_path, slip, nb, "my_jcbb", MV.jcbb_variant,
                              f"return jcbb_variant(d2, gate, joint_nis, limits, {slip!r})")
    every, needed = both_ways(folder, nb)
    assert_same(every, needed)
    assert [r["status"] for r in needed if r["exercise"] == "jcbb"] == ["wrong"]
