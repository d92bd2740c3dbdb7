"""Chapter 10's check (the odometry factor): it accepts a right answer and names each usual mistake."""

import math

import numpy as np
import pytest

from ekfslam_edu.exercises import ExerciseFailed
from ekfslam_edu.exercises import ch10_smoothing as ch


def learners_answer(xi, xj, rel):
    """A right answer written as a learner would, not the package's function."""
    c, s = math.cos(xi[2]), math.sin(xi[2])
    dx, dy = c * rel[0] - s * rel[1], s * rel[0] + c * rel[1]
    e = np.array([xj[0] - xi[0] - dx, xj[1] - xi[1] - dy, xj[2] - xi[2] - rel[2]])
    e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
    G = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    return e, -G, np.identity(3)


def test_a_right_answer_passes(capsys):
    assert ch.check_odometry_factor(learners_answer)
    assert "odometry_factor: e, H_i = −G" in capsys.readouterr().out


@pytest.mark.parametrize("name", sorted(ch.MISTAKES))
def test_each_usual_mistake_is_named(name):
    with pytest.raises(ExerciseFailed) as exc:
        ch.check_odometry_factor(ch.MISTAKES[name])
    words = {"H_i transposed": "transposed", "H_i = +G (the sign of the error forgotten)": "wrong sign",
             "a heading error that is not wrapped": "wrap"}[name]
    assert words in str(exc.value), str(exc.value)


def unrotated(xi, xj, rel):
    e, H_i, H_j = learners_answer(xi, xj, rel)
    e = xj - xi - rel
    e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
    return e, H_i, H_j


def consistent_but_wrong_jacobian(xi, xj, rel):
    e, H_i, H_j = learners_answer(xi, xj, rel)
    H_i = H_i.copy()
    H_i[0, 2] *= 0.5
    return e, H_i, H_j


@pytest.mark.parametrize("func, words", [(unrotated, "rotate its (x, y) by θ_i"),
                                         (consistent_but_wrong_jacobian, "H_i")])
def test_other_slips_are_named(func, words):
    with pytest.raises(ExerciseFailed) as exc:
        ch.check_odometry_factor(func)
    assert words in str(exc.value), str(exc.value)


def test_a_stub_is_not_solved_yet(capsys):
    def stub(xi, xj, rel):
        raise NotImplementedError
    assert not ch.check_odometry_factor(stub)
    assert "not solved yet" in capsys.readouterr().out


def test_the_packages_own_answer_is_refused():
    with pytest.raises(ExerciseFailed, match="package's own answer"):
        ch.check_odometry_factor(ch.odometry_error)
