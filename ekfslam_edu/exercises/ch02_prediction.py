"""Checks for notebook 02 (prediction in the augmented state, eq. 5-8).

The learner writes the *block* prediction of the covariance,
``predict_covariance(cov, G_xi, G_u, sigma_u) -> new_cov``, touching only the robot block and the
robot-map cross-covariance. :func:`check_predict_covariance` compares it with the literal full-matrix
form ``G_t Σ G_tᵀ + F_xᵀ R F_x`` of :mod:`ekfslam_edu.filter.textbook` on seeded states.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu.models import motion
from ekfslam_edu.filter import textbook
from ekfslam_edu.exercises import call, compare, exercise, ExerciseFailed, hint_ladder, passed, print_mistakes


def random_state_cov(n_landmarks: int, rng) -> np.ndarray:
    """A seeded, well-conditioned, fully correlated SPD covariance of size ``3 + 2 n_landmarks``."""
    n = 3 + 2 * n_landmarks
    A = rng.normal(size=(n, n)) * 0.1
    return A @ A.T + 0.01 * np.eye(n)


def full_matrix_prediction(cov, G_xi, G_u, sigma_u) -> np.ndarray:
    """eq. 6-8 literally: ``G_t = I + F_xᵀ (G_ξ − I) F_x`` (eq. 7), ``Σ' = G_t Σ G_tᵀ + F_xᵀ (G_u′ Σ_u G_u′ᵀ) F_x`` (eq. 6, 8)."""
    n = cov.shape[0]
    F_x = textbook.projection_F_x(n)
    G_t = np.eye(n) + F_x.T @ (G_xi - np.eye(3)) @ F_x
    return G_t @ cov @ G_t.T + F_x.T @ (G_u @ sigma_u @ G_u.T) @ F_x


def prediction_cases():
    rng = np.random.default_rng(202)
    cases = []
    for n_landmarks, (ds_l, ds_r) in zip((0, 1, 3, 6), ((0.1, 0.12), (0.05, -0.02), (0.2, 0.18), (0.0, 0.07)), strict=True):
        cov = random_state_cov(n_landmarks, rng)
        pose = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)])
        _, G_xi, G_u = motion.odometry_step(pose, ds_l, ds_r, 0.3)
        sigma_u = motion.control_covariance(ds_l, ds_r, 0.1)
        cases.append((cov, G_xi, G_u, sigma_u))
    return cases


@exercise("predict_covariance")
def check_predict_covariance(func) -> None:
    """Check ``func(cov, G_xi, G_u_prime, sigma_u) -> new_cov`` (``G_u_prime`` the 3×2 ``G_u′``) against eq. 6."""
    cases = prediction_cases()
    for cov, G_xi, G_u, sigma_u in cases:
        n = cov.shape[0]
        inputs = f"a {n}×{n} state covariance ({(n - 3) // 2} landmark{'' if n == 5 else 's'})"
        original = cov.copy()
        got = call(func, cov.copy(), G_xi.copy(), G_u.copy(), sigma_u.copy(), name="predict_covariance")
        if got is None:
            raise ExerciseFailed("predict_covariance returned None: return the new covariance matrix")
        expected = full_matrix_prediction(original, G_xi, G_u, sigma_u)
        R = G_u @ sigma_u @ G_u.T
        robot_only = original.copy()
        robot_only[:3, :3] = expected[:3, :3]
        one_sided = robot_only.copy()
        one_sided[:3, 3:] = expected[:3, 3:]
        wrong_cross = expected.copy()
        wrong_cross[:3, 3:] = G_xi.T @ original[:3, 3:]
        wrong_cross[3:, :3] = wrong_cross[:3, 3:].T
        no_noise = expected.copy()
        no_noise[:3, :3] -= R
        transposed_robot = expected.copy()           # the robot block as G_ξᵀ Σ_ξξ G_ξ
        transposed_robot[:3, :3] = G_xi.T @ original[:3, :3] @ G_xi + R
        transposed_both = wrong_cross.copy()
        transposed_both[:3, :3] = transposed_robot[:3, :3]
        hints = [
            (robot_only, "only the robot block changed — the robot–map cross-covariance Σ_ξm must become "
                         "G_ξ Σ_ξm (and Σ_mξ its transpose)"),
            (one_sided, "Σ_ξm was updated but Σ_mξ was not: the result is not symmetric; set Σ_mξ = Σ_ξmᵀ"),
            (wrong_cross, "the cross-covariance used G_ξᵀ; it is G_ξ Σ_ξm (rows of G_ξ act on the robot rows)"),
            (no_noise, "the motion noise is missing: add G_u′ Σ_u G_u′ᵀ to the robot block (eq. 6)"),
            (transposed_robot, "the robot block used G_ξᵀ Σ_ξξ G_ξ; it is G_ξ Σ_ξξ G_ξᵀ + G_u′ Σ_u G_u′ᵀ — "
                               "G_ξ on the left, its transpose on the right"),
            (transposed_both, "G_ξ is transposed everywhere: the robot block is G_ξ Σ_ξξ G_ξᵀ (+ noise) and the "
                              "cross-covariance G_ξ Σ_ξm"),
        ]
        if n > 3 and np.shape(got) == (3, 3):
            raise ExerciseFailed(f"predict_covariance for {inputs}: you returned only the 3×3 robot block; "
                                 f"return the whole {n}×{n} state covariance")
        compare(got, expected, "the predicted covariance (eq. 6)", inputs, hints, atol=1e-12)
    _refuse_full_matrix_form(func, cases[-1])
    passed(f"predict_covariance equals the full-matrix G_t Σ G_tᵀ + F_xᵀ R F_x on {len(cases)} seeded states "
           f"(up to {max(c[0].shape[0] for c in cases)}×{max(c[0].shape[0] for c in cases)})")


def _refuse_full_matrix_form(func, case) -> None:
    """The exercise asks for the block form: refuse the literal ``G_t Σ G_tᵀ`` that multiplies all of Σ.

    The probe puts NaN into the map block Σ_mm, which the block form copies but never multiplies: the robot
    block and Σ_ξm stay finite. Every full n×n product (``G_t @ cov @ G_t.T``, einsum, F_xᵀ … F_x) spreads the
    NaN into them, since 0 · NaN is NaN.
    """
    cov, G_xi, G_u, sigma_u = (a.copy() for a in case)
    cov[3:, 3:] = np.nan
    got = call(func, cov, G_xi, G_u, sigma_u, name="predict_covariance")
    got = np.asarray(got, dtype=float)
    if got.shape == cov.shape and not np.all(np.isfinite(got[:3, :])):
        n = cov.shape[0]
        raise ExerciseFailed(f"predict_covariance multiplies the whole {n}×{n} covariance (the literal G_t Σ G_tᵀ, "
                             "the form this exercise replaces): given a Σ whose map block Σ_mm holds NaN — a block "
                             "the prediction copies but never needs — your robot rows came out NaN. Compute only "
                             "the blocks that change, from Σ_ξξ and Σ_ξm")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "predict_covariance": [
        "The landmarks do not move: only the robot's three rows and columns of Σ change, Σ_mm stays as it "
         "is.",
        "Write G_t (eq. 7) in blocks: [[G_ξ, 0], [0, I]]. Multiply G_t Σ G_tᵀ out block by block, with Σ = "
         "[[Σ_ξξ, Σ_ξm], [Σ_mξ, Σ_mm]].",
        "The robot block is eq. 6 restricted to the robot: G_ξ acting on Σ_ξξ from both sides, plus the "
         "motion noise mapped by the 3×2 G_u′ you are given (not eq. 8's n×2 G_u).",
        "The cross-covariance Σ_ξm (rows :3, columns 3:) gets G_ξ on one side only — which side does the "
         "block product give? Its mirror [3:, :3] must stay its transpose, and [3:, 3:] is never touched.",
    ],
}
hint = hint_ladder(HINTS)


def _robot_block_only(cov, G_xi, G_u_prime, sigma_u):
    out = full_matrix_prediction(cov, G_xi, G_u_prime, sigma_u)
    out[:3, 3:], out[3:, :3] = cov[:3, 3:], cov[3:, :3]       # the cross-covariance left as it was
    return out


def _one_side_only(cov, G_xi, G_u_prime, sigma_u):
    out = full_matrix_prediction(cov, G_xi, G_u_prime, sigma_u)
    out[3:, :3] = cov[3:, :3]                                  # Σ_ξm updated, Σ_mξ not
    return out


def _transposed_robot_block(cov, G_xi, G_u_prime, sigma_u):
    out = full_matrix_prediction(cov, G_xi, G_u_prime, sigma_u)
    out[:3, :3] = G_xi.T @ cov[:3, :3] @ G_xi + G_u_prime @ sigma_u @ G_u_prime.T
    return out


MISTAKES = {"the cross-covariance forgotten": _robot_block_only,
            "the cross-covariance updated on one side only": _one_side_only,
            "G_ξᵀ Σ_ξξ G_ξ in the robot block": _transposed_robot_block}


def show_mistakes() -> None:
    """Print what :func:`check_predict_covariance` says about the usual slips (its messages only, no answer)."""
    print_mistakes(MISTAKES, (), check=check_predict_covariance)
