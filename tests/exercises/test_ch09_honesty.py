"""Chapter 09's checks: the anchor against the package, and the consistency grade on a robot not fitted on."""

import numpy as np
import pytest

from ekfslam_edu.exercises import ExerciseFailed, ch09_honesty


def my_anchor(X):
    t = np.zeros_like(X)
    t[0], t[1] = -X[1], X[0]
    t[3::2], t[4::2] = -X[4::2], X[3::2]
    return t


def test_anchor_passes_a_correct_answer(capsys):
    assert ch09_honesty.check_anchor(my_anchor)
    assert capsys.readouterr().out.startswith("✓ anchor")


@pytest.mark.parametrize("wrong, says", [
    (lambda X: -my_anchor(X), "sign"),
    (lambda X: np.where(np.arange(X.size) == 2, 0.0, X), "not by α q"),
    (lambda X: my_anchor(X) + (np.arange(X.size) == 2), "θ entry is 0"),
])
def test_anchor_names_the_usual_mistakes(wrong, says):
    with pytest.raises(ExerciseFailed, match=says):
        ch09_honesty.check_anchor(wrong)


@pytest.mark.slow
def test_consistent_k_is_graded_by_consistency_on_robots_1_2_4_5_not_by_value(capsys):
    def secant(pose_nees_at, k0):
        ka, kb = k0, 2 * k0
        va, vb = pose_nees_at(ka), pose_nees_at(kb)
        for _ in range(3):
            s = (np.log(vb) - np.log(va)) / (np.log(kb) - np.log(ka))
            ka, va, kb = kb, vb, float(np.exp(np.log(kb) + (np.log(3.0) - np.log(vb)) / s))
            vb = pose_nees_at(kb)
        return kb
    assert ch09_honesty.check_consistent_k(secant)
    assert "graded on robots 1, 2, 4, 5" in capsys.readouterr().out
    with pytest.raises(ExerciseFailed, match="overconfident"):
        ch09_honesty.check_consistent_k(lambda f, k0: (f(k0), k0)[1])             # the residual fit: NEES too high
    with pytest.raises(ExerciseFailed, match="inflated"):
        ch09_honesty.check_consistent_k(lambda f, k0: (f(50 * k0), 50 * k0)[1])   # vague is not honest
    with pytest.raises(ExerciseFailed, match="never ran the filter with"):
        ch09_honesty.check_consistent_k(lambda f, k0: (f(k0), 2 * k0)[1])         # ran it, returned another k


def test_consistent_k_refuses_an_answer_that_never_runs_the_filter():
    # a blind answer (2 k0 lands in the bands today) fails before any grading, and says why
    with pytest.raises(ExerciseFailed, match="without ever calling pose_nees_at: it never ran the filter"):
        ch09_honesty.check_consistent_k(lambda pose_nees_at, k0: 2 * k0)
