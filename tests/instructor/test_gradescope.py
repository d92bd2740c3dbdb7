"""The Gradescope bundle: its files, and a run on a fake /autograder tree with the same sandboxed checks."""

from __future__ import annotations

import json
import subprocess
import zipfile

import pytest

from ekfslam_edu.__main__ import main
from ekfslam_edu.instructor import gradescope, points, sandbox
from ekfslam_edu.instructor.student_edition import BEGIN, END

pytest.importorskip("IPython")
IMPORTS = "import numpy as np\nfrom ekfslam_edu.exercises import ch04_update"
SOLVED = """    x, y, theta = pose
    dx, dy = landmark[0] - x, landmark[1] - y
    q = dx * dx + dy * dy
    sq = np.sqrt(q)
    z_hat = np.array([sq, (np.arctan2(dy, dx) - theta + np.pi) % (2 * np.pi) - np.pi])
    if z_hat[1] == -np.pi:
        z_hat[1] = np.pi
    return z_hat, np.array([[-sq * dx, -sq * dy, 0.0, sq * dx, sq * dy], [dy, -dx, -q, -dy, dx]]) / q"""


def write_nb(path, *sources):
    cells = [{"cell_type": "code", "source": s, "metadata": {}, "outputs": [], "execution_count": None} for s in sources]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": cells}))


def cell(body):
    return f"def my_observe(pose, landmark):\n{body}\n\nch04_update.check_observe(my_observe)\n"


@pytest.fixture
def checkout(tmp_path):
    """An instructor checkout: the course's package committed, one notebook with one exercise."""
    repo = tmp_path / "instructor"
    write_nb(repo / "notebooks" / "04_observe.ipynb", IMPORTS, cell(f"    {BEGIN}\n{SOLVED}\n    {END}"))
    (repo / "ekfslam_edu").mkdir()
    (repo / "ekfslam_edu" / "__init__.py").write_text("")
    (repo / "tests").mkdir()
    (repo / "tests" / "test_answers.py").write_text("holds answers\n")
    (repo / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@x.invalid", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@x.invalid", "PATH": "/usr/bin:/bin"}
    for args in (["init", "-q", "-b", "main"], ["add", "-A"], ["commit", "-q", "-m", "c"]):
        subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True, env=env)
    return repo


def test_the_bundle_holds_gradescopes_files_and_no_answer(checkout, tmp_path, capsys):
    bundle = tmp_path / "autograder.zip"
    assert main(["grade", "--gradescope-bundle", str(bundle), "--notebooks", str(checkout / "notebooks"),
                 "--seed", "7", "--isolation", "none"]) == 0
    assert "a Gradescope autograder for 1 exercises in 1 notebooks" in capsys.readouterr().out
    with zipfile.ZipFile(bundle) as zf:
        names = zf.namelist()
        modes = {i.filename: i.external_attr >> 16 for i in zf.infolist()}
        config = json.loads(zf.read("grading.json"))
    assert {"setup.sh", "run_autograder", "grading.json"} <= set(names)
    assert modes["run_autograder"] & 0o111 and modes["setup.sh"] & 0o111
    assert "course/pyproject.toml" in names and "course/ekfslam_edu/__init__.py" in names
    assert not any("notebooks" in n or "tests/" in n for n in names), names
    assert config["seed"] == 7 and config["course"]["04_observe.ipynb"][0]["function"] == "my_observe"
    assert "BEGIN SOLUTION" not in json.dumps(config) and "arctan2" not in json.dumps(config)
    for script in ("setup.sh", "run_autograder"):
        (tmp_path / script).write_bytes(zipfile.ZipFile(bundle).read(script))
        assert subprocess.run(["bash", "-n", str(tmp_path / script)]).returncode == 0
    assert main(["grade", str(tmp_path), "--gradescope-bundle", str(bundle)]) == 2
    assert "give no DIR and no --out" in capsys.readouterr().err


@pytest.mark.parametrize("body, status", [(SOLVED, "passed"), ("    return 0", "failed"),
                                          ('    raise NotImplementedError("x")', "failed")])
def test_run_autograder_writes_results_json_on_a_fake_autograder_tree(checkout, tmp_path, body, status):
    bundle = tmp_path / "autograder.zip"
    assert main(["grade", "--gradescope-bundle", str(bundle), "--notebooks", str(checkout / "notebooks"),
                 "--seed", "7", "--isolation", sandbox.isolation_available(), "--timeout", "60"]) == 0
    root = tmp_path / "autograder"
    zipfile.ZipFile(bundle).extractall(root / "source")
    (root / "results").mkdir()
    write_nb(root / "submission" / "notebooks" / "04_observe.ipynb", IMPORTS, cell(body))
    assert gradescope.run(root) == 0
    result = json.loads((root / "results" / "results.json").read_text())
    worth = points.points("observe")
    assert result["tests"][0]["name"] == "04_observe: observe" and result["tests"][0]["max_score"] == worth
    assert result["tests"][0]["status"] == status
    assert result["score"] == (worth if status == "passed" else 0)


def test_run_autograder_refuses_less_isolation_than_the_bundle_asks(checkout, tmp_path, monkeypatch):
    bundle = tmp_path / "autograder.zip"
    assert main(["grade", "--gradescope-bundle", str(bundle), "--notebooks", str(checkout / "notebooks"),
                 "--isolation", "namespaces"]) == 0
    root = tmp_path / "autograder"
    zipfile.ZipFile(bundle).extractall(root / "source")
    write_nb(root / "submission" / "04_observe.ipynb", IMPORTS, cell(SOLVED))
    monkeypatch.setattr(sandbox, "isolation_available", lambda: "none")
    assert gradescope.run(root) == 1
    result = json.loads((root / "results" / "results.json").read_text())
    assert result["score"] == 0 and result["tests"] == [] and "could not isolate" in result["output"]
