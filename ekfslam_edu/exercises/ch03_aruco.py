"""Checks for notebook 03 (from an ArUco detection to a range-bearing observation: the range and bearing from T_rm, unnumbered in the article between eq. 8
and eq. 10, and eq. 10).

Two exercises:

- ``marker_range_bearing(T_rc, rvec, tvec) -> (r, phi)``: OpenCV's PnP pose of a marker (``rvec``,
  ``tvec`` as ``cv2.solvePnP`` returns them, shape (3, 1)) → ``T_cm`` → ``T_rm = T_rc T_cm`` → ``r = √(x²+y²)``, ``φ = atan2(y, x)``.
  Compared with :func:`ekfslam_edu.models.geometry.se3_from_rvec_tvec`, :func:`ekfslam_edu.models.geometry.se3_compose`
  and :func:`ekfslam_edu.models.measurement.range_bearing` (what :class:`ekfslam_edu.vision.aruco.MarkerFrontEnd` does).
- ``measurement_noise(r, phi, k_r, k_phi, sigma_r_min, sigma_phi_min) -> Q``: eq. 10 with floors,
  compared with :func:`ekfslam_edu.models.measurement.measurement_noise`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ekfslam_edu.models import measurement
from ekfslam_edu.exercises import call, compare, exercise, ExerciseFailed, hint_ladder, passed, print_mistakes, unpack
from ekfslam_edu.models.geometry import rot_z, se3, se3_compose, se3_from_rvec_tvec, se3_inverse
from ekfslam_edu.vision.camera import mount_transform


def reference_range_bearing(T_rc, rvec, tvec):
    """The package's answer: ``T_rm = T_rc T_cm``, then ``r = √(x²+y²)``, ``φ = atan2(y, x)`` of its translation (x, y)
    (unnumbered in the article, between eq. 8 and eq. 10)."""
    T_rm = se3_compose(T_rc, se3_from_rvec_tvec(rvec, tvec))
    return np.array(measurement.range_bearing(T_rm[0, 3], T_rm[1, 3]))


def pnp_cases():
    """Seeded ``(T_rc, rvec, tvec)`` as PnP would return them for floor markers seen by a pitched camera.

    Markers straight ahead, to the left, to the right, near and far; the mounts vary in height (0.4–0.8 m),
    pitch (25–40°) and forward offset.
    """
    rng = np.random.default_rng(303)
    placements = [(1.0, 0.0), (0.6, 0.35), (1.4, -0.5), (0.35, -0.12), (1.9, 0.45)]
    placements += [(float(rng.uniform(0.3, 2.0)), float(rng.uniform(-0.6, 0.6))) for _ in range(3)]
    cases = []
    for r, phi in placements:
        T_rc = mount_transform(float(rng.uniform(0.4, 0.8)), math.radians(float(rng.uniform(25, 40))),
                               float(rng.uniform(0.0, 0.15)))
        T_rm = se3(rot_z(float(rng.uniform(-np.pi, np.pi))), [r * math.cos(phi), r * math.sin(phi), 0.0])
        T_cm = se3_inverse(T_rc) @ T_rm
        rvec, _ = cv2.Rodrigues(T_cm[:3, :3])
        cases.append((T_rc, rvec.reshape(3, 1), T_cm[:3, 3].reshape(3, 1).copy()))
    return cases


def _rb(x, y):
    return np.array([math.hypot(x, y), math.atan2(y, x)])


def _hints(T_rc, rvec, tvec, expected):
    T_cm = se3_from_rvec_tvec(rvec, tvec)
    t = np.asarray(tvec, dtype=float).reshape(3)
    wrong_order = T_cm @ T_rc
    inverse_mount = se3_inverse(T_rc) @ T_cm
    T_rm = T_rc @ T_cm
    return [
        (_rb(*wrong_order[:2, 3]), "the composition is in the wrong order: T_rm = T_rc T_cm (robot ← camera ← marker)"),
        (_rb(*inverse_mount[:2, 3]), "you used T_cr = T_rc⁻¹; T_rc maps camera-frame points into the robot frame, "
                                     "so T_rm = T_rc T_cm"),
        (_rb(t[0], t[1]), "tvec is in the camera's optical frame (x right, y down, z forward): transform it "
                          "into the robot frame with T_rc before taking r and φ"),
        (np.array([np.linalg.norm(t), expected[1]]),
         "r is the distance from the camera (‖t_cm‖, a slant range through the air); the range wanted is the robot-frame "
         "floor distance √(x²+y²) of T_rm"),
        (np.array([expected[0], math.atan2(T_rm[0, 3], T_rm[1, 3])]), "atan2 takes (y, x): φ = atan2(y, x)"),
        (np.array([expected[0], math.degrees(expected[1])]), "φ must be in radians"),
        (expected[::-1], "return (r, φ): range first"),
    ]


@exercise("marker_range_bearing")
def check_marker_range_bearing(func) -> None:
    """Check ``func(T_rc, rvec, tvec) -> (r, phi)`` on seeded PnP results (range and bearing of T_rm)."""
    cases = pnp_cases()
    for T_rc, rvec, tvec in cases:
        expected = reference_range_bearing(T_rc, rvec, tvec)
        inputs = (f"a marker at r={expected[0]:.3f} m, φ={expected[1]:+.3f} rad seen from a camera "
                  f"{T_rc[2, 3]:.2f} m up (tvec={np.round(tvec.ravel(), 3).tolist()})")
        out = call(func, T_rc.copy(), rvec.copy(), tvec.copy(), name="marker_range_bearing")
        if isinstance(out, np.ndarray) and out.size == 2:
            out = tuple(out.reshape(-1))
        out = unpack(out, 2, "r, phi", "marker_range_bearing")
        try:
            got = np.array([float(np.squeeze(out[0])), float(np.squeeze(out[1]))])
        except (TypeError, ValueError) as exc:
            raise ExerciseFailed(f"marker_range_bearing must return two numbers (r, phi): {exc}") from exc
        compare(got, expected, "(r, φ) of T_rm", inputs, _hints(T_rc, rvec, tvec, expected), atol=1e-9)
    passed(f"marker_range_bearing: T_rm = T_rc T_cm, then r = √(x²+y²), φ = atan2(y, x), on {len(cases)} seeded PnP poses")


# ------------------------------------------------------------------ eq. 10 with floors
def noise_cases():
    """``(r, φ, k_r, k_φ, σ_r,min, σ_φ,min)``: straight ahead, left, right (φ < 0), far, floors 0 (pure eq. 10)."""
    return [
        (1.0, 0.0, 0.02, 0.05, 0.01, 0.005),      # φ = 0: only the floor keeps σ_φ > 0
        (0.8, 0.4, 0.02, 0.05, 0.01, 0.005),
        (1.5, -0.5, 0.02, 0.05, 0.01, 0.005),     # a marker on the right: σ_φ uses |φ|
        (0.3, -0.05, 0.02, 0.05, 0.01, 0.005),    # near, almost ahead: both floors active
        (2.5, 0.7, 0.015, 0.03, 0.0, 0.0),        # floors off: eq. 10 exactly
    ]


@exercise("measurement_noise")
def check_measurement_noise(func) -> None:
    """Check ``func(r, phi, k_r, k_phi, sigma_r_min, sigma_phi_min) -> Q`` (2×2) against eq. 10 with floors."""
    cases = noise_cases()
    for r, phi, k_r, k_phi, s_r, s_phi in cases:
        inputs = f"r={r}, φ={phi}, k_r={k_r}, k_φ={k_phi}, σ_r,min={s_r}, σ_φ,min={s_phi}"
        got = call(func, r, phi, k_r, k_phi, s_r, s_phi, name="measurement_noise")
        if got is None:
            raise ExerciseFailed("measurement_noise returned None: return the 2×2 matrix Q")
        exp = measurement.measurement_noise(r, phi, k_r, k_phi, s_r, s_phi)
        sr, sp = max(k_r * r, s_r), max(k_phi * abs(phi), s_phi)
        compare(got, exp, "Q (eq. 10 with floors)", inputs, [
            (np.diag([sr, sp]), "Q holds variances: square the standard deviations, Q = diag(σ_r², σ_φ²)"),
            (np.diag([sr ** 2, max(k_phi * phi, s_phi) ** 2]),
             "σ_φ = k_φ |φ|: a marker on the right (φ < 0) is as uncertain as one on the left — use abs(phi)"),
            (np.diag([(k_r * r) ** 2, (k_phi * phi) ** 2]),
             "this is eq. 10 without the floors: σ_r = max(k_r r, σ_r,min), σ_φ = max(k_φ |φ|, σ_φ,min)"),
            (np.diag([(k_r * r + s_r) ** 2, (k_phi * abs(phi) + s_phi) ** 2]),
             "the floors are lower bounds, not offsets: σ = max(k·x, σ_min), not k·x + σ_min"),
            (np.diag([(k_r * r) ** 2 + s_r ** 2, (k_phi * phi) ** 2 + s_phi ** 2]),
             "the floors are lower bounds on σ (max), not variances added to Q"),
            (np.diag([sp ** 2, sr ** 2]), "Q is ordered like z = (r, φ): range first"),
            (np.diag([max((k_r * r) ** 2, s_r), max((k_phi * abs(phi)) ** 2, s_phi)]),
             "the floor was applied to the variance: σ_r,min and σ_φ,min bound the standard deviations, "
             "σ = max(k·x, σ_min), and Q holds σ²"),
            (np.diag([max(k_r * r, s_r ** 2) ** 2, max(k_phi * abs(phi), s_phi ** 2) ** 2]),
             "the floor was squared before the max: compare σ with σ_min (both standard deviations), then square"),
        ], atol=1e-15)
    passed(f"measurement_noise matches eq. 10 with floors on {len(cases)} cases (φ = 0, φ < 0, floors off)")


# ------------------------------------------------------------------ hints: chNN.hint("name"), one more per call
HINTS = {
    "marker_range_bearing": [
        "PnP gives the marker's pose in the camera frame, T_cm; the range and bearing are measured in the "
         "robot frame, on the floor.",
        "se3_from_rvec_tvec(rvec, tvec) builds T_cm; the marker in the robot frame is T_rm = T_rc "
         "T_cm (robot ← camera ← marker).",
        "Use only T_rm's translation (x, y) = (T_rm[0, 3], T_rm[1, 3]): the floor distance, not the slant "
         "range ‖tvec‖ through the air.",
        "r and φ are the polar coordinates of that floor point (x, y) in the robot frame: mind numpy's "
         "argument order for the angle, radians, range first.",
    ],
    "measurement_noise": [
        "Q is a 2×2 diagonal matrix of variances ordered like z = (r, φ).",
        "Eq. 10: σ_r = k_r r and σ_φ = k_φ |φ|; the floors are lower bounds on these standard deviations.",
        "Each σ is the larger of its slope term and its floor; a marker on the right (φ < 0) is as "
         "uncertain as one on the left.",
        "Q holds variances and the floors are standard deviations (metres, radians): decide whether the "
         "floor is compared before or after squaring.",
    ],
}
hint = hint_ladder(HINTS)


def _wrong_order(T_rc, rvec, tvec):
    T = se3_from_rvec_tvec(rvec, tvec) @ T_rc
    return _rb(T[0, 3], T[1, 3])


def _slant_range(T_rc, rvec, tvec):
    return float(np.linalg.norm(tvec)), float(reference_range_bearing(T_rc, rvec, tvec)[1])


def _floor_on_variance(r, phi, k_r, k_phi, sigma_r_min, sigma_phi_min):
    return np.diag([max((k_r * r) ** 2, sigma_r_min), max((k_phi * abs(phi)) ** 2, sigma_phi_min)])


MISTAKES = {"the product in the wrong order, T_cm T_rc": (check_marker_range_bearing, _wrong_order),
            "the slant range ‖t_cm‖": (check_marker_range_bearing, _slant_range),
            "eq. 10's floor applied to the variance": (check_measurement_noise, _floor_on_variance)}


def show_mistakes(*names: str) -> None:
    """Print what the checks say about the usual slips (``names``: keys of :data:`MISTAKES`, default all)."""
    print_mistakes(MISTAKES, names)
