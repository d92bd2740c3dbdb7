"""Checks for notebook 04 (the measurement update, eq. 11-16).

Two exercises:

- ``observe(pose, landmark) -> (z_hat, H_nu)``: the range-bearing model ``h`` (eq. 11-12, 16) and its
  Jacobian ``H_ν`` (eq. 13), compared with :func:`ekfslam_edu.models.measurement.observe`;
- ``ekf_update(mean, cov, index, z, Q) -> (mean, cov)``: one EKF update with a known landmark
  (eq. 14-15), compared with the literal filter :class:`ekfslam_edu.filter.textbook.TextbookEKFSLAM`,
  including an observation whose bearing innovation crosses ±π.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ekfslam_edu.models import measurement
from ekfslam_edu.filter import textbook
from ekfslam_edu.exercises import call, compare, exercise, ExerciseFailed, hint_ladder, passed, print_mistakes, unpack
from ekfslam_edu.exercises.ch02_prediction import random_state_cov
from ekfslam_edu.models.geometry import wrap_angle


def observe_cases():
    cases = [
        (np.array([0.0, 0.0, 0.0]), np.array([2.0, 1.0])),
        (np.array([1.0, -1.0, np.pi / 2]), np.array([1.0, 1.5])),      # straight ahead
        (np.array([0.0, 0.0, 3.0]), np.array([-1.0, -0.5])),           # atan2 − θ = −5.68: must wrap
        (np.array([0.5, 0.5, -3.0]), np.array([-1.0, 0.8])),           # atan2 − θ = +5.7: must wrap
    ]
    rng = np.random.default_rng(404)
    for _ in range(4):
        pose = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)])
        cases.append((pose, pose[:2] + rng.uniform(0.3, 2.5) * np.array([np.cos(a := rng.uniform(-np.pi, np.pi)),
                                                                           np.sin(a)])))
    return cases


@exercise("observe")
def check_observe(func) -> None:
    """Check ``func(pose, landmark) -> (z_hat, H_nu)`` against eq. 11-13, 16."""
    cases = observe_cases()
    for pose, lm in cases:
        inputs = f"pose={np.round(pose, 3).tolist()}, landmark={np.round(lm, 3).tolist()}"
        z_hat, H_nu = unpack(call(func, pose.copy(), lm.copy(), name="observe"), 2, "z_hat, H_nu", "observe")
        exp_z, exp_H = measurement.observe(pose, lm)
        dx, dy = lm - pose[:2]
        raw = np.array([exp_z[0], np.arctan2(dy, dx) - pose[2]])
        compare(z_hat, exp_z, "z_hat = h(ξ, m) (eq. 11-12)", inputs, [
            (raw, "the bearing is right only modulo 2π — wrap atan2(δ_y, δ_x) − θ to (-π, π] with wrap_angle"),
            (np.array([exp_z[0], np.arctan2(dy, dx)]), "the bearing is measured from the robot's heading: subtract θ"),
            (np.array([exp_z[0] ** 2, exp_z[1]]), "the range is √q, not q = δᵀδ"),
            (np.array([exp_z[0], wrap_angle(np.arctan2(dx, dy) - pose[2])]),
             "the atan2 arguments are swapped: φ̂ = atan2(δ_y, δ_x) − θ, y first"),
            (exp_z[::-1], "z is ordered (r, φ): range first"),
        ])
        H_wrong_theta = exp_H.copy()
        H_wrong_theta[1, 2] = 1.0
        q = dx * dx + dy * dy
        H_bearing_sqrt = exp_H.copy()                  # bearing row over √q instead of q
        H_bearing_sqrt[1] *= np.sqrt(q)
        H_bearing_both = exp_H.copy()                  # bearing row over q√q
        H_bearing_both[1] /= np.sqrt(q)
        H_lm_transposed = exp_H.copy()                 # the 2×2 landmark block written column for row
        H_lm_transposed[:, 3:] = exp_H[:, 3:].T
        H_xy_transposed = exp_H.copy()
        H_xy_transposed[:, :2] = exp_H[:, :2].T
        H_pose_sign = exp_H.copy()                     # ∂δ/∂(x, y) = +I instead of −I
        H_pose_sign[:, :2] *= -1
        H_range_q = exp_H.copy()                       # range row over q instead of √q
        H_range_q[0] /= np.sqrt(q)
        compare(H_nu, exp_H, "H_nu = ∂h/∂[x, y, θ, m_x, m_y] (eq. 13)", inputs, [
            (exp_H.T, "H_ν is transposed: it is 2×5, one row per measurement component"),
            (exp_H[::-1], "the rows of H_ν are swapped: row 0 is ∂r/∂·, row 1 is ∂φ/∂· (z = (r, φ), range first)"),
            (H_lm_transposed, "the landmark block H_ν[:, 3:] is transposed: row i is the derivative of z_i, "
                              "column j the derivative with respect to m_j — ∂r/∂m_y is δ_y/√q (row 0, column 4), "
                              "∂φ/∂m_x is −δ_y/q (row 1, column 3)"),
            (H_xy_transposed, "the robot-position block H_ν[:, :2] is transposed: row 0 is ∂r/∂(x, y), "
                              "row 1 is ∂φ/∂(x, y)"),
            (H_pose_sign, "the (x, y) columns have the landmark's sign: δ = m − (x, y), so ∂δ/∂(x, y) = −I and "
                          "the robot-position block is minus the landmark block"),
            (H_range_q, "the range row is divided by q; ∂√q/∂δ = δ/√q — only the bearing row is over q"),
            (H_wrong_theta, "you have ∂φ/∂θ = +1 (H_ν[1, 2]); φ̂ = atan2(δ_y, δ_x) − θ, so ∂φ/∂θ = −1: turning "
                            "the robot left moves the marker to the right in its view"),
            (-exp_H, "H_ν has the wrong sign: ∂r/∂m = δ/√q points from the robot to the landmark"),
            (H_bearing_sqrt, "the bearing row is divided by √q; it is (δ_y, −δ_x, −q, −δ_y, δ_x)/q — only the "
                             "range row has √q"),
            (H_bearing_both, "the bearing row is divided by q√q; it is (δ_y, −δ_x, −q, −δ_y, δ_x)/q"),
        ])
    passed(f"observe matches h and H_ν (eq. 11-13, 16) on {len(cases)} seeded cases (two bearings wrap)")


# ------------------------------------------------------------------ the update
def _reference(mean, cov, index, z, Q):
    """The literal filter of Table 10.1 on the given state."""
    f = textbook.TextbookEKFSLAM.from_state(mean, cov, range((mean.size - 3) // 2),
                                            wheelbase=0.3, k=0.0, k_r=0.0, k_phi=0.0)
    f.update((index - 3) // 2, float(z[0]), float(z[1]), Q=Q)
    return f.mean, f.cov


#: what each usual slip of ``ekf_update`` gives on each of :func:`update_cases`, precomputed (the slips are the
#: answer a flag away, so they are not shipped; tests/instructor/mistake_variants.py writes this file)
SLIPS_FILE = Path(__file__).parent / "mistakes" / "ch04_update.json"


#: the message for an H whose bearing row has ∂φ/∂θ = +1 in the heading column
THETA_SIGN = ("your H has ∂φ/∂θ = +1 (the bearing row's heading column, H[1, 2]); φ̂ = atan2(δ_y, δ_x) − θ, so "
              "∂φ/∂θ = −1: turning the robot left moves the marker to the right in its view")


def update_slips() -> list[tuple[tuple, dict]]:
    """``[(case, {slip: (mean, cov)})]`` for each case of :func:`update_cases`, read from :data:`SLIPS_FILE`."""
    out = []
    for case in json.loads(SLIPS_FILE.read_text(encoding="utf-8"))["cases"]:
        given = case.pop("inputs")
        inputs = tuple(np.array(given[k]) if k != "index" else given[k] for k in ("mean", "cov", "index", "z", "Q"))
        out.append((inputs, {slip: (np.array(o["mean"]), np.array(o["cov"])) for slip, o in case.items()}))
    return out


def _slips_of(case, known) -> dict:
    """The slips' outputs recorded for ``case``, or ``{}`` for a case the file was not made on (the hidden
    cases of ``grade``): a slip is named only where its output is known."""
    for inputs, slips in known:
        if all(np.shape(a) == np.shape(b) and np.allclose(a, b, rtol=0, atol=1e-9) for a, b in zip(case, inputs, strict=True)):
            return slips
    return {}


def update_cases():
    rng = np.random.default_rng(405)
    cases = []
    for n_lm, j in ((1, 0), (3, 1), (5, 4)):
        cov = random_state_cov(n_lm, rng) * 0.1
        mean = np.concatenate([[*rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)], rng.uniform(-3, 3, 2 * n_lm)])
        index = 3 + 2 * j
        z_hat, _ = measurement.observe(mean[:3], mean[index:index + 2])
        z = z_hat + rng.normal(0, [0.05, 0.05])
        cases.append((mean, cov, index, np.array([z[0], wrap_angle(z[1])]), np.diag([0.05 ** 2, 0.03 ** 2])))
    # a marker straight behind: predicted bearing just below +π, measured just above −π
    mean = np.array([0.0, 0.0, 0.0, -2.0, 0.02, 1.0, 1.0])
    cov = np.diag([0.01, 0.01, 0.004, 0.02, 0.02, 0.03, 0.03])
    cases.append((mean, cov, 3, np.array([2.01, -np.pi + 0.01]), np.diag([0.05 ** 2, 0.03 ** 2])))
    # a heading just below +π that the update turns past it: the new mean's heading must be wrapped too
    mean = np.array([0.3, -0.2, np.pi - 0.01, -1.5, -0.4])
    cov = np.diag([0.01, 0.01, 0.02, 0.001, 0.001])
    z_hat, _ = measurement.observe(mean[:3], mean[3:])
    cases.append((mean, cov, 3, np.array([z_hat[0] + 0.01, z_hat[1] - 0.08]), np.diag([0.05 ** 2, 0.03 ** 2])))
    return cases


@exercise("update")
def check_update(func) -> None:
    """Check ``func(mean, cov, index, z, Q) -> (mean, cov)`` (eq. 14-15) against the textbook filter."""
    cases = update_cases()
    known = update_slips()
    for case in cases:
        mean, cov, index, z, Q = case
        slips = _slips_of(case, known)
        n = mean.size
        inputs = f"a {n}-dim state, landmark at index {index}, z=({z[0]:.3f}, {z[1]:.3f})"
        out = unpack(call(func, mean.copy(), cov.copy(), index, z.copy(), Q.copy(), name="ekf_update"), 2,
                     "mean, cov", "ekf_update")
        exp_mean, exp_cov = _reference(mean, cov, index, z, Q)

        def slip(name, part, why, slips=slips):
            return [(slips[name][part], why)] if name in slips else []
        heading_turned = "heading" in slips and abs(slips["heading"][0][2]) > np.pi
        compare(out[0], exp_mean, "the updated mean (eq. 15)", inputs, [
            *(slip("heading", 0, "the new mean's heading was not wrapped: μ + K ν turned θ past ±π; wrap its "
                                 "heading to (−π, π] with wrap_angle, like every angle the filter keeps")
              if heading_turned else []),
            *slip("unwrapped", 0, "the bearing innovation φ − φ̂ was not wrapped: near ±π it is off by 2π and drags "
                                  "the whole state (wrap it with wrap_angle)"),
            *slip("no_Q", 0, "S = H Σ Hᵀ + Q: the measurement noise Q is missing from the innovation covariance"),
            *slip("flipped", 0, "the innovation is ν = z − ẑ, not ẑ − z"),
            *slip("theta_sign", 0, THETA_SIGN),
        ], atol=1e-8)
        compare(out[1], exp_cov, "the updated covariance (eq. 15)", inputs, [
            *slip("no_Q", 1, "S = H Σ Hᵀ + Q: the measurement noise Q is missing from the innovation covariance"),
            (cov, "the covariance did not change: Σ ← (I − K H) Σ"),
            *slip("gain_right", 1, "you computed Σ (I − K H); eq. 15 is (I − K H) Σ — K H multiplies from the left "
                                   "(matrix products do not commute, and Σ (I − K H) is not even symmetric)"),
            *slip("theta_sign", 1, THETA_SIGN),
        ], atol=1e-8)
        if not np.allclose(np.asarray(out[1]), np.asarray(out[1]).T, atol=1e-9):
            raise ExerciseFailed(f"the updated covariance for {inputs} is not symmetric")
    passed(f"ekf_update matches the textbook EKF on {len(cases)} seeded updates (one bearing innovation across ±π, "
           "one heading turned past π)")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "observe": [
        "Let δ = m − (x, y) and q = δᵀδ. The range is √q; the bearing is δ's direction measured from the "
         "robot's heading θ.",
        "φ̂ = atan2(δ_y, δ_x) − θ wrapped to (−π, π] (wrap_angle); np.arctan2 takes y first.",
        "H_ν (eq. 13) is 2×5, columns (x, y, θ, m_x, m_y). Start from the derivatives with respect to δ: "
         "∂√q/∂δ = δᵀ/√q and ∂atan2(δ_y, δ_x)/∂δ = (−δ_y, δ_x)/q (section 1 derives both).",
        "Chain rule: δ = m − (x, y), so the landmark columns are the δ-derivatives and the (x, y) columns "
         "their negatives; θ enters the bearing only through −θ, the range not at all.",
    ],
    "update": [
        "Lift H_ν to the whole state (eq. 14): H = H_ν F_i is 2×n, non-zero only in the robot's and this "
         "landmark's columns (projection_F_i(n, index), imported in the notebook).",
        "S = H Σ Hᵀ + Q and K = Σ Hᵀ S⁻¹ (eq. 15).",
        "The innovation is ν = z − ẑ with its bearing wrapped; the new mean is μ + K ν, heading wrapped.",
        "The covariance shrinks by what the update learned: eq. 15 multiplies Σ by (I − K H). On which "
         "side? Matrix products do not commute; check that your result is symmetric.",
    ],
}
hint = hint_ladder(HINTS)


def _bearing_gain(mean, cov, index, Q):
    """The Kalman gain's bearing column ``K e₂``, read off the textbook filter: fed the range it predicts
    and a bearing 0.1 rad off, its mean moves by ``K ν`` with ``ν = (0, ±0.1)``."""
    z_hat = measurement.observe(mean[:3], mean[index:index + 2])[0]
    f = textbook.TextbookEKFSLAM.from_state(mean, cov, range((mean.size - 3) // 2),
                                            wheelbase=0.3, k=0.0, k_r=0.0, k_phi=0.0)
    res = f.update((index - 3) // 2, float(z_hat[0]), float(z_hat[1] - 0.1 * np.sign(z_hat[1])), Q=Q)
    moved = f.mean - mean
    moved[2] = wrap_angle(moved[2])
    return moved / res.innovation[1]


def update_without_wrap(mean, cov, index, z, Q):
    """The update of eq. 14-15 with one mistake: the bearing innovation ``φ − φ̂`` not wrapped (a wrong answer,
    shown for its consequences; it fails :func:`check_update`). The textbook filter's update, moved on by
    the gain times the 2π it wrapped away."""
    wrapped, new_cov = _reference(mean, cov, index, z, Q)
    raw = float(z[1] - measurement.observe(mean[:3], mean[index:index + 2])[0][1])
    dragged = wrapped + _bearing_gain(mean, cov, index, Q) * (raw - wrap_angle(raw))
    dragged[2] = wrap_angle(dragged[2])
    return dragged, new_cov


def _transposed_H(pose, landmark):
    z_hat, H_nu = measurement.observe(pose, landmark)
    return z_hat, H_nu.T


def _gain_on_the_right(mean, cov, index, z, Q):
    """``Σ (I − K H)``: from the textbook's ``Σ' = (I − K H) Σ`` it is ``Σ Σ' Σ⁻¹``."""
    new_mean, new_cov = _reference(mean, cov, index, z, Q)
    return new_mean, cov @ np.linalg.solve(cov, new_cov.T).T


def _heading_not_wrapped(mean, cov, index, z, Q):
    """The textbook update with the new heading left as ``θ + (K ν)_θ``, not wrapped."""
    new_mean, new_cov = _reference(mean, cov, index, z, Q)
    new_mean[2] = mean[2] + wrap_angle(new_mean[2] - mean[2])
    return new_mean, new_cov


MISTAKES = {"a transposed H_ν": (check_observe, _transposed_H),
            "the bearing innovation not wrapped": (check_update, update_without_wrap),
            "Σ (I − K H) instead of (I − K H) Σ": (check_update, _gain_on_the_right),
            "the new heading not wrapped": (check_update, _heading_not_wrapped)}


def show_mistakes(*names: str) -> None:
    """Print what the checks say about the usual slips (``names``: keys of :data:`MISTAKES`, default all)."""
    print_mistakes(MISTAKES, names)
