"""Checks for notebook 05 (new landmarks, eq. 17-20); its experiment is :mod:`ekfslam_edu.course.mapping_study`.

Exercises:

- ``inverse_observe(pose, r, phi) -> (m, G_p, G_z)`` (eq. 17, 19-20), compared with
  :func:`ekfslam_edu.models.measurement.inverse_observe`;
- ``augment(mean, cov, r, phi, Q) -> (mean, cov)`` (eq. 17-20), compared with the literal filter
  :class:`ekfslam_edu.filter.textbook.TextbookEKFSLAM` adding a new landmark;
- ``large_prior_init(mean, cov, r, phi, Q, prior_var) -> (mean, cov)``: Thrun's route (Probabilistic
  Robotics, Table 10.1): append ``m = g(ξ, z)`` with the prior ``prior_var · I`` and no cross terms, then
  the normal EKF update (eq. 14-15) with the same observation; compared with the literal filter doing
  exactly that. As ``prior_var`` grows the result tends to the direct augmentation of eq. 17-20.
"""

from __future__ import annotations


import numpy as np

from ekfslam_edu.models import measurement
from ekfslam_edu.filter import textbook
from ekfslam_edu.exercises import call, compare, exercise, ExerciseFailed, hint_ladder, passed, print_mistakes, unpack
from ekfslam_edu.exercises.ch02_prediction import random_state_cov


def inverse_cases():
    cases = [(np.array([0.0, 0.0, 0.0]), 1.0, 0.0), (np.array([1.0, 2.0, np.pi / 2]), 1.5, 0.4),
             (np.array([-1.0, 0.5, 3.0]), 2.0, 0.5)]
    rng = np.random.default_rng(505)
    for _ in range(4):
        cases.append((np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)]),
                      float(rng.uniform(0.3, 3.0)), float(rng.uniform(-1.2, 1.2))))
    return cases


def _degree_hints(pose, r, phi):
    """Landmark positions a learner gets by treating the radian angles as degrees."""
    x, y, th = pose
    a = np.radians(th + phi)
    return [(np.array([x + r * np.cos(a), y + r * np.sin(a)]),
             "np.cos/np.sin were given np.radians(θ + φ): θ and φ are already in radians, convert nothing"),
            (np.array([x + r * np.cos(np.degrees(th + phi)), y + r * np.sin(np.degrees(th + phi))]),
             "np.cos/np.sin were given degrees: they take radians, and θ and φ already are radians")]


@exercise("inverse_observe")
def check_inverse_observe(func) -> None:
    """Check ``func(pose, r, phi) -> (m, G_p, G_z)`` against eq. 17, 19-20."""
    cases = inverse_cases()
    for pose, r, phi in cases:
        inputs = f"pose={np.round(pose, 3).tolist()}, r={r:.3f}, φ={phi:.3f}"
        m, G_p, G_z = unpack(call(func, pose.copy(), r, phi, name="inverse_observe"), 3, "m, G_p, G_z",
                             "inverse_observe")
        exp_m, exp_Gp, exp_Gz = measurement.inverse_observe(pose, r, phi)
        x, y, th = pose
        compare(m, exp_m, "m = g(ξ, z) (eq. 17)", inputs, [
            (np.array([x + r * np.cos(phi), y + r * np.sin(phi)]),
             "the bearing is relative to the robot: the landmark lies along θ + φ, not φ"),
            (np.array([x + r * np.cos(th - phi), y + r * np.sin(th - phi)]), "use θ + φ, not θ − φ"),
        ] + _degree_hints(pose, r, phi))
        compare(G_p, exp_Gp, "G_p = ∂g/∂ξ (eq. 19)", inputs, [
            (exp_Gp[:, :2], "G_p is 2×3: the landmark also depends on the heading θ"),
            (np.eye(2, 3), "the θ column of G_p is zero: m = (x, y) + r (cos(θ+φ), sin(θ+φ)) turns with the "
                           "heading — differentiate it by θ"),
            (exp_Gp * [1.0, 1.0, -1.0], "the θ column has the wrong signs: ∂(r cos(θ+φ))/∂θ = −r sin(θ+φ), "
                                        "∂(r sin(θ+φ))/∂θ = +r cos(θ+φ)"),
            (exp_Gp.T, "G_p is transposed: it is 2×3, rows (m_x, m_y), columns (x, y, θ)"),
        ])
        compare(G_z, exp_Gz, "G_z = ∂g/∂(r, φ) (eq. 20)", inputs, [
            (exp_Gz[:, ::-1], "the columns are swapped: z = (r, φ), range first"),
            (exp_Gz.T, "G_z is transposed: rows are (m_x, m_y), columns (r, φ)"),
            (np.column_stack([exp_Gz[:, 0], exp_Gz[:, 1] / r]),
             "the φ column misses the factor r: ∂m/∂φ = r (−sin(θ+φ), cos(θ+φ)) — a bearing error moves the "
             "landmark further the further away it is"),
            (np.column_stack([exp_Gz[:, 0], -exp_Gz[:, 1]]),
             "the φ column has the wrong signs: ∂m/∂φ = r (−sin(θ+φ), +cos(θ+φ)), the same as G_p's θ column"),
        ])
    passed(f"inverse_observe matches eq. 17, 19-20 on {len(cases)} seeded cases")


def reference_augment(mean, cov, r, phi, Q):
    """The package's answer to the augment exercise: the literal filter adding a landmark (eq. 17-20)."""
    return _reference_augment(mean, cov, r, phi, Q)


def _reference_augment(mean, cov, r, phi, Q):
    f = textbook.TextbookEKFSLAM.from_state(mean, cov, range((mean.size - 3) // 2),
                                            wheelbase=0.3, k=0.0, k_r=0.0, k_phi=0.0)
    f.update(10_000, r, phi, Q=Q)
    return f.mean, f.cov


def _random_case(n_lm: int, rng):
    """A seeded state with ``n_lm`` landmarks, an observation ``(r, φ)`` and its ``Q``: the checks' inputs."""
    cov = random_state_cov(n_lm, rng) * 0.1
    mean = np.concatenate([[*rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)], rng.uniform(-3, 3, 2 * n_lm)])
    r, phi = float(rng.uniform(0.5, 2.5)), float(rng.uniform(-1, 1))
    Q = np.diag([(0.05 * r) ** 2, 0.02 ** 2])
    return mean, cov, r, phi, Q


@exercise("augment")
def check_augment(func) -> None:
    """Check ``func(mean, cov, r, phi, Q) -> (mean, cov)`` (eq. 17-20) against the textbook filter."""
    rng = np.random.default_rng(506)
    count = 0
    for n_lm in (0, 1, 4):
        mean, cov, r, phi, Q = _random_case(n_lm, rng)
        n = mean.size
        inputs = f"a {n}-dim state, z=({r:.3f}, {phi:.3f})"
        new_mean, new_cov = unpack(call(func, mean.copy(), cov.copy(), r, phi, Q.copy(), name="augment"), 2,
                                   "mean, cov", "augment")
        exp_mean, exp_cov = _reference_augment(mean, cov, r, phi, Q)
        _, G_p, G_z = measurement.inverse_observe(mean[:3], r, phi)
        no_cross = exp_cov.copy()
        no_cross[n:, :n] = 0.0
        no_cross[:n, n:] = 0.0
        robot_only = exp_cov.copy()
        robot_only[n:, 3:n] = 0.0
        robot_only[3:n, n:] = 0.0
        no_pose = exp_cov.copy()
        no_pose[n:, n:] = G_z @ Q @ G_z.T
        no_meas = exp_cov.copy()
        no_meas[n:, n:] = G_p @ cov[:3, :3] @ G_p.T
        lower_only = exp_cov.copy()                    # Σ_mx written below the diagonal only
        lower_only[:n, n:] = 0.0
        upper_only = exp_cov.copy()
        upper_only[n:, :n] = 0.0
        compare(new_mean, exp_mean, "the augmented mean (eq. 17)", inputs,
                [(np.concatenate([mean, w]), why) for w, why in _degree_hints(mean[:3], r, phi)])
        c = np.asarray(new_cov, dtype=float) if np.shape(new_cov) == exp_cov.shape else None
        if c is not None and np.all(np.isfinite(c)) and not np.allclose(c, c.T, atol=1e-12) \
                and not any(np.allclose(c, w, atol=1e-12) for w in (lower_only, upper_only)):
            k = np.unravel_index(int(np.argmax(np.abs(c - c.T))), c.shape)
            raise ExerciseFailed(f"the augmented covariance (eq. 18-20) for {inputs}: not symmetric (entry "
                                 f"{tuple(int(i) for i in k)} differs from its mirror by "
                                 f"{float(abs(c[k] - c.T[k])):.3g}); Σ_xm must be Σ_mxᵀ")
        compare(new_cov, exp_cov, "the augmented covariance (eq. 18-20)", inputs, [
            (no_cross, "the new landmark has no cross-covariance Σ_mx with the old state; it must be "
                       "G_p Σ_ξ,· — the landmark was placed from an uncertain robot pose"),
            (robot_only, "Σ_mx is only filled in for the robot columns: the robot is correlated with the map, "
                         "so the new landmark is too — use G_p times the robot's whole rows Σ_ξ,·"),
            (no_pose, "Σ_m misses G_p Σ_ξ G_pᵀ: the robot's own uncertainty carries into the landmark"),
            (no_meas, "Σ_m misses G_z Q G_zᵀ: the measurement noise carries into the landmark"),
            (lower_only, "Σ_mx is in the new rows but not in the new columns: set Σ_xm = Σ_mxᵀ too, "
                         "a covariance is symmetric"),
            (upper_only, "Σ_xm is in the new columns but not in the new rows: set Σ_mx = Σ_xmᵀ too, "
                         "a covariance is symmetric"),
        ], atol=1e-12)
        count += 1
    passed(f"augment matches eq. 17-20 on {count} seeded states (0, 1 and 4 landmarks before)")


def _reference_large_prior_init(mean, cov, r, phi, Q, prior_var):
    m, _, _ = measurement.inverse_observe(mean[:3], r, phi)
    n = mean.size
    prior = np.zeros((n + 2, n + 2))
    prior[:n, :n] = cov
    prior[n:, n:] = prior_var * np.eye(2)
    n_lm = (n - 3) // 2
    f = textbook.TextbookEKFSLAM.from_state(np.concatenate([mean, m]), prior, range(n_lm + 1),
                                            wheelbase=0.3, k=0.0, k_r=0.0, k_phi=0.0)
    f.update(n_lm, r, phi, Q=Q)
    return f.mean, f.cov


def _large_prior_gain_right(mean, cov, r, phi, Q, prior_var):
    """Thrun's route with the covariance update written ``P (I − K H)`` (a wrong answer). From the literal
    filter's ``P' = (I − K H) P`` it is ``P P' P⁻¹``, ``P`` the prior."""
    new_mean, new_cov = _reference_large_prior_init(mean, cov, r, phi, Q, prior_var)
    n = mean.size
    prior = np.zeros((n + 2, n + 2))                 # the prior the check shows (and hint 2 states)
    prior[:n, :n] = cov
    prior[n:, n:] = prior_var * np.eye(2)
    return new_mean, prior @ np.linalg.solve(prior, new_cov.T).T


def reference_large_prior_init(mean, cov, r, phi, Q, prior_var):
    """The package's answer to the large-prior exercise (Table 10.1 route), by the literal filter."""
    return _reference_large_prior_init(mean, cov, r, phi, Q, prior_var)


@exercise("large_prior_init")
def check_large_prior_init(func) -> None:
    """Check ``func(mean, cov, r, phi, Q, prior_var) -> (mean, cov)``: a large prior, then the normal update."""
    rng = np.random.default_rng(507)
    count = 0
    for n_lm in (0, 1, 3):
        mean, cov, r, phi, Q = _random_case(n_lm, rng)
        prior_var = 10.0 ** float(rng.uniform(0, 2))
        n = mean.size
        inputs = f"a {n}-dim state, z=({r:.3f}, {phi:.3f}), prior_var={prior_var:.3g}"
        new_mean, new_cov = unpack(call(func, mean.copy(), cov.copy(), r, phi, Q.copy(), prior_var,
                                        name="large_prior_init"), 2, "mean, cov", "large_prior_init")
        exp_mean, exp_cov = _reference_large_prior_init(mean, cov, r, phi, Q, prior_var)
        m, _, _ = measurement.inverse_observe(mean[:3], r, phi)
        prior = np.zeros((n + 2, n + 2))
        prior[:n, :n] = cov
        prior[n:, n:] = prior_var * np.eye(2)
        direct_mean, direct_cov = _reference_augment(mean, cov, r, phi, Q)
        compare(new_mean, exp_mean, "the mean after initialising and updating", inputs, [
            (np.concatenate([mean, np.zeros(2)]),
             "the new landmark's mean is still 0: place it at m = g(ξ, z) (eq. 17) before the update"),
        ], atol=1e-9)
        compare(new_cov, exp_cov, "the covariance after initialising and updating", inputs, [
            (prior, "this is the prior before the update: now run the normal EKF update (eq. 14-15) with the "
                    "same observation z on the augmented state"),
            (direct_cov, "this is the direct augmentation (eq. 17-20), the limit for prior_var → ∞; the "
                         "exercise asks for the large-prior route at the given finite prior_var"),
            (_large_prior_gain_right(mean, cov, r, phi, Q, prior_var)[1],
             "you computed P (I − K H); eq. 15 is (I − K H) P — K H multiplies from the left (as in notebook 04: "
             "P (I − K H) is not even symmetric)"),
        ], atol=1e-9)
        count += 1
    passed(f"large_prior_init matches the large prior + update of Table 10.1 on {count} seeded states")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "inverse_observe": [
        "The landmark lies at distance r from the robot in the direction θ + φ: the bearing is relative to "
         "the heading.",
        "Eq. 17: m = (x + r cos(θ + φ), y + r sin(θ + φ)); G_p is its 2×3 derivative with respect to (x, y, "
         "θ).",
        "G_p: differentiate both lines of eq. 17 by x, by y and by θ — only the θ column is not a unit "
         "vector. G_z is the 2×2 derivative with respect to (r, φ).",
        "G_z: ∂m/∂r is the unit vector towards the landmark; θ and φ enter eq. 17 only as θ + φ, so ∂m/∂φ "
         "equals the θ column of your G_p.",
    ],
    "augment": [
        "The new mean is the old one with m = g(ξ, z) (eq. 17) appended; the covariance grows by two rows "
         "and two columns.",
        "The new landmark's own block is Σ_m = G_p Σ_ξ G_pᵀ + G_z Q G_zᵀ (eq. 18), with G_p, G_z from "
         "measurement.inverse_observe.",
        "Its cross-covariance with the old state comes through the robot alone: G_p times the robot's rows "
         "of Σ, all n columns of them (not only the robot's three).",
        "The new covariance has four blocks: the old Σ unchanged, the landmark's Σ_m, and the "
         "cross-covariance on both sides — let the shapes (2×n and n×2) tell you which goes where, and keep "
         "it symmetric.",
    ],
    "large_prior_init": [
        "Two steps: first append the landmark as if nothing were known about it, then treat the same "
         "observation as an ordinary re-observation (Probabilistic Robotics, Table 10.1).",
        "The prior: mean m = g(ξ, z) (eq. 17) appended to the state; covariance [[Σ, 0], [0, prior_var·I]] "
         "— no cross terms, the update will create them.",
        "The update is notebook 04's with H_t = H_ν F_i at the new landmark's index n (eq. 14). The "
         "innovation ν is zero: m was placed on z.",
        "So only the covariance changes: run one notebook-04 update of the new landmark on the prior state, "
         "and compare its size with the direct augmentation's.",
    ],
}
hint = hint_ladder(HINTS)


def large_prior_gaps(mean, cov, r, phi, Q, prior_vars):
    """How far Thrun's route lands from the direct augmentation, for each prior variance in ``prior_vars``.

    Returns ``(gap, gap_joseph)``: ``max |P(prior) − P_direct|`` with the covariance update ``(I − KH) P`` and
    with the Joseph form ``(I − KH) P (I − KH)ᵀ + K Q Kᵀ`` — the consequence notebook 05 plots, not an answer.
    """
    _, direct = _reference_augment(mean, cov, r, phi, Q)
    m, _, _ = measurement.inverse_observe(mean[:3], r, phi)
    n = mean.size
    mu = np.concatenate([mean, m])
    H = measurement.observe(mu[:3], mu[n:])[1] @ textbook.projection_F_i(n + 2, n)
    gap, gap_joseph = [], []
    for lam in prior_vars:
        _, P_l = _reference_large_prior_init(mean, cov, r, phi, Q, lam)
        gap.append(np.abs(P_l - direct).max())
        P = np.zeros((n + 2, n + 2))
        P[:n, :n], P[n:, n:] = cov, lam * np.eye(2)
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + Q)
        A = np.eye(n + 2) - K @ H
        gap_joseph.append(np.abs(A @ P @ A.T + K @ Q @ K.T - direct).max())
    return np.array(gap), np.array(gap_joseph)


def _zero_cross(mean, cov, r, phi, Q):
    new_mean, out = _reference_augment(mean, cov, r, phi, Q)
    n = mean.size
    out[n:, :n] = out[:n, n:] = 0.0
    return new_mean, out


def _robot_columns_only(mean, cov, r, phi, Q):
    new_mean, out = _reference_augment(mean, cov, r, phi, Q)
    n = mean.size
    out[n:, 3:n] = 0.0
    out[3:n, n:] = 0.0
    return new_mean, out


MISTAKES = {"no cross-covariance": (check_augment, _zero_cross),
            "the cross-covariance for the robot columns only": (check_augment, _robot_columns_only),
            "P (I − K H) in the large-prior route": (check_large_prior_init, _large_prior_gain_right)}


def show_mistakes(*names: str) -> None:
    """Print what the checks say about the usual slips (``names``: keys of :data:`MISTAKES`, default all)."""
    print_mistakes(MISTAKES, names)
