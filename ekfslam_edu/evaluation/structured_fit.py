"""The structured noise fit over several MR.CLAM robots: forward/heading odometry, coloured measurement noise.

:func:`fit_structured` fits, in order and with nothing tuned per robot:

1. the systematic errors and eq. 10's noise on the robot with the most landmark measurements inside Vicon
   (:func:`ekfslam_edu.evaluation.mrclam_fit.fit_noise` without the consistency step, the rule fixed in
   advance), and takes the systematic errors out of every robot;
2. :class:`~ekfslam_edu.models.odometry_noise.ForwardHeading` on the windows of *all* the robots pooled
   (:mod:`ekfslam_edu.evaluation.odometry_fit`, windows of ``window`` seconds);
3. :class:`~ekfslam_edu.models.coloured_noise.ColouredRangeBearing` on the correlation of each landmark's
   errors over time, all robots pooled (:mod:`ekfslam_edu.evaluation.measurement_correlation`);
4. the gate-recovery rule :data:`RECOVERY` (fixed, not fitted: after ten refused re-observations in a row,
   of at least three landmarks, widen the pose by 0.2 m and 10°; on Dataset 6 it fires once in five robots).

:func:`leave_one_robot_out` fits on all robots but one and returns each held-out robot's fit, so a caller
can run the filter on robots it was not fitted on (docs/mrclam_noise_fit.md).
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.evaluation import odometry_fit
from ekfslam_edu.evaluation.measurement_correlation import fit_coloured, robot_lag_products
from ekfslam_edu.evaluation.mrclam_fit import fit_noise, measurement_interval
from ekfslam_edu.models.odometry_noise import FORWARD_HEADING_KEYS, GateRecovery

#: the odometry window [s] chosen by leave-one-robot-out on Dataset 6 (docs/mrclam_noise_fit.md)
WINDOW_S = 8.0
RECOVERY = GateRecovery(10, 0.2, math.radians(10.0), landmarks=3)
CALIBRATION_KEYS = ("latency_s", "speed_scale", "turn_scale", "range_offset", "range_scale", "bearing_offset",
                    "bearing_scale")


def _rule_robot(robots: dict) -> int:
    counts = {n: int(np.sum(rb.truth_valid(rb.meas_t))) for n, rb in robots.items()}
    return max(counts, key=lambda n: (counts[n], -n))


def fit_structured(robots: dict, window: float = WINDOW_S) -> dict:
    """The structured fit (module docstring) on ``robots`` ``{number: raw MrclamRobot}``; JSON-ready."""
    if not robots:
        raise ValueError("fit_structured: no robots")
    if any(rb.calibration is not None for rb in robots.values()):
        raise ValueError("fit_structured: pass raw robots (mrclam.load_robot), not calibrated ones")
    rule = _rule_robot(robots)
    base = fit_noise(robots[rule], window=measurement_interval(robots[rule]))
    cal = {k: base["recommended"][k] for k in CALIBRATION_KEYS}
    calibrated = {n: rb.calibrated(**cal) for n, rb in robots.items()}
    odo = odometry_fit.fit_forward_heading(odometry_fit.merge(odometry_fit.windows(rb, window)
                                                              for rb in calibrated.values()))
    coloured = fit_coloured([robot_lag_products(rb) for rb in calibrated.values()])
    recommended = dict(base["recommended"])
    recommended.update({k: odo[k] for k in FORWARD_HEADING_KEYS})
    recommended.update(coloured.to_mapping())
    recommended.update(recovery_rejections=RECOVERY.rejections, recovery_sigma_xy=RECOVERY.sigma_xy,
                       recovery_sigma_theta=RECOVERY.sigma_theta, recovery_landmarks=RECOVERY.landmarks,
                       filter="invariant")
    return {"recommended": recommended, "robots": sorted(robots), "calibration_robot": rule,
            "odometry": {**odo, "model": "forward_heading", "window_s": float(window)},
            "coloured": coloured.to_mapping(), "base": base}


def leave_one_robot_out(robots: dict, window: float = WINDOW_S) -> dict:
    """``{held-out number: fit_structured(the other robots)}``."""
    if len(robots) < 2:
        raise ValueError("leave_one_robot_out: needs at least two robots")
    return {n: fit_structured({m: rb for m, rb in robots.items() if m != n}, window) for n in robots}
