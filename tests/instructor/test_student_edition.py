"""The student edition (solutions stubbed, outputs cleared) and the hint ladders of every exercise."""

import importlib
import json
import pkgutil
import re
import subprocess

import pytest

from ekfslam_edu import exercises
from ekfslam_edu.instructor import student_edition, student_repo
from ekfslam_edu.__main__ import main
from ekfslam_edu.instructor.student_edition import BEGIN, END, NOTEBOOKS, clear_solutions, solution_blocks, student_notebook

CELL = f"""def my_f(x):
    # --- the learner's part ---
    {BEGIN}
    y = x * 2  # the answer
    return y
    {END}


check(my_f)"""


def code_cell(source, outputs=()):
    return {"cell_type": "code", "source": source, "metadata": {"execution": {"x": 1}}, "outputs": list(outputs),
            "execution_count": 3}


def notebook(*cells):
    return {"nbformat": 4, "nbformat_minor": 5, "metadata": {"widgets": {"state": {}}}, "cells": list(cells)}


# ------------------------------------------------------------------ clearing solutions
def test_clear_solutions_replaces_the_block_with_an_indented_stub():
    text, n = clear_solutions(CELL)
    assert n == 1
    assert text.split("\n") == ["def my_f(x):", "    # --- the learner's part ---", "    # YOUR CODE HERE",
                                '    raise NotImplementedError("your code here")', "", "", "check(my_f)"]
    assert solution_blocks(CELL) == [["    y = x * 2  # the answer", "    return y"]]


@pytest.mark.parametrize("source, fragment", [
    (f"{BEGIN}\nx = 1", f"{BEGIN} without {END}"),
    (f"x = 1\n{END}", f"line 2: {END} without {BEGIN}"),
    (f"{BEGIN}\n{BEGIN}\n{END}", f"line 2: {BEGIN} inside another"),
])
def test_unpaired_markers_are_refused_naming_the_cell(source, fragment):
    with pytest.raises(ValueError, match=re.escape(f"nb.ipynb: cell 1: {fragment}")):
        student_notebook(notebook(code_cell("x = 0"), code_cell(source)), "nb.ipynb")


@pytest.mark.parametrize("begin, end", [("### begin solution", "### End Solution"), ("###  BEGIN SOLUTION", "### END  solution")])
def test_markers_match_in_any_case(begin, end):
    text, n = clear_solutions(f"def f():\n    {begin}\n    return 42\n    {end}\n")
    assert n == 1 and "42" not in text and "NotImplementedError" in text


@pytest.mark.parametrize("line", ["#BEGIN SOLUTION", "# begin solution", "### BEGIN SOLUTION here", "### END_SOLUTION"])
def test_a_malformed_marker_is_refused_naming_the_notebook_and_cell(tmp_path, capsys, line):
    src = write_notebooks(tmp_path / "nb", a=CELL, b=f"{BEGIN}\nx = 1\n{END}\n{line}\ny = 2")
    assert main(["student-edition", "--out", str(tmp_path / "students"), "--notebooks", str(src)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: b.ipynb: cell 0: line 4: malformed solution marker") and err.count("\n") == 1, err
    assert not (tmp_path / "students").exists()


def test_student_notebook_clears_outputs_and_keeps_the_instructor_notebook():
    nb = notebook({"cell_type": "markdown", "source": f"Why?\n{BEGIN}\nBecause.\n{END}", "metadata": {}},
                  code_cell(CELL, [{"output_type": "stream", "name": "stdout", "text": "✓"}]))
    before = json.dumps(nb, sort_keys=True)
    student, n = student_notebook(nb)
    assert n == 2 and json.dumps(nb, sort_keys=True) == before
    md, code = student["cells"]
    assert "".join(md["source"]) == "Why?\nYOUR ANSWER HERE" and "Because" not in "".join(md["source"])
    assert code["outputs"] == [] and code["execution_count"] is None and "execution" not in code["metadata"]
    assert "y = x * 2" not in "".join(code["source"]) and "widgets" not in student["metadata"]


def write_notebooks(folder, **sources):
    folder.mkdir()
    for name, src in sources.items():
        (folder / f"{name}.ipynb").write_text(json.dumps(notebook(code_cell(src))), encoding="utf-8")
    return folder


def test_write_student_edition_refuses_a_non_empty_out_and_replaces_it_with_force(tmp_path):
    src = write_notebooks(tmp_path / "nb", a=CELL, b="x = 1")
    out = tmp_path / "students"
    assert student_edition.write_student_edition(out, src) == {"a.ipynb": 1, "b.ipynb": 0}
    before = (out / "b.ipynb").read_bytes()
    with pytest.raises(ValueError, match="--out: .* not empty .*--force"):
        student_edition.write_student_edition(out, src)
    assert (out / "b.ipynb").read_bytes() == before
    (src / "b.ipynb").unlink()
    student_edition.write_student_edition(out, src, force=True)
    assert sorted(p.name for p in out.glob("*.ipynb")) == ["a.ipynb"]             # replaced whole, not merged
    assert "NotImplementedError" in (out / "a.ipynb").read_text(encoding="utf-8")


def test_a_broken_notebook_leaves_no_student_folder(tmp_path, capsys):
    src = write_notebooks(tmp_path / "nb", a=CELL, b=f"{BEGIN}\nx = 1")
    out = tmp_path / "students"
    assert main(["student-edition", "--out", str(out), "--notebooks", str(src)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"error: b.ipynb: cell 0: {BEGIN} without {END}", err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["nb"]    # no temporary folder left


@pytest.mark.parametrize("argv, fragment", [
    ([], "error: --out: required"),
    (["--out", "{tmp}/s", "--notebooks", "{tmp}/missing"], "error: --notebooks: "),
    (["--out", "{tmp}/s", "--bogus"], "error: unrecognized arguments: --bogus"),
])
def test_bad_arguments_give_one_line(tmp_path, capsys, argv, fragment):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["student-edition", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(fragment) and err.count("\n") == 1, err


# ------------------------------------------------------------------ hint ladders
def chapter_modules():
    return [importlib.import_module(f"ekfslam_edu.exercises.{m.name}")
            for m in pkgutil.iter_modules(exercises.__path__) if re.match(r"ch\d\d_", m.name)]


def test_every_exercise_has_a_ladder_of_at_least_three_hints():
    for mod in chapter_modules():
        checks = {getattr(mod, n).exercise for n in dir(mod)
                  if n.startswith("check_") and hasattr(getattr(mod, n), "exercise")}
        plain = [n for n in dir(mod) if n.startswith("check_") and not hasattr(getattr(mod, n), "exercise")]
        assert not plain, f"{mod.__name__}: checks without @exercise: {plain}"
        assert checks, mod.__name__
        assert set(mod.hint.hints) == checks, mod.__name__
        for name, ladder in mod.hint.hints.items():
            assert len(ladder) >= 3 and len(set(ladder)) == len(ladder), (mod.__name__, name)


def test_the_ladder_advances_one_hint_per_call_then_stops(capsys):
    hint = exercises.hint_ladder({"observe": ["first", "second", "third"], "update": ["a", "b", "c"]})
    for _ in range(4):
        hint("observe")
    hint("update")
    out = capsys.readouterr().out.splitlines()
    assert out[:3] == ["hint 1/3 for 'observe': first", "hint 2/3 for 'observe': second",
                       "hint 3/3 for 'observe': third"]
    assert out[3].startswith("no more hints for 'observe'") and out[4] == "  third"
    assert out[5] == "hint 1/3 for 'update': a"                       # each exercise has its own ladder
    hint("observe", reset=True)
    assert capsys.readouterr().out == "hint 1/3 for 'observe': first\n"
    with pytest.raises(ValueError, match="exercise: unknown name 'obs'"):
        hint("obs")
    with pytest.raises(ValueError, match=r"hints\['x'\]: at least three"):
        exercises.hint_ladder({"x": ["only", "two"]})


# ------------------------------------------------------------------ the generated edition, end to end
def code_lines(text):
    """Code lines of a cell without comments and surrounding blanks (a ``#`` inside quotes is kept)."""
    out = []
    for line in text.split("\n"):
        m = re.match(r"""^((?:[^#'"]|'[^']*'|"[^"]*")*)#.*$""", line)
        out.append((m.group(1) if m else line).strip())
    return out


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("edition") / "notebooks"
    counts = student_edition.write_student_edition(out, NOTEBOOKS)
    return out, counts


@pytest.mark.slow
@pytest.mark.skipif(not student_edition.has_solutions(), reason="the student edition: its notebooks hold no solutions")
def test_every_exercise_notebook_has_solutions_and_none_leaks(generated):
    out, counts = generated
    assert sorted(counts) == sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    for path in sorted(NOTEBOOKS.glob("*.ipynb")):
        nb = json.loads(path.read_text(encoding="utf-8"))
        sources = ["".join(c["source"]) for c in nb["cells"]]
        defined = {m for s in sources for m in re.findall(r"^def (\w+)\(", s, re.M)}
        checked = {m for s in sources for m in re.findall(r"\bch\d\d_\w+\.check_\w+\((\w+)", s)}
        if defined & checked:                      # the notebook checks a function it defines: an exercise
            assert counts[path.name] >= 1, f"{path.name}: exercise checks but no {BEGIN} block"
        solution = {line for s in sources for block in solution_blocks(s) for line in code_lines("\n".join(block))}
        # short idioms (`return out`, `i += 1`, `n = mean.size`) say nothing about the answer
        solution = {line for line in solution if len(line.replace(" ", "")) >= 20}
        student = json.loads((out / path.name).read_text(encoding="utf-8"))
        shown = {line for c in student["cells"] for line in code_lines("".join(c["source"]))}
        assert not solution & shown, f"{path.name}: solution lines in the student edition: {solution & shown}"


@pytest.mark.slow
def test_every_student_notebook_runs_top_to_bottom(generated, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    out, counts = generated
    for path in sorted(out.glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        # raises CellExecutionError, naming the cell, if any cell fails
        nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                resources={"metadata": {"path": str(out)}}).execute()
        text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
        assert "Traceback" not in text, path.name
        if counts[path.name]:
            assert text.count("not solved yet — ") >= 1, f"{path.name}: no unsolved check reported"


# ------------------------------------------------------------------ the student repository: its own history
def git(cwd, *args):
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout


@pytest.fixture
def instructor(tmp_path, monkeypatch):
    """A small instructor checkout with two commits, each holding a solution."""
    for var, value in (("GIT_AUTHOR_NAME", "t"), ("GIT_AUTHOR_EMAIL", "t@example.invalid"),
                       ("GIT_COMMITTER_NAME", "t"), ("GIT_COMMITTER_EMAIL", "t@example.invalid")):
        monkeypatch.setenv(var, value)
    repo = tmp_path / "instructor"
    (repo / "notebooks").mkdir(parents=True)
    (repo / "notebooks" / "nbval_sanitize.cfg").write_text("[wall]\nregex: \\d+ s\nreplace: T\n")
    (repo / "README.md").write_text("# course\n\nread me\n")
    (repo / "pkg.py").write_text("ANSWER = 'in the package'\n")
    git(tmp_path, "init", "-q", "-b", "main", str(repo))
    for secret in ("first_secret_line = 1", "second_secret_line = 2"):
        cell = f"def my_f(x):\n    {BEGIN}\n    {secret}\n    {END}\n"
        (repo / "notebooks" / "01_a.ipynb").write_text(json.dumps(notebook(code_cell(cell))), encoding="utf-8")
        git(repo, "add", "-A")
        git(repo, "commit", "-q", "-m", f"solution {secret}")
    return repo


def test_the_student_repo_has_no_path_back_to_the_solutions(instructor, tmp_path):
    student = tmp_path / "student"
    out = student_repo.write_student_repo(student, instructor)
    assert out["created"] and out["notebooks"] == {"notebooks/01_a.ipynb": 1}
    learner = tmp_path / "learner"
    git(tmp_path, "clone", "-q", student.as_uri(), str(learner))
    git(learner, "fetch", "-q", "--all")
    history = git(learner, "log", "--all", "-p", "--format=%H %B")
    assert "secret_line" not in history and "NotImplementedError" in history
    assert git(learner, "rev-list", "--all", "--count").strip() == "1"           # no parent, no other ref
    assert [line.split()[1] for line in git(learner, "ls-remote", "origin").splitlines()] == ["HEAD", "refs/heads/main"]
    assert (learner / "notebooks" / "nbval_sanitize.cfg").is_file() and (learner / "pkg.py").is_file()
    assert "Student edition" in (learner / "README.md").read_text()
    assert not student_edition.has_solutions(learner / "notebooks") and student_edition.has_solutions(instructor / "notebooks")


def test_a_refresh_is_one_more_commit_the_learner_pulls(instructor, tmp_path):
    student = tmp_path / "student"
    first = student_repo.write_student_repo(student, instructor)["commit"]
    learner = tmp_path / "learner"
    git(tmp_path, "clone", "-q", student.as_uri(), str(learner))
    (instructor / "notebooks" / "02_b.ipynb").write_text(json.dumps(notebook(code_cell("fixed = True"))))
    git(instructor, "add", "-A")
    git(instructor, "commit", "-q", "-m", "a fix")
    out = student_repo.write_student_repo(student, instructor)
    assert not out["created"] and out["changed"] and out["commit"] != first
    assert git(student, "rev-list", "--count", "HEAD").strip() == "2"
    git(learner, "pull", "-q", "--ff-only")
    assert (learner / "notebooks" / "02_b.ipynb").is_file()
    assert "secret_line" not in git(learner, "log", "--all", "-p")
    assert student_repo.write_student_repo(student, instructor)["changed"] is False    # nothing new: no commit


def test_the_student_repo_command_refuses_what_it_did_not_make(instructor, tmp_path, capsys):
    other = tmp_path / "other"
    git(tmp_path, "init", "-q", str(other))
    (other / "keep.txt").write_text("mine")
    inside = instructor / "student"
    for target, fragment in ((other, "not made by this command"), (inside, "inside the instructor checkout")):
        assert main(["student-repo", str(target), "--checkout", str(instructor)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: --repo: {target}") and fragment in err and err.count("\n") == 1, err
    assert (other / "keep.txt").read_text() == "mine" and not inside.exists()
    student = tmp_path / "student"
    assert main(["student-repo", str(student), "--checkout", str(instructor)]) == 0
    (student / "notebooks" / "01_a.ipynb").write_text("edited")
    assert main(["student-repo", str(student), "--checkout", str(instructor)]) == 2
    assert "uncommitted changes" in capsys.readouterr().err


# ------------------------------------------------------------------ updates that reach learners (nbgitpuller)
def pull(url, folder):
    """What a learner's click on the nbgitpuller link does (nbgitpuller's own GitPuller)."""
    puller = pytest.importorskip("nbgitpuller.pull")
    return "".join(puller.GitPuller(url, str(folder), branch="main").pull())


def learner_solves_and_runs(path):
    """The learner replaces the stub with an answer and runs the cell; Jupyter saves sources and outputs."""
    nb = json.loads(path.read_text(encoding="utf-8"))
    cell = nb["cells"][0]
    stub = ["    # YOUR CODE HERE\n", '    raise NotImplementedError("your code here")\n']
    k = cell["source"].index(stub[0])
    assert cell["source"][k:k + 2] == stub
    cell["source"][k:k + 2] = ["    y = 2 * x\n", "    return y\n"]
    cell["execution_count"] = 1
    cell["outputs"] = [{"output_type": "stream", "name": "stdout", "text": ["✓ my_f\n"]}]
    path.write_text(json.dumps(nb, indent=1, sort_keys=True, ensure_ascii=False) + "\n", encoding="utf-8")


def publish(instructor, student, change):
    change()
    git(instructor, "add", "-A")
    git(instructor, "commit", "-q", "-m", "mid-term fix")
    assert student_repo.write_student_repo(student, instructor)["changed"]


def test_nbgitpuller_drops_a_fix_next_to_the_learners_edit_and_keeps_a_fix_in_a_new_file(instructor, tmp_path):
    student = tmp_path / "student"
    student_repo.write_student_repo(student, instructor)
    learner = tmp_path / "home" / "course"
    pull(student.as_uri(), learner)                                # the first click: a clone
    mine = learner / "notebooks" / "01_a.ipynb"
    learner_solves_and_runs(mine)

    def fix_in_place():                                            # a typo fixed in the exercise's def line
        path = instructor / "notebooks" / "01_a.ipynb"
        path.write_text(path.read_text(encoding="utf-8").replace("def my_f(x):", "def my_f(x, scale=2):"))
    publish(instructor, student, fix_in_place)
    pull(student.as_uri(), learner)                                # the next click: commit "WIP", merge -Xours
    text = mine.read_text(encoding="utf-8")
    assert "y = 2 * x" in text and "✓ my_f" in text                # the learner's work is kept ...
    assert "scale=2" not in text                                   # ... and the fix is silently dropped
    assert "scale=2" in (student / "notebooks" / "01_a.ipynb").read_text(encoding="utf-8")

    def fix_as_new_files():                                        # the safe way: files the learner never edits
        (instructor / "notebooks" / "01_a_errata.md").write_text("my_f takes a second argument, scale=2\n")
        (instructor / "pkg.py").write_text("ANSWER = 'fixed in the package'\n")
    publish(instructor, student, fix_as_new_files)
    pull(student.as_uri(), learner)
    assert (learner / "notebooks" / "01_a_errata.md").read_text().startswith("my_f takes a second")
    assert (learner / "pkg.py").read_text() == "ANSWER = 'fixed in the package'\n"
    assert "y = 2 * x" in mine.read_text(encoding="utf-8")
    assert "secret_line" not in git(learner, "log", "--all", "-p")
