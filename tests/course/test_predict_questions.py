"""Issue 26: every chapter of the series asks at least two "predict before you run" questions.

A question is a markdown cell that opens with ``**Predict before you run.**``, asks something (a ``?`` before
the answer) and hides its answer in one ``<details><summary>…</summary>…</details>`` block. It stands before
the code cell whose output answers it: a code cell follows it before the next question. The student edition
keeps every question with its answer (they are not exercise solutions).
"""

import re

import pytest

from ekfslam_edu.instructor.student_edition import NOTEBOOKS, read_notebook, student_notebook

OPENING = "**Predict before you run.**"
DETAILS = re.compile(r"<details><summary>(?P<summary>[^<]+)</summary>(?P<answer>.*?)</details>", re.S)
SERIES = [f"{n:02d}" for n in range(15)]                 # chapters 00-14


def _source(cell) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else str(src)


def questions(nb: dict) -> list[int]:
    """Indices of the question cells of notebook ``nb``; raises ``AssertionError`` naming a malformed one."""
    cells, found = nb["cells"], []
    for i, cell in enumerate(cells):
        text = _source(cell)
        if cell.get("cell_type") != "markdown" or not text.startswith(OPENING):
            continue
        blocks = list(DETAILS.finditer(text))
        assert len(blocks) == 1, f"cell {i}: a question needs exactly one <details><summary>…</summary>…</details>"
        asked = text[len(OPENING):blocks[0].start()]
        assert "?" in asked, f"cell {i}: the question asks nothing (no '?' before its answer)"
        assert blocks[0]["summary"].strip() and len(blocks[0]["answer"].split()) >= 15, \
            f"cell {i}: the answer is missing or a bare verdict (explain the reason)"
        following = next((j for j in range(i + 1, len(cells)) if cells[j].get("cell_type") == "code"), None)
        assert following is not None, f"cell {i}: no code cell after the question to answer it"
        between = [j for j in range(i + 1, following) if _source(cells[j]).startswith(OPENING)]
        assert not between, f"cell {i}: the next question (cell {between[0]}) comes before any code cell"
        found.append(i)
    return found


def series():
    paths = {p.name[:2]: p for p in NOTEBOOKS.glob("[0-9][0-9]_*.ipynb")}
    assert sorted(paths) == SERIES, f"the series should be chapters 00-14, found {sorted(paths)}"
    return [paths[n] for n in SERIES]


@pytest.mark.parametrize("path", series(), ids=lambda p: p.stem)
def test_every_chapter_asks_two_questions_before_the_cells_that_answer_them(path):
    nb = read_notebook(path)
    found = questions(nb)
    assert len(found) >= 2, f"{path.name}: {len(found)} 'predict before you run' question(s), at least 2 wanted"
    student, _ = student_notebook(nb, path.name)
    kept = {_source(c) for c in student["cells"]}
    lost = [i for i in found if _source(nb["cells"][i]) not in kept]
    assert not lost, f"{path.name}: the student edition drops the question(s) in cell(s) {lost}"
    assert len(questions(student)) == len(found)


def _nb(*cells):
    return {"nbformat": 4, "nbformat_minor": 5, "metadata": {},
            "cells": [{"cell_type": kind, "source": text, "metadata": {}} for kind, text in cells]}


GOOD = (f"{OPENING} Will it grow?\n\n<details><summary>Answer</summary>\n\nIt grows, because each step adds "
        "its own variance and nothing takes any of it away again before the end.\n\n</details>")


@pytest.mark.parametrize("cells, fragment", [
    ((("markdown", GOOD),), "no code cell after the question"),
    ((("markdown", GOOD), ("markdown", GOOD), ("code", "x = 1")), "the next question (cell 1) comes before"),
    ((("markdown", GOOD.replace("<details>", "<detail>")), ("code", "x = 1")), "exactly one <details>"),
    ((("markdown", GOOD.replace("Will it grow?", "It grows.")), ("code", "x = 1")), "asks nothing"),
    ((("markdown", f"{OPENING} Will it grow?\n<details><summary>Answer</summary>Yes.</details>"), ("code", "x")),
     "a bare verdict"),
])
def test_a_malformed_or_misplaced_question_is_named(cells, fragment):
    with pytest.raises(AssertionError, match=re.escape(fragment)):
        questions(_nb(*cells))


def test_a_well_formed_question_before_its_code_cell_counts():
    assert questions(_nb(("code", "a = 1"), ("markdown", GOOD), ("markdown", "Some prose."), ("code", "a"))) == [1]
