"""Checks for notebook 09 (making EKF-SLAM honest).

Exercises:

- ``anchor(X) -> t``: the column ``t`` of ``T(X) = I + t e_θᵀ`` that turns the right-invariant error into
  the course's additive one (``J p`` at the position, 0 at θ, ``J m_i`` at every landmark), compared
  with :func:`ekfslam_edu.filter.linearisation.anchor`;
- ``honest_heading(nees_at, k0) -> k``: the heading noise ``k_θ`` [rad/√m] of ``run``'s ForwardHeading
  odometry model (``heading_per_m``; the two per-radian heading terms scale with it, the forward noise
  stays as shipped) for which the fitting robot's heading NEES mean is 1, found by calling ``nees_at(k)``,
  which runs the filter on robot 4 and returns its components ``{"heading", "position", "shape",
  "vacuous"}`` (:func:`ekfslam_edu.course.honesty.components_at`). A single wheel-slip ``k`` cannot be
  honest in every part (its inflation lands on the heading: the chapter's lesson); the heading noise of a
  model with the right structure can.

  What is held out, exactly: ``data/mrclam6/noise.json``'s structured models were fitted on **all five**
  robots pooled (the calibration and eq. 10 on robot 3); only ``k_θ`` is fitted here, on robot 4 alone.
  The graded robots (1, 2, 3, 5) are unseen by this fit, but their forward and per-radian terms were in
  the fit that made ``noise.json``: the grade holds out one parameter, not a model that never saw them.
  The grade, its bands and the measured numbers: :func:`check_honest_heading`.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.course import honesty
from ekfslam_edu.exercises import ExerciseFailed, call, compare, exercise, hint_ladder, passed
from ekfslam_edu.filter import linearisation


def anchor_case():
    rng = np.random.default_rng(909)
    return rng.uniform(-3, 3, 3 + 2 * 4)


@exercise("anchor")
def check_anchor(func) -> None:
    """Check ``func(X) -> t`` on a seeded state with four landmarks."""
    X = anchor_case()
    got = call(func, X.copy(), name="anchor")
    expected = linearisation.anchor(X)
    no_j = X.copy()
    no_j[2] = 0.0
    with_one = expected.copy()
    with_one[2] = 1.0
    compare(got, expected, "t", "X = [x, y, θ, 4 landmarks] (seeded)", hints=[
        (no_j, "a rotation moves q by α J q, not by α q: J p = (−p_y, p_x) is the derivative of R(α) p at α = 0"),
        (with_one, "t is T's heading column minus the identity's: its θ entry is 0, T adds e_θ already"),
        (-expected, "the sign: truth = exp(ξ) χ̂ rotates the estimate's points by +ξ_θ"),
    ])
    passed("anchor: T(X) = I + t e_θᵀ, t = [J p; 0; J m_1; …]")


#: the start handed to the learner's fit [rad/√m]: a value, not a hint (the check grades whatever comes back)
K0 = 0.01
MAX_CALLS = 8


@exercise("honest_heading")
def check_honest_heading(func) -> None:
    """Run ``func(nees_at, k0)`` on robot 4, then grade its heading noise by component on robots 1, 2, 3, 5.

    Graded **by component on the robots it was not fitted on** (:func:`ekfslam_edu.course.honesty.grade_heading`),
    with issue 24's targets where a fit meets them: median heading NEES in [0.5, 2], median position NEES
    in [1, 4], the map's shape NEES per dof at most 2 (median) and 4 (worst), and no robot with
    3σ_θ ≥ 180° on more than 1 % of its samples. The issue's per-robot heading band [0.25, 4] is *not*
    graded: no single k_θ meets it on these spans, because robot 3's heading NEES is about a fifteenth of
    robot 2's at every k_θ (over the first 200 s: 0.10 against 2.6 at the fitted k_θ); the check prints
    every robot's value instead. Measured on the first 200 s, odometry merged into 0.25 s steps: the
    secant fit from ``k0`` lands at k_θ ≈ 0.055 rad/√m and passes (median heading NEES 1.3, position 2.1,
    shape 0.66); half of it fails (median heading NEES 5.0) and twice it fails (0.36). No value is
    compared with a reference; an answer that never calls ``nees_at`` (a blind constant), returns a ``k``
    it never ran the filter with, or calls it more than 8 times fails first, with its own message.
    """
    calls = []
    components = honesty.nees_at(honesty.HEADING_FIT_ROBOT)

    def counted(k):
        try:
            k = float(np.asarray(k, dtype=float).reshape(()))
        except (TypeError, ValueError) as exc:
            raise ExerciseFailed(f"honest_heading called nees_at({k!r}): k must be one number") from exc
        if not (np.isfinite(k) and k > 0):
            raise ExerciseFailed(f"honest_heading called nees_at({k!r}): k must be a positive number")
        calls.append(k)
        if len(calls) > MAX_CALLS:
            raise ExerciseFailed(f"honest_heading called nees_at more than {MAX_CALLS} times: each call runs the "
                                 "filter, so find k in a few (a secant step in log k, log NEES converges in 2-3)")
        return components(k)

    got = call(func, counted, K0, name="honest_heading")
    try:
        k = float(np.asarray(got, dtype=float).reshape(()))
    except (TypeError, ValueError) as exc:
        raise ExerciseFailed(f"honest_heading must return one number (k_θ), got {type(got).__name__}") from exc
    if not (np.isfinite(k) and k > 0):
        raise ExerciseFailed(f"honest_heading returned k_θ = {k!r}: the heading noise must be a positive number")
    if not calls:
        raise ExerciseFailed(f"honest_heading returned k_θ = {k:.3g} without ever calling nees_at: it never ran "
                             "the filter, so its k_θ is a guess, not a fit — find the k_θ whose heading NEES you "
                             "measured at 1")
    if not any(abs(k - c) <= 1e-9 * max(abs(k), abs(c)) for c in calls):
        tried = ", ".join(f"{c:.3g}" for c in calls)
        raise ExerciseFailed(f"honest_heading returned k_θ = {k:.3g}, a value it never ran the filter with (it tried "
                             f"{tried}): return the k_θ whose NEES you measured, not one you did not check")
    g = honesty.grade_heading(k)
    robots = ", ".join(str(n) for n in g["robots"])
    each = ", ".join(f"{p['heading']:.2f}" for p in g["robots"].values())
    verdict = (f"k_θ = {k:.3f} rad/√m graded on robots {robots} (not fitted on): median heading NEES "
               f"{g['heading']:.2f} (band {honesty.HEADING_MEDIAN_BAND}; each robot {each}), median position "
               f"NEES {g['position']:.1f} (band {honesty.POSITION_MEDIAN_BAND}), shape NEES per dof median "
               f"{g['shape']:.1f}, worst {g['shape_worst']:.1f} (at most {honesty.SHAPE_MEDIAN_MAX:g} and "
               f"{honesty.SHAPE_WORST_MAX:g})")
    if g["verdict"] == "overconfident":
        raise ExerciseFailed(f"{verdict} — overconfident ({'; '.join(g['why'])}): k_θ too small")
    if g["verdict"] == "inflated":
        raise ExerciseFailed(f"{verdict} — inflated ({'; '.join(g['why'])}): k_θ too large — honest is not "
                             "the same as vague")
    passed(verdict)


HINTS = {
    "anchor": [
        "A rotation of the whole world by a small α about the origin moves every point q by α J q.",
        "The state's points are the robot position (rows 0, 1) and every landmark (rows 3, 4, 5, …).",
        "J q = (−q_y, q_x); the heading row (2) of t is 0.",
        "Stack the points as rows (N+1, 2), map each row to (−y, x), and put them back around a 0 at row 2.",
    ],
    "honest_heading": [
        "nees_at(k)['heading'] is the heading NEES on robot 4 with heading noise k_θ = k; it falls as k grows, "
        "and an honest heading has NEES 1.",
        "Start from two values, k0 and 2 k0; in log-log the heading NEES is nearly a straight line in k.",
        "One secant step in (log k, log NEES) towards log 1 = 0 lands close; take a second step from the newer pair.",
        "new log k = log k1 − log v1 · (log k1 − log k0) / (log v1 − log v0); return the last k you ran",
    ],
}
hint = hint_ladder(HINTS)
