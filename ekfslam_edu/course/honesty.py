"""Chapter 09's studies: the filter's remedies on the bundled MR.CLAM robots, over a short span, cached.

Every run uses the first :data:`SPAN_S` seconds of a robot (the chapter must run in seconds) with the
calibration of ``data/mrclam6/noise.json``; results are cached per (robot, configuration) for the
kernel's life, so a configuration is run once however many cells read it. The full-length numbers on
all five robots of Dataset 6 are in ``docs/honest_ekf_slam.md``.
"""

from __future__ import annotations

import functools
import json

import numpy as np

from ekfslam_edu.datasets import mrclam
from ekfslam_edu.evaluation import metrics
from ekfslam_edu.filter.spec import STRUCTURED_KEYS
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.runs import mrclam_run, report

SPAN_S = 300.0
FIT_ROBOT, TEST_ROBOT = 3, 1
GRADED_ROBOTS = (1, 2, 4, 5)      # the robots a noise fitted on robot 3 is graded on
#: issue 18's consistency targets: the medians of the pose and landmark NEES means inside these bands, and
#: at least this share of the true landmarks inside their 3σ ellipses on every robot
POSE_NEES_BAND, LANDMARK_NEES_BAND, MIN_COVERAGE = (1.5, 10.0), (0.7, 6.0), 0.5
#: range offset [m], range scale, bearing offset [rad], bearing scale: the RMS spread of the per-robot
#: biases of Dataset 6's other robots around robot 3's calibration (docs/honest_ekf_slam.md)
BIAS_PRIOR_STD = [0.032, 0.020, 0.011, 0.024]


def shipped() -> dict:
    """``run``'s default configuration for MR.CLAM (``data/mrclam6/noise.json``)."""
    return mrclam_run.load_noise()


def wheel_model(noise: dict) -> dict:
    """``noise`` with the article's wheel model (``k``) and white measurement noise: the structured models'
    keys (forward/heading odometry, coloured noise, gate recovery) left out."""
    return {k: v for k, v in noise.items() if k not in STRUCTURED_KEYS}


def residual() -> dict:
    """The residual fit alone (``k`` from 0.24 s windows) with the standard EKF: the chapter's starting point."""
    k = json.loads(mrclam_run.DEFAULT_NOISE_FILE.read_text())["consistency"]["k_residual"]
    return dict(wheel_model(shipped()), k=float(k), filter="ekf")


#: the remedies, each a change of :func:`residual`
REMEDIES = {
    "EKF (residual fit)": {},
    "FEJ": {"filter": "fej"},
    "invariant": {"filter": "invariant"},
    "invariant + bias states": {"filter": "invariant", "bias": "estimate", "bias_prior_std": BIAS_PRIOR_STD},
    "invariant, k fitted for consistency": "wheels",
    "structured models (run's default)": "shipped",
}


def remedy(name: str) -> dict:
    change = REMEDIES[name]
    if change == "shipped":
        return shipped()
    return wheel_model(shipped()) if change == "wheels" else dict(residual(), **change)


@functools.cache
def robot(n: int) -> mrclam.MrclamRobot:
    """Bundled robot ``n``, calibrated as ``noise.json`` says (the same for every remedy)."""
    return mrclam_run.calibrate(mrclam.load_robot(mrclam.DEFAULT_DATASET, n), shipped())


def _key(noise: dict):
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in noise.items()))


def run(n: int, noise: dict) -> dict:
    """The summary of the filter ``noise`` asks for on robot ``n`` over :data:`SPAN_S`, with its traces."""
    return _run(n, _key(noise))


@functools.cache
def _run(n: int, key) -> dict:
    rb = robot(n)
    a = rb.span[0]
    res = mrclam_run.run_mrclam(rb, noise=dict(key), stream=rb.events(a, a + SPAN_S))
    s = report.summarize(res)
    ok = res.truth_ok
    err = metrics.pose_error(res.poses[ok], res.truth[ok])
    eig = np.linalg.eigvalsh(res.pose_covs[ok])
    usable = eig[:, 0] > 1e-9 * eig[:, -1]              # the summary's rule: well-conditioned samples only
    s["trace"] = {"t": res.t[ok] - a, "heading_error": wrap_angle(err[:, 2]),
                  "heading_std": np.sqrt(res.pose_covs[ok, 2, 2]), "nees_t": (res.t[ok] - a)[usable],
                  "pose_nees": metrics.nees(err[usable], res.pose_covs[ok][usable]),
                  "nis_t": np.array([t for t, u in res.updates if u.nis is not None and u.accepted]) - a,
                  "nis": np.array([u.nis for _, u in res.updates if u.nis is not None and u.accepted])}
    s["heading_in_3sigma"] = float(np.mean(np.abs(s["trace"]["heading_error"]) <= 3 * s["trace"]["heading_std"]))
    s["pose_over_dr"] = s["pose_rmse_aligned_m"] / s["dead_reckoning_rmse_m"]
    return s


def remedy_rows(robots=(FIT_ROBOT, TEST_ROBOT), names=None) -> list[dict]:
    """One row per (remedy, robot): consistency and accuracy."""
    rows = []
    for name in names or REMEDIES:
        for n in robots:
            s = run(n, remedy(name))
            rows.append({"remedy": name, "robot": n, **{k: s[k] for k in (
                "landmark_fraction_in_3sigma", "landmark_nees_mean", "pose_nees_mean", "nis_mean",
                "heading_in_3sigma", "landmark_rmse_aligned_m", "pose_rmse_aligned_m", "pose_over_dr")}})
    return rows


def format_rows(rows) -> str:
    lines = [f"{'remedy':52s} robot  in 3σ  lm NEES  pose NEES   NIS  θ in 3σ  lm RMSE  pose RMSE  pose/DR"]
    for r in rows:
        lines.append(f"{r['remedy']:52s} {r['robot']:5d}  {100 * r['landmark_fraction_in_3sigma']:4.0f}%  "
                     f"{r['landmark_nees_mean']:7.1f}  {r['pose_nees_mean']:9.1f}  {r['nis_mean']:4.2f}  "
                     f"{100 * r['heading_in_3sigma']:6.0f}%  {r['landmark_rmse_aligned_m']:6.3f} m  "
                     f"{r['pose_rmse_aligned_m']:7.3f} m  {r['pose_over_dr']:7.2f}")
    return "\n".join(lines)


def pose_nees_at(n: int = FIT_ROBOT):
    """``k ↦`` the pose NEES mean of the invariant filter with odometry noise ``k`` on robot ``n``."""
    return lambda k: run(n, dict(residual(), filter="invariant", k=float(k)))["pose_nees_mean"]


def grade(k: float, robots=GRADED_ROBOTS) -> dict:
    """The consistency of the invariant filter with odometry noise ``k`` on ``robots``, against the targets.

    Returns ``{"robots": {n: (pose NEES, landmark NEES, share inside 3σ)}, "pose_nees", "landmark_nees"``
    (the medians), ``"min_coverage", "verdict"}``: ``"consistent"``, ``"overconfident"`` or ``"inflated"``.
    """
    per = {}
    for n in robots:
        s = run(n, dict(residual(), filter="invariant", k=float(k)))
        per[n] = (s["pose_nees_mean"], s["landmark_nees_mean"], s["landmark_fraction_in_3sigma"])
    p, m = float(np.median([v[0] for v in per.values()])), float(np.median([v[1] for v in per.values()]))
    c = min(v[2] for v in per.values())
    if p > POSE_NEES_BAND[1] or m > LANDMARK_NEES_BAND[1] or c < MIN_COVERAGE:
        verdict = "overconfident"
    elif p < POSE_NEES_BAND[0] or m < LANDMARK_NEES_BAND[0]:
        verdict = "inflated"
    else:
        verdict = "consistent"
    return {"robots": per, "pose_nees": p, "landmark_nees": m, "min_coverage": c, "verdict": verdict}
