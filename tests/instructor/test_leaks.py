"""Nothing of an answer in the student repository: solution-tagged cells, raw cells, notebooks in subfolders,
attachments, tests holding answers, unsafe links, and the leak check over every file."""

import base64
import json
import os
import subprocess

import pytest

from ekfslam_edu.__main__ import main
from ekfslam_edu.instructor import leaks, student_edition, student_repo
from ekfslam_edu.instructor.student_edition import BEGIN, END

SECRET = "secret_answer = np.linalg.solve(S, nu) * 3"


def git(cwd, *args):
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout


def notebook(*cells):
    return {"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": list(cells)}


def cell(kind, source, tags=None, **extra):
    c = {"cell_type": kind, "source": source, "metadata": {"tags": tags} if tags else {}, **extra}
    if kind == "code":
        c.update(outputs=[], execution_count=None)
    return c


@pytest.fixture
def instructor(tmp_path, monkeypatch):
    for var, value in (("GIT_AUTHOR_NAME", "t"), ("GIT_AUTHOR_EMAIL", "t@example.invalid"),
                       ("GIT_COMMITTER_NAME", "t"), ("GIT_COMMITTER_EMAIL", "t@example.invalid")):
        monkeypatch.setenv(var, value)
    repo = tmp_path / "instructor"
    (repo / "notebooks" / "extra").mkdir(parents=True)
    (repo / "tests" / "instructor").mkdir(parents=True)
    (repo / "README.md").write_text("# course\n")
    picture = base64.b64encode(f"the answer:\n{SECRET}\n".encode()).decode()
    nb = notebook(cell("markdown", "Prose the learner keeps.", attachments={"a.png": {"image/png": picture}}),
                  cell("code", f"def my_f(S, nu):\n    {BEGIN}\n    {SECRET}\n    {END}\n\ncheck(my_f)"),
                  cell("markdown", "Why it works: the tagged_explanation_of_the_answer holds.", tags=["solution"]),
                  cell("raw", f"{BEGIN}\nraw_answer_line = observe(pose) + 2\n{END}"),
                  cell("markdown", f"Look:\n{BEGIN}\nmarkdown_answer = the prose answer\n{END}",
                       attachments={"b.png": {"image/png": picture}}))
    (repo / "notebooks" / "04_x.ipynb").write_text(json.dumps(nb))
    extra = notebook(cell("code", f"def g():\n    {BEGIN}\n    hidden_extra_answer = 42 + 1\n    {END}"))
    (repo / "notebooks" / "extra" / "05_y.ipynb").write_text(json.dumps(extra))
    (repo / "tests" / "test_holds_answer.py").write_text(f"def test_a():\n    {SECRET}\n")
    (repo / "tests" / "test_clean.py").write_text("def test_b():\n    assert True\n")
    (repo / "tests" / "instructor" / "test_grading.py").write_text("def test_c():\n    pass\n")
    (repo / "pkg.py").write_text(f"def reference(S, nu):\n    {SECRET}\n")
    git(tmp_path, "init", "-q", "-b", "main", str(repo))
    git(repo, "add", "-A")
    git(repo, "commit", "-q", "-m", "course")
    return repo


def every_text(tree):
    return "\n".join(p.read_bytes().decode("utf-8", "replace") for p in tree.rglob("*")
                     if p.is_file() and ".git" not in p.relative_to(tree).parts)


def test_no_answer_reaches_the_student_repository_and_the_rest_is_reported(instructor, tmp_path):
    out = student_repo.write_student_repo(tmp_path / "student", instructor)
    text = every_text(tmp_path / "student")
    for answer in ("tagged_explanation", "raw_answer_line", "markdown_answer", "hidden_extra_answer", "test_c"):
        assert answer not in text, answer
    assert "Prose the learner keeps." in text and "b.png" not in text and "a.png" in text
    assert out["notebooks"] == {"notebooks/04_x.ipynb": 4, "notebooks/extra/05_y.ipynb": 1}
    assert out["dropped"] == ["tests/test_holds_answer.py"]
    assert (tmp_path / "student" / "tests" / "test_clean.py").is_file()
    # what is left: the package's line, and the attachment the learner's prose keeps, both reported
    assert sorted({f for f, _, _ in out["leaks"]}) == ["notebooks/04_x.ipynb", "pkg.py"]
    assert all(origin == "notebooks/04_x.ipynb: cell 1" for _, _, origin in out["leaks"])


def test_strict_refuses_to_publish_a_leak_in_one_line(instructor, tmp_path, capsys):
    assert main(["student-repo", str(tmp_path / "student"), "--checkout", str(instructor), "--strict"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a line of the answer in notebooks/04_x.ipynb: cell 1" in err, err
    assert not (tmp_path / "student").exists()


def test_a_released_chapter_keeps_its_solutions(instructor, tmp_path, capsys):
    assert main(["student-repo", str(tmp_path / "student"), "--checkout", str(instructor), "--release", "04"]) == 0
    text = (tmp_path / "student" / "notebooks" / "04_x.ipynb").read_text()
    assert "tagged_explanation" in text and "raw_answer_line" in text and "secret_answer" in text
    assert "hidden_extra_answer" not in every_text(tmp_path / "student")
    assert "chapters released: 04" in capsys.readouterr().out
    assert main(["student-repo", str(tmp_path / "s2"), "--checkout", str(instructor), "--release", "09"]) == 2
    assert "error: --release: no chapter 09" in capsys.readouterr().err


@pytest.mark.parametrize("target", ["/etc/passwd", "../../outside", "../notebooks/../../x"])
def test_an_unsafe_link_is_refused_in_one_line(instructor, tmp_path, capsys, target):
    os.symlink(target, instructor / "notebooks" / "link")
    git(instructor, "add", "-A")
    git(instructor, "commit", "-q", "-m", "a link")
    assert main(["student-repo", str(tmp_path / "student"), "--checkout", str(instructor)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: notebooks/link: a link to") and "unsafe links" in err and err.count("\n") == 1, err
    assert not (tmp_path / "student").exists()


def test_a_safe_link_inside_the_tree_is_kept(instructor, tmp_path):
    os.symlink("04_x.ipynb", instructor / "notebooks" / "same.ipynb.txt")
    git(instructor, "add", "-A")
    git(instructor, "commit", "-q", "-m", "a link")
    student_repo.write_student_repo(tmp_path / "student", instructor)
    assert os.readlink(tmp_path / "student" / "notebooks" / "same.ipynb.txt") == "04_x.ipynb"


@pytest.mark.parametrize("line, is_trivial", [("return x", True), ("    pass", True), ("])", True),
                                               ("return z_hat, H_nu", True), ("# a comment", True),
                                               ("from ekfslam_edu.exercises import ExerciseFailed", True),
                                               ("for _ in range(3):", True), ("n = mean.size", True),
                                               ("q = float(delta @ delta)", False),
                                               ("return np.array([r, phi]), H", False)])
def test_trivial_lines_are_the_ones_that_carry_no_answer(line, is_trivial):
    assert leaks.trivial(leaks.normalise(line)) is is_trivial


@pytest.mark.skipif(not student_edition.has_solutions(), reason="the student edition: no solutions")
# Slow (full test command only): it writes the student repository of the whole real course, which is what it
# checks; the tests above show each leak on a small instructor repository.
@pytest.mark.slow
def test_the_course_student_repository_holds_no_answer_outside_the_package(tmp_path):
    """The real course: no test, notebook or doc of the student repository holds an answer line; what the
    check still finds is in the package (its reference implementations and the checks' helpers)."""
    out = student_repo.write_student_repo(tmp_path / "student", student_edition.NOTEBOOKS.parent)
    assert not any(f.startswith("tests/") for f, _, _ in out["leaks"])
    outside = sorted({f for f, _, _ in out["leaks"] if not f.startswith("ekfslam_edu/")})
    assert outside == [], outside
    assert "tests/exercises/test_capstone.py" not in out["dropped"]          # left out by name, before the scan
    assert not (tmp_path / "student" / "tests" / "exercises" / "test_capstone.py").exists()
    assert not (tmp_path / "student" / "tests" / "instructor").exists()
