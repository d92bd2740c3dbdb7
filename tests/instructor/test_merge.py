"""Errata without conflicts: a mid-term fix pulled into a notebook the learner edited, merged by nbdime's driver
as the student repository's own set-up configures it (.gitattributes; `nbdime config-git --enable`)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from ekfslam_edu.instructor import student_repo
from ekfslam_edu.instructor.student_edition import BEGIN, END

nbformat = pytest.importorskip("nbformat")
pytestmark = pytest.mark.skipif(shutil.which("git-nbmergedriver") is None and shutil.which("nbdime") is None,
                                reason="nbdime is not installed")


def git(cwd, *args, check=True):
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=check)


def notebook(source):
    return {"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": [
        {"cell_type": "markdown", "metadata": {}, "source": "Write my_f."},
        {"cell_type": "code", "metadata": {}, "outputs": [], "execution_count": None, "source": source}]}


@pytest.fixture
def course(tmp_path, monkeypatch):
    """An instructor checkout, its student repository and a learner's clone; git's global config in tmp."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("GIT_CONFIG_GLOBAL", str(tmp_path / "home" / ".gitconfig"))
    (tmp_path / "home").mkdir()
    for var, value in (("GIT_AUTHOR_NAME", "t"), ("GIT_AUTHOR_EMAIL", "t@example.invalid"),
                       ("GIT_COMMITTER_NAME", "t"), ("GIT_COMMITTER_EMAIL", "t@example.invalid")):
        monkeypatch.setenv(var, value)
    instructor = tmp_path / "instructor"
    (instructor / "notebooks").mkdir(parents=True)
    (instructor / "README.md").write_text("# course\n")
    cell = f"def my_f(x):\n    {BEGIN}\n    return 2 * x\n    {END}\n\ncheck(my_f)\n"
    (instructor / "notebooks" / "04_a.ipynb").write_text(json.dumps(notebook(cell), indent=1))
    git(tmp_path, "init", "-q", "-b", "main", str(instructor))
    git(instructor, "add", "-A")
    git(instructor, "commit", "-q", "-m", "course")
    student = tmp_path / "student"
    student_repo.write_student_repo(student, instructor)
    learner = tmp_path / "learner"
    git(tmp_path, "clone", "-q", student.as_uri(), str(learner))
    return instructor, student, learner


def learner_answers(learner):
    path = learner / "notebooks" / "04_a.ipynb"
    nb = json.loads(path.read_text())
    src = "".join(nb["cells"][1]["source"]).replace('    # YOUR CODE HERE\n    raise NotImplementedError("your code here")',
                                                     "    y = 2 * x  # my answer\n    return y")
    nb["cells"][1]["source"] = src
    nb["cells"][1]["outputs"] = [{"output_type": "stream", "name": "stdout", "text": "✓ my_f\n"}]
    nb["cells"][1]["execution_count"] = 1
    path.write_text(json.dumps(nb, indent=1))
    git(learner, "commit", "-q", "-am", "my answer")


def instructor_fixes_the_same_cell(instructor, student):
    path = instructor / "notebooks" / "04_a.ipynb"
    path.write_text(path.read_text().replace("def my_f(x):", "def my_f(x, scale=2):").replace("Write my_f.", "Write my_f (fixed)."))
    git(instructor, "commit", "-q", "-am", "mid-term fix")
    assert student_repo.write_student_repo(student, instructor)["changed"]


def test_the_student_repository_asks_git_to_merge_notebooks_with_nbdime(course):
    _, student, _ = course
    assert "*.ipynb merge=jupyternotebook" in (student / ".gitattributes").read_text()


def test_without_the_driver_a_pull_leaves_a_notebook_that_does_not_open(course):
    instructor, student, learner = course
    learner_answers(learner)
    instructor_fixes_the_same_cell(instructor, student)
    assert git(learner, "pull", "-q", "--no-rebase", check=False).returncode != 0
    with pytest.raises(ValueError):                                  # nbformat's NotJSONError
        nbformat.read(learner / "notebooks" / "04_a.ipynb", as_version=4)


@pytest.mark.slow                 # real git merges through nbdime's driver: seconds of CPU
def test_with_nbdime_configured_the_notebook_opens_and_keeps_the_learners_work(course):
    instructor, student, learner = course
    subprocess.run(["nbdime", "config-git", "--enable"], cwd=learner, check=True, capture_output=True)
    learner_answers(learner)
    instructor_fixes_the_same_cell(instructor, student)
    git(learner, "pull", "-q", "--no-rebase", check=False)
    nb = nbformat.read(learner / "notebooks" / "04_a.ipynb", as_version=4)       # opens
    nbformat.validate(nb)
    text = json.dumps(nb)
    assert "y = 2 * x  # my answer" in text                                          # nothing of the learner lost
    assert "Write my_f (fixed)." in text                                             # the fix elsewhere arrives


@pytest.mark.slow                 # real git merges through nbdime's driver: seconds of CPU
def test_nbgitpuller_with_nbdime_configured_keeps_the_notebook_and_the_work(course, tmp_path):
    puller = pytest.importorskip("nbgitpuller.pull")
    instructor, student, _ = course
    start = Path(student_repo.__file__).resolve().parents[2] / "binder" / "start"
    assert subprocess.run(["bash", str(start), "true"], capture_output=True).returncode == 0   # the image's set-up
    home = tmp_path / "hub" / "course"
    "".join(puller.GitPuller(student.as_uri(), str(home), branch="main").pull())
    path = home / "notebooks" / "04_a.ipynb"
    nb = json.loads(path.read_text())
    nb["cells"][1]["source"] = "".join(nb["cells"][1]["source"]).replace(
        '    # YOUR CODE HERE\n    raise NotImplementedError("your code here")', "    y = 2 * x  # my answer\n    return y")
    path.write_text(json.dumps(nb, indent=1))
    instructor_fixes_the_same_cell(instructor, student)
    "".join(puller.GitPuller(student.as_uri(), str(home), branch="main").pull())
    merged = nbformat.read(path, as_version=4)
    assert "y = 2 * x  # my answer" in json.dumps(merged) and "Write my_f (fixed)." in json.dumps(merged)
