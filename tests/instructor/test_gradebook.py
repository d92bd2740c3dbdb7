"""The gradebook an LMS reads: roster, points per exercise, the wide CSV and the feedback files."""

from __future__ import annotations

import csv
import io
import json

import pytest

from ekfslam_edu.__main__ import main
from ekfslam_edu.instructor import grade, gradebook, points
from ekfslam_edu.instructor.student_edition import BEGIN, END

COURSE = {"04_a.ipynb": [{"exercise": "observe"}, {"exercise": "update"}], "13_c.ipynb": [{"exercise": "capstone"}]}


def row(learner, nb, ex, status, detail=""):
    return {"learner": learner, "notebook": nb, "exercise": ex, "status": status, "detail": detail}


ROWS = [row("ann", "04_a.ipynb", "observe", "passed", "✓"), row("ann", "04_a.ipynb", "update", "wrong", "=oops"),
        row("ann", "13_c.ipynb", "capstone", "passed"),
        row("bob", "04_a.ipynb", "observe", "not solved"), row("bob", "04_a.ipynb", "update", "passed"),
        row("bob", "13_c.ipynb", "capstone", "timeout"),
        row("eve", "", "", "error", "not a learner's copy")]


def test_points_come_from_the_table_and_unknown_exercises_are_worth_one():
    assert points.points("capstone") == points.POINTS["capstone"] and points.points("no-such") == points.DEFAULT


def test_the_wide_gradebook_has_one_row_per_learner_with_totals(tmp_path):
    roster = {"ann": "s001", "bob": "s002"}
    text = gradebook.gradebook_csv(ROWS, COURSE, roster, grade.cell)
    table = list(csv.reader(io.StringIO(text)))
    obs, upd, cap = points.points("observe"), points.points("update"), points.points("capstone")
    assert table[0] == ["id", "folder", f"04_a (of {obs + upd})", f"13_c (of {cap})", f"total (of {obs + upd + cap})"]
    assert table[1] == ["s001", "ann", str(obs), str(cap), str(obs + cap)]
    assert table[2] == ["s002", "bob", str(upd), "0", str(upd)]
    assert table[3] == ["eve", "eve", "0", "0", "0"]


def test_feedback_names_each_exercise_with_its_points(tmp_path):
    n = gradebook.write_feedback(tmp_path / "fb", ROWS, COURSE, {"ann": "s/../001"})
    assert n == 3
    files = sorted(p.name for p in (tmp_path / "fb").glob("*.txt"))
    assert files == ["bob.txt", "eve.txt", "s_.._001.txt"]
    text = (tmp_path / "fb" / "s_.._001.txt").read_text()
    assert text.startswith(f"ann: {points.points('observe') + points.points('capstone')} of ")
    assert f"04_a.ipynb update: wrong (0/{points.points('update')}) =oops" in text
    assert "not graded: not a learner's copy" in (tmp_path / "fb" / "eve.txt").read_text()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "mine.txt").write_text("x")
    with pytest.raises(ValueError, match="--feedback: .* did not write"):
        gradebook.write_feedback(tmp_path / "other", ROWS, COURSE, {})


@pytest.mark.parametrize("text, fragment", [("folder,name\na,b\n", "needs a header with the columns folder and id"),
                                            ("folder,id\na,\n", "line 2: a folder and an id are both needed"),
                                            ("folder,id\na,1\na,2\n", "line 3: a appears twice"),
                                            ("folder,id\na,1\nb,1\n", "line 3: 1 appears twice")])
def test_a_bad_roster_is_one_clear_line(tmp_path, text, fragment):
    (tmp_path / "r.csv").write_text(text)
    with pytest.raises(ValueError, match=fragment):
        gradebook.read_roster(tmp_path / "r.csv")
    (tmp_path / "ok.csv").write_text("\ufefffolder , id ,email\nann, s001 ,a@x\n")
    assert gradebook.read_roster(tmp_path / "ok.csv") == {"ann": "s001"}


def write_nb(path, *sources):
    cells = [{"cell_type": "code", "source": s, "metadata": {}, "outputs": [], "execution_count": None} for s in sources]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": cells}))


def test_grade_writes_the_gradebook_and_the_feedback_from_the_roster(tmp_path, capsys):
    imports = "from ekfslam_edu.exercises import ch04_update"
    check = "\n\nch04_update.check_observe(my_observe)\n"
    write_nb(tmp_path / "instructor" / "04_a.ipynb", imports,
             f"def my_observe(pose, landmark):\n    {BEGIN}\n    return 1\n    {END}" + check)
    for name in ("ann", "bob"):
        write_nb(tmp_path / name / "04_a.ipynb", imports,
                 'def my_observe(pose, landmark):\n    raise NotImplementedError("x")' + check)
    (tmp_path / "roster.csv").write_text("folder,id\nann,s001\n")
    argv = ["grade", str(tmp_path / "ann"), str(tmp_path / "bob"), "--out", str(tmp_path / "g.csv"),
            "--notebooks", str(tmp_path / "instructor"), "--roster", str(tmp_path / "roster.csv"),
            "--gradebook", str(tmp_path / "book.csv"), "--feedback", str(tmp_path / "fb"), "--isolation", "none"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "1 folder(s) not in --roster, their id is the folder name: bob" in out
    book = list(csv.reader((tmp_path / "book.csv").open()))
    assert [r[:2] for r in book[1:]] == [["s001", "ann"], ["bob", "bob"]] and book[1][-1] == "0"
    assert sorted(p.name for p in (tmp_path / "fb").glob("*.txt")) == ["bob.txt", "s001.txt"]
    assert main([*argv[:-2], "--roster", str(tmp_path / "nope.csv")]) == 2
    assert capsys.readouterr().err.startswith("error: --roster: ")
