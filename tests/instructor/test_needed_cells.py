"""The static analysis that picks the cells an exercise needs (``instructor/needed_cells.py``): what it may
skip, and every way a skipped cell could still matter, which must keep it."""

from __future__ import annotations

import pytest

from ekfslam_edu.instructor.explain_cells import main
from ekfslam_edu.instructor.needed_cells import needed

pytest.importorskip("IPython")

IMPORTS = "%matplotlib inline\nimport numpy as np\nimport matplotlib.pyplot as plt\nfrom ekfslam_edu.exercises import ch04_update"
EXERCISE = "def my_x(a):\n    return np.asarray(a) * 2\n\nch04_update.check_observe(my_x)"


def kept(*cells, names=("my_x",)):
    return needed(list(cells), len(cells) - 1, list(names))


def test_plots_and_studies_that_bind_nothing_needed_are_skipped():
    plot = "fig, ax = plt.subplots()\nax.plot(np.arange(3))\nstudy = [np.sqrt(k) for k in range(9)]"
    assert kept(IMPORTS, plot, "print(study[-1])", EXERCISE) == [0, 3]


def test_a_function_s_own_locals_are_not_module_names():
    assert kept(IMPORTS, "d = np.ones(3)\nax = plt.gca()", "def my_x(d):\n    ax = d * 2\n    return ax") == [2]


def test_names_read_are_needed_transitively():
    cells = [IMPORTS, "a = 2", "b = a + 1", "unused = b * 7", "def my_x(v):\n    return np.float64(v) * b"]
    assert kept(*cells) == [0, 1, 2, 4]


def test_a_function_reads_its_globals_when_called_even_ones_bound_after_it():
    cells = [IMPORTS, "def helper(v):\n    return v * SCALE", "SCALE = 3.0", "def my_x(v):\n    return np.float64(helper(v))"]
    assert kept(*cells) == [0, 1, 2, 3]


def test_the_graded_names_are_needed_even_when_their_cell_does_not_read_them():
    cells = [IMPORTS, "def my_y(v):\n    return 1", "def my_x(v):\n    return np.float64(v)"]
    assert needed(cells, 2, ["my_x", "my_y"]) == [0, 1, 2]


@pytest.mark.parametrize("change", [
    'params["k"] = 2.0', "params.update(k=2.0)", "fill(params)", "params |= {'k': 2.0}", "del params['k']",
    "for _ in params:\n    pass", "alias = params\nalias['k'] = 3.0", "touch_it()",
])
def test_a_cell_that_may_change_a_needed_object_is_kept(change):
    cells = [IMPORTS, "params = {'k': 1.0}\ndef fill(p):\n    p['k'] = 0.5\ndef touch_it():\n    params['k'] = 9",
             change, "def my_x(v):\n    return np.float64(v) * params['k']"]
    assert kept(*cells) == [0, 1, 2, 3]


def test_an_alias_made_earlier_still_sees_a_later_change():
    cells = [IMPORTS, "state = {'k': [1]}", "ks = state['k']", "state['k'].append(2)", "def my_x(v):\n    return np.asarray(ks)"]
    assert kept(*cells) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("cell", [
    "from math import *", "exec('z = 1')", "globals()['z'] = 1", "def g():\n    global z\n    z = 1\ng()",
    "!echo hi > out.txt", "%time z = 1", "np.save('z.npy', np.ones(2))", "open('z.txt', 'w').write('1')",
    "np.random.seed(0)", "import os\nos.chdir('..')", "def broken(:\n    pass", "plt.savefig('f.png')",
])
def test_cells_whose_effect_cannot_be_read_off_their_names_are_kept(cell):
    assert 1 in kept(IMPORTS, cell, "x = 1", EXERCISE)


@pytest.mark.parametrize("cell", ["exec('z = 1')", "globals()['z'] = 1", "%time z = 1"])
def test_a_kept_cell_that_reads_the_whole_namespace_keeps_every_cell_before_it(cell):
    assert kept(IMPORTS, "fig = plt.figure()", cell, EXERCISE) == [0, 1, 2, 3]


def test_an_exercise_cell_that_reads_the_whole_namespace_runs_every_cell():
    assert kept(IMPORTS, "fig = plt.figure()", "def my_x(v):\n    return globals()") == [0, 1, 2]


def test_a_cell_that_never_ends_but_binds_what_is_needed_is_kept():
    assert kept(IMPORTS + "\nwhile True:\n    pass", "fig = plt.figure()", EXERCISE) == [0, 2]


def test_reading_a_file_is_not_a_side_effect_but_writing_one_is():
    assert kept(IMPORTS, "text = open('a.txt').read()", EXERCISE) == [0, 2]
    assert kept(IMPORTS, "f = open('a.txt', 'a')", EXERCISE) == [0, 1, 2]


def test_the_command_lists_each_cell_run_or_skipped(tmp_path, capsys):
    import json
    cells = [{"cell_type": "code", "source": s, "metadata": {}, "outputs": [], "execution_count": None}
             for s in (IMPORTS, "fig = plt.figure()", EXERCISE)]
    nb = tmp_path / "n.ipynb"
    nb.write_text(json.dumps({"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": cells}))
    assert main([str(nb), "my_x"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[1] for line in out] == ["run", "skip", "run"]
    assert main([str(nb), "my_nothing"]) == 1
    assert main([str(tmp_path / "missing.ipynb"), "my_x"]) == 2
