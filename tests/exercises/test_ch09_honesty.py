"""Chapter 09's checks: the anchor against the package, and the heading noise graded by component on the robots
not fitted on."""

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


def secant(nees_at, k0):
    # a fit written from the hint ladder: secant steps in (log k, log heading NEES) towards NEES 1
    ka, kb = k0, 2 * k0
    va, vb = nees_at(ka)["heading"], nees_at(kb)["heading"]
    for _ in range(4):
        s = (np.log(vb) - np.log(va)) / (np.log(kb) - np.log(ka))
        ka, va, kb = kb, vb, float(np.exp(np.log(kb) - np.log(vb) / s))
        vb = nees_at(kb)["heading"]
        if abs(np.log(vb)) < 0.05:
            break
    return kb


def fitted_times(factor):
    # runs the real fit, then returns `factor` times its answer (after running the filter with it)
    def wrong(nees_at, k0):
        k = factor * secant(nees_at, k0)
        nees_at(k)
        return k
    return wrong


@pytest.mark.slow
def test_honest_heading_is_graded_by_component_on_robots_1_2_3_5_not_by_value(capsys):
    assert ch09_honesty.check_honest_heading(secant)
    out = capsys.readouterr().out
    assert "graded on robots 1, 2, 3, 5" in out and "median heading NEES" in out and "shape NEES" in out
    with pytest.raises(ExerciseFailed, match="overconfident .*median heading NEES .* > 2.*k_θ too small"):
        ch09_honesty.check_honest_heading(fitted_times(0.5))
    with pytest.raises(ExerciseFailed, match="inflated .*median heading NEES .* < 0.5.*k_θ too large"):
        ch09_honesty.check_honest_heading(fitted_times(2.0))
    with pytest.raises(ExerciseFailed, match="never ran the filter with"):
        ch09_honesty.check_honest_heading(lambda f, k0: (f(k0), 2 * k0)[1])         # ran it, returned another k


def test_the_fitting_robot_is_not_graded_and_the_bands_are_the_issues_where_met():
    from ekfslam_edu.course import honesty
    assert honesty.HEADING_FIT_ROBOT not in honesty.HEADING_GRADED
    assert set(honesty.HEADING_GRADED) | {honesty.HEADING_FIT_ROBOT} == {1, 2, 3, 4, 5}
    assert honesty.HEADING_MEDIAN_BAND == (0.5, 2.0) and honesty.POSITION_MEDIAN_BAND == (1.0, 4.0)
    assert (honesty.SHAPE_MEDIAN_MAX, honesty.SHAPE_WORST_MAX, honesty.VACUOUS_MAX) == (2.0, 4.0, 0.01)


@pytest.mark.parametrize("blind", [lambda nees_at, k0: 0.05, lambda nees_at, k0: 5 * k0])
def test_honest_heading_refuses_an_answer_that_never_runs_the_filter(blind):
    # a blind constant fails before any grading, and says why (0.05 rad/√m is near the shipped value)
    with pytest.raises(ExerciseFailed, match="without ever calling nees_at: it never ran the filter"):
        ch09_honesty.check_honest_heading(blind)


def test_honest_heading_limits_the_calls_and_refuses_bad_arguments(monkeypatch):
    from ekfslam_edu.course import honesty
    monkeypatch.setattr(honesty, "components_at", lambda n, c: {"heading": 1.0, "position": 2.0, "shape": 1.0,
                                                                 "vacuous": 0.0})
    def greedy(nees_at, k0):
        for i in range(20):
            nees_at(k0 * (1 + i))
        return k0
    with pytest.raises(ExerciseFailed, match="more than 8 times"):
        ch09_honesty.check_honest_heading(greedy)
    with pytest.raises(ExerciseFailed, match="must be a positive number"):
        ch09_honesty.check_honest_heading(lambda nees_at, k0: nees_at(-k0))
    with pytest.raises(ExerciseFailed, match="must return one number"):
        ch09_honesty.check_honest_heading(lambda nees_at, k0: (nees_at(k0), [k0, k0])[1])


def test_merged_stream_keeps_every_measurement_time_and_the_wheel_travel():
    from ekfslam_edu.course import honesty
    rb = honesty.robot(honesty.HEADING_FIT_ROBOT)
    a = rb.span[0]
    st = rb.events(a, a + 30.0)
    m = honesty.merged_stream(st, 0.25)
    assert m.n_steps < st.n_steps / 3
    np.testing.assert_array_equal(m.t[m.obs_step], st.t[st.obs_step])
    assert np.isclose(m.ds_l.sum(), st.ds_l.sum()) and np.isclose(m.ds_r.sum(), st.ds_r.sum())
    assert np.all(np.diff(m.t) <= 0.25 + np.diff(st.t).max())
    with pytest.raises(ValueError, match="max_dt"):
        honesty.merged_stream(st, 0.0)
