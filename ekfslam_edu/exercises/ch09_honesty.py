"""Checks for notebook 09 (making EKF-SLAM honest).

Exercises:

- ``anchor(X) -> t``: the column ``t`` of ``T(X) = I + t e_θᵀ`` that turns the right-invariant error into
  the course's additive one (``J p`` at the position, 0 at θ, ``J m_i`` at every landmark), compared
  with :func:`ekfslam_edu.filter.linearisation.anchor`;
- ``consistent_k(pose_nees_at, k0) -> k``: the odometry noise ``k`` for which the fitting robot's pose
  NEES mean is 3, found by calling ``pose_nees_at(k)`` (robot 3). It is graded by **consistency on the
  robots it was not fitted on** (1, 2, 4, 5; :func:`ekfslam_edu.course.honesty.grade`): the median pose
  NEES mean in [1.5, 10], the median landmark NEES mean in [0.7, 6], and at least half the true landmarks
  inside their 3σ ellipses on every robot (issue 18's targets). No value is compared with a reference; an
  answer that never calls ``pose_nees_at``, or returns a ``k`` it never ran the filter with, fails first.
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


@exercise("consistent_k")
def check_consistent_k(func) -> None:
    """Run ``func(pose_nees_at, k0)`` on robot 3, then grade its ``k`` by consistency on robot 1."""
    calls = []
    nees = honesty.pose_nees_at(honesty.FIT_ROBOT)

    def counted(k):
        k = float(k)
        if not (np.isfinite(k) and k > 0):
            raise ExerciseFailed(f"consistent_k called pose_nees_at({k!r}): k must be a positive number")
        calls.append(k)
        return nees(k)

    k0 = honesty.residual()["k"]
    got = call(func, counted, k0, name="consistent_k")
    try:
        k = float(np.asarray(got, dtype=float).reshape(()))
    except (TypeError, ValueError) as exc:
        raise ExerciseFailed(f"consistent_k must return one number (k), got {type(got).__name__}") from exc
    if not (np.isfinite(k) and k > 0):
        raise ExerciseFailed(f"consistent_k returned k = {k!r}: the odometry noise must be a positive number")
    if not calls:
        raise ExerciseFailed(f"consistent_k returned k = {k:.3g} without ever calling pose_nees_at: it never ran "
                             "the filter, so its k is a guess, not a fit — find the k whose NEES you measured at 3")
    if not any(abs(k - c) <= 1e-9 * max(abs(k), abs(c)) for c in calls):
        tried = ", ".join(f"{c:.3g}" for c in calls)
        raise ExerciseFailed(f"consistent_k returned k = {k:.3g}, a value it never ran the filter with (it tried "
                             f"{tried}): return the k whose NEES you measured, not one you did not check")
    if len(calls) > 8:
        raise ExerciseFailed(f"consistent_k ran the filter {len(calls)} times: each run costs seconds, "
                             "find k in at most 8 (a secant step in log k converges in 2-3)")
    g = honesty.grade(k)
    robots = ", ".join(str(n) for n in g["robots"])
    verdict = (f"k = {k:.2f} graded on robots {robots} (not fitted on): median pose NEES {g['pose_nees']:.1f} "
               f"(band {honesty.POSE_NEES_BAND}), median landmark NEES {g['landmark_nees']:.1f} (band "
               f"{honesty.LANDMARK_NEES_BAND}), at least {100 * g['min_coverage']:.0f}% of the landmarks inside 3σ "
               f"on every robot (at least {100 * honesty.MIN_COVERAGE:.0f}%)")
    if g["verdict"] == "overconfident":
        raise ExerciseFailed(f"{verdict} — overconfident: k too small")
    if g["verdict"] == "inflated":
        raise ExerciseFailed(f"{verdict} — inflated: k too large — honest is not the same as vague")
    passed(verdict)


HINTS = {
    "anchor": [
        "A rotation of the whole world by a small α about the origin moves every point q by α J q.",
        "The state's points are the robot position (rows 0, 1) and every landmark (rows 3, 4, 5, …).",
        "J q = (−q_y, q_x); the heading row (2) of t is 0.",
        "Stack the points as rows (N+1, 2), map each row to (−y, x), and put them back around a 0 at row 2.",
    ],
    "consistent_k": [
        "pose_nees_at(k) runs the invariant filter on robot 3 with odometry noise k; it falls as k grows.",
        "Start from two values, k0 and 2 k0; in log-log the NEES is nearly a straight line in k.",
        "One secant step in (log k, log NEES) towards log 3 lands close; take a second step from the newer pair.",
        "new log k = log k1 + (log 3 − log v1) · (log k1 − log k0) / (log v1 − log v0)",
    ],
}
hint = hint_ladder(HINTS)
