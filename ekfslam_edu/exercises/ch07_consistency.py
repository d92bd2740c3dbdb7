"""Checks for notebook 07 (evaluation and consistency).

Exercises:

- ``pose_nees(estimate, truth, cov) -> float``: the NEES ``eᵀ Σ⁻¹ e`` of one pose estimate with the
  heading error wrapped, compared with :func:`ekfslam_edu.evaluation.metrics.nees` of
  :func:`ekfslam_edu.evaluation.metrics.pose_error`;
- ``chi2_bounds(dof, runs, confidence) -> (lower, upper)``: the two-sided band for the average of
  ``runs`` χ²(``dof``) values, compared with :func:`ekfslam_edu.evaluation.metrics.chi2_bounds`. The learner may
  use :func:`ekfslam_edu.evaluation.metrics.chi2_ppf` for the quantiles.

Each check tries to recognise the usual mistakes and says which one it sees.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.evaluation import metrics
from ekfslam_edu.exercises import call, exercise, ExerciseFailed, expect_close, hint_ladder, passed, print_mistakes


def _as_float(value, what: str, inputs: str) -> float:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ExerciseFailed(f"{what} for {inputs}: could not read your result as a number ({exc})") from exc
    if arr.size != 1:
        raise ExerciseFailed(f"{what} for {inputs}: expected one number, got shape {arr.shape}")
    out = float(arr.reshape(()))
    if not np.isfinite(out):
        raise ExerciseFailed(f"{what} for {inputs}: got {out}")
    return out


def _random_cov(rng, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    scales = np.array([0.1, 0.1, 0.05][:n]) if n == 3 else np.full(n, 0.1)
    C = A @ A.T / n + 0.2 * np.eye(n)
    return C * np.outer(scales, scales)


def nees_cases():
    """Seeded ``(estimate, truth, cov)`` cases; two have headings on either side of ±π."""
    rng = np.random.default_rng(707)
    cases = []
    for _ in range(4):
        cov = _random_cov(rng, 3)
        truth = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-3, 3)])
        est = truth + np.linalg.cholesky(cov) @ rng.normal(size=3)
        cases.append((est, truth, cov))
    cov = _random_cov(rng, 3)
    cases.append((np.array([1.0, 2.0, np.pi - 0.02]), np.array([1.05, 1.97, -np.pi + 0.03]), cov))
    cases.append((np.array([0.0, 0.0, -np.pi + 0.01]), np.array([-0.02, 0.04, np.pi - 0.04]), cov))
    return cases


@exercise("pose_nees")
def check_pose_nees(func) -> None:
    """Check ``func(estimate, truth, cov) -> float`` against ``metrics.nees(metrics.pose_error(...), cov)``."""
    cases = nees_cases()
    for est, truth, cov in cases:
        inputs = (f"estimate={np.round(est, 3).tolist()}, truth={np.round(truth, 3).tolist()}")
        got = _as_float(call(func, est.copy(), truth.copy(), cov.copy(), name="pose_nees"), "NEES", inputs)
        e = metrics.pose_error(est, truth)
        expected = metrics.nees(e, cov)
        if np.isclose(got, expected, rtol=1e-7, atol=1e-9):
            continue
        raw = est - truth
        modded = raw.copy()
        modded[2] = np.mod(modded[2], 2 * np.pi)
        hints = [
            (float(raw @ np.linalg.solve(cov, raw)),
             "the heading difference is not wrapped: θ̂ − θ must lie in (−π, π] (use wrap_angle)"),
            (float(modded @ np.linalg.solve(cov, modded)),
             "np.mod(e, 2π) maps the heading error into [0, 2π): a small negative error becomes almost 2π; wrap it "
             "to (−π, π] instead (wrap_angle)"),
            (float(e @ cov @ e), "you multiplied by Σ instead of Σ⁻¹ (solve Σ w = e, then eᵀw)"),
            (float(e @ e), "the covariance is missing: NEES is eᵀ Σ⁻¹ e, not eᵀ e"),
            (float(np.sqrt(e @ np.linalg.solve(cov, e))), "that is the Mahalanobis distance; NEES is its square"),
            (float(e @ np.linalg.solve(cov, e)) / 3.0, "do not divide by the dimension: the NEES has mean 3 for a pose"),
            (float(np.sum(e ** 2 / np.diag(cov))), "only the diagonal of Σ was used: the correlations matter"),
        ]
        for value, hint in hints:
            if np.isclose(got, value, rtol=1e-7, atol=1e-9):
                raise ExerciseFailed(f"NEES for {inputs}: yours {got:.6g}, expected {expected:.6g} — {hint}")
        expect_close(got, expected, "NEES eᵀ Σ⁻¹ e", inputs=inputs)
    passed(f"pose_nees matches metrics.nees on {len(cases)} seeded cases (two across ±π)")


def bounds_cases():
    return [(3, 1, 0.95), (3, 50, 0.95), (2, 1, 0.95), (2, 250, 0.95), (1, 10, 0.99), (3, 20, 0.9)]


@exercise("chi2_bounds")
def check_chi2_bounds(func) -> None:
    """Check ``func(dof, runs, confidence) -> (lower, upper)`` against :func:`metrics.chi2_bounds`."""
    cases = bounds_cases()
    for dof, runs, conf in cases:
        inputs = f"dof={dof}, runs={runs}, confidence={conf}"
        got = call(func, dof, runs, conf, name="chi2_bounds")
        try:
            got = np.asarray(got, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ExerciseFailed(f"bounds for {inputs}: could not read your result as two numbers ({exc})") from exc
        if got.size != 2:
            raise ExerciseFailed(f"bounds for {inputs}: return (lower, upper), got {got.size} numbers")
        expected = np.array(metrics.chi2_bounds(dof, runs, conf))
        if np.allclose(got, expected, rtol=1e-6, atol=1e-9):
            continue
        tail = 0.5 * (1.0 - conf)
        hints = [
            (np.array([metrics.chi2_ppf(tail, dof), metrics.chi2_ppf(1 - tail, dof)]) / runs,
             "the quantiles need runs·dof degrees of freedom: the sum of runs χ²(dof) values is χ²(runs·dof)"),
            (np.array([metrics.chi2_ppf(tail, dof * runs), metrics.chi2_ppf(1 - tail, dof * runs)]),
             "divide by runs: these bound the *sum* of the runs' values, not their average"),
            (np.array([metrics.chi2_ppf(tail, dof), metrics.chi2_ppf(1 - tail, dof)]),
             "these are the bounds of a single value; the average of runs values is much tighter"),
            (np.array([metrics.chi2_ppf(1 - conf, dof * runs), metrics.chi2_ppf(conf, dof * runs)]) / runs,
             "two-sided: put (1 − confidence)/2 in each tail, not 1 − confidence"),
            (expected[::-1], "return (lower, upper), in that order"),
        ]
        for value, hint in hints:
            if np.allclose(got, value, rtol=1e-6, atol=1e-9):
                raise ExerciseFailed(f"bounds for {inputs}: yours {np.round(got, 4).tolist()}, expected "
                                     f"{np.round(expected, 4).tolist()} — {hint}")
        expect_close(got, expected, "(lower, upper)", inputs=inputs, rtol=1e-6)
    passed(f"chi2_bounds matches metrics.chi2_bounds on {len(cases)} cases")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "pose_nees": [
        "The NEES is eᵀ Σ⁻¹ e with e = estimate − truth.",
        "Wrap the heading error to (−π, π] (wrap_angle): headings π − 0.01 and −π + 0.01 are 0.02 "
         "apart.",
        "Do not form Σ⁻¹: solve the linear system Σ w = e (np.linalg.solve) and use w in the quadratic "
         "form.",
        "Try it by hand before the check: estimate = truth must give 0, and a heading error of 0.02 across "
         "±π must give a small number, not one of order (2π)²/σ².",
    ],
    "chi2_bounds": [
        "The average of `runs` independent χ²(dof) values is a χ²(runs·dof) variable divided by runs.",
        "Two-sided at confidence c: put (1 − c)/2 in each tail.",
        "metrics.chi2_ppf(p, df) gives the χ² quantiles; the degrees of freedom are those of the sum, not "
         "of one run.",
        "Sanity check: with runs = 1, dof = 3, c = 0.95 the band is χ²(3)'s central 95 %, about 0.22 to "
         "9.35; with more runs it narrows around dof.",
    ],
}
hint = hint_ladder(HINTS)


def _nees_without_wrap(estimate, truth, cov):
    """The package's NEES of the raw difference ``estimate − truth``: its heading not wrapped."""
    return metrics.nees(np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float), cov)


def _bounds_of_one_value(dof, runs, confidence=0.95):
    tail = 0.5 * (1.0 - confidence)
    return metrics.chi2_ppf(tail, dof) / runs, metrics.chi2_ppf(1.0 - tail, dof) / runs


MISTAKES = {"the heading difference not wrapped": (check_pose_nees, _nees_without_wrap),
            "the band of a single value, divided by runs": (check_chi2_bounds, _bounds_of_one_value)}


def show_mistakes(*names: str) -> None:
    """Print what the checks say about the usual slips (``names``: keys of :data:`MISTAKES`, default all)."""
    print_mistakes(MISTAKES, names)
