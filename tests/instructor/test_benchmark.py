"""grade --benchmark: the measures and the verdicts it prints (with a stand-in for the grading itself)."""

from ekfslam_edu.__main__ import main
from ekfslam_edu.instructor import benchmark

COURSE = {"04_a.ipynb": [{"exercise": "observe"}, {"exercise": "update"}]}


def fake_grade_class(dirs, course, **kwargs):
    solved = dirs[0].name == "notebooks"
    return [{"learner": dirs[0].name, "notebook": "04_a.ipynb", "exercise": e["exercise"],
             "status": "passed" if solved and e["exercise"] == "observe" else "not solved", "detail": "why"}
            for e in course["04_a.ipynb"]]


def test_the_benchmark_prints_ratios_and_every_verdict_that_did_not_pass():
    lines = []
    out = benchmark.run(fake_grade_class, COURSE, jobs=2, timeout=10, seed=1, isolation="none", say=lines.append)
    assert lines[0].startswith("solved learner: 1/2 exercises passed, CPU ") and lines[0].endswith("the 40 s target")
    assert lines[1].startswith("unchanged student edition: 0/2 passed")
    assert "a class of 40 solved learners with --jobs 2" in lines[2] and lines[2].endswith("the 15 min target")
    assert lines[3] == "  not passed: 04_a.ipynb update: not solved: why"
    assert out["class_wall"] >= 0


def test_the_benchmark_takes_no_learner(tmp_path, capsys):
    assert main(["grade", "--benchmark", str(tmp_path)]) == 2
    assert "error: --benchmark: grades this checkout's own editions" in capsys.readouterr().err
