"""An MR.CLAM robot (Leung et al., IJRR 2011) through the one loop: set-up, calibration, and the run.

- The filter starts at the **Vicon pose at the start of the span** (the first time where both odometry
  and Vicon exist) with zero covariance, so its map frame is the Vicon frame up to the drift the filter
  makes later. Dead reckoning starts there too.
- It consumes the robot's events **with the noise file's systematic errors taken out** (:func:`calibrate`:
  command latency and speed scale, range and bearing bias — fitted with the noise by ``fit-noise``,
  :mod:`ekfslam_edu.evaluation.mrclam_fit`), with the noise of ``data/mrclam6/noise.json`` by default and
  its χ² gate. Dead reckoning runs on the same corrected commands (so the SLAM / dead-reckoning ratio
  credits the filter, not the calibration). A robot is calibrated once.
- The summary (:mod:`ekfslam_edu.runs.report`) compares with Vicon as estimated and aligned, leaving out
  samples inside Vicon gaps longer than ``mrclam.TRUTH_GAP``, and adds ``dataset``, ``robot``,
  ``rejected_fraction``, ``dead_reckoning_rmse_aligned_m``, ``duration_s``, ``start_time_s``, ``dropped``,
  ``odometry_gaps`` and ``noise``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ekfslam_edu.association.interface import Association
from ekfslam_edu.association.rules import KnownAssociation
from ekfslam_edu.datasets import mrclam
from ekfslam_edu.evaluation import metrics
from ekfslam_edu.filter.build import make_filter
from ekfslam_edu.filter.spec import FILTER_KEYS, NOISE_KEYS, STRUCTURED_KEYS, FilterSpec
from ekfslam_edu.models.motion import dead_reckoning
from ekfslam_edu.runs.events import mrclam_events
from ekfslam_edu.runs.loop import drive
from ekfslam_edu.runs.replay import score_association, sensor_limit
from ekfslam_edu.runs.result import RunResult

__all__ = ["NOISE_KEYS", "CALIBRATION_DEFAULTS", "UNTUNED_NOISE", "load_noise", "calibrate", "run_mrclam"]

DEFAULT_NOISE_FILE = mrclam.DEFAULT_DATASET / "noise.json"
# the systematic errors fitted with the noise (MrclamRobot.calibrated); a file without them changes nothing
CALIBRATION_DEFAULTS = {"latency_s": 0.0, "speed_scale": 1.0, "turn_scale": 1.0, "range_offset": 0.0, "range_scale": 0.0,
                        "bearing_offset": 0.0, "bearing_scale": 0.0}
# the untuned reference: k = 0.5, constant σ_r = 0.15 m and σ_φ = 0.05 rad, no gate
UNTUNED_NOISE = {"k": 0.5, "k_r": 0.0, "k_phi": 0.0, "sigma_r_min": 0.15, "sigma_phi_min": 0.05,
                 "gate_probability": None}


def load_noise(path: str | Path | None = None, without_ids: bool = False) -> dict:
    """The recommended filter configuration (noise, gate, calibration, variant) from a ``noise.json``.

    ``without_ids``: for id-free association, the residual ``k`` (``consistency.k_residual``, fitted to the
    odometry's residuals) instead of the ``k`` fitted for consistency — the inflated ``k`` widens every
    gate, and JCBB then pairs worse (docs/honest_ekf_slam.md).
    """
    path = Path(DEFAULT_NOISE_FILE if path is None else path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: file is missing") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    rec = d.get("recommended") if isinstance(d, dict) else None
    if not isinstance(rec, dict):
        raise ValueError(f"{path}: missing object 'recommended' with keys {list(NOISE_KEYS)}")
    spec = FilterSpec.from_mapping(rec, f"{path}: recommended").to_mapping()     # the one parser of the filter's keys
    # k stays (the learner's filter and --untuned read it) even where forward/heading odometry replaces it
    out = {key: spec[key] if key in spec else float(rec[key]) for key in (*NOISE_KEYS, "gate_probability")}
    out.update({key: spec[key] for key in STRUCTURED_KEYS if key in spec})    # the structured models, if any
    for key, default in CALIBRATION_DEFAULTS.items():
        v = rec.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{path}: recommended {key!r} must be a finite number, got {v!r}")
        out[key] = float(v)
    out.update({key: spec[key] for key in FILTER_KEYS if rec.get(key) is not None and key in spec})   # the variant, its biases
    if without_ids:
        k = (d.get("consistency") or {}).get("k_residual")
        if k is not None:
            if isinstance(k, bool) or not isinstance(k, (int, float)) or not math.isfinite(k) or k <= 0:
                raise ValueError(f"{path}: consistency 'k_residual' must be a finite number > 0, got {k!r}")
            out["k"] = float(k)
    return out


def calibrate(robot: mrclam.MrclamRobot, noise: dict) -> mrclam.MrclamRobot:
    """``robot`` with the systematic errors of ``noise`` (missing keys: none) taken out
    (:meth:`MrclamRobot.calibrated`): what the filter consumes.

    A robot already calibrated with exactly these errors is returned as it is; with other ones,
    ``ValueError`` (the errors would be taken out twice).
    """
    wanted = {k: float(noise.get(k, d)) for k, d in CALIBRATION_DEFAULTS.items()}
    if robot.calibration is not None:
        if robot.calibration == wanted:
            return robot
        raise ValueError(f"{robot.name}: already calibrated with {robot.calibration}, not with the noise's "
                         f"{wanted}; pass the raw robot (mrclam.load_robot)")
    return robot.calibrated(**wanted)


def _aligned_position_rmse(est, truth) -> float:
    """Position RMSE after the rigid 2-D transform that best maps ``est`` onto ``truth`` itself."""
    R, t = metrics.rigid_alignment_2d(est[:, :2], truth[:, :2])
    return metrics.position_rmse(metrics.apply_alignment_2d(R, t, est[:, :2]), truth[:, :2])


def run_mrclam(robot: mrclam.MrclamRobot, noise: dict | None = None, stream: Any = None, progress: bool = False,
               association: Association | None = None) -> RunResult:
    """EKF-SLAM over one MR.CLAM robot; returns a :class:`~ekfslam_edu.runs.result.RunResult`.

    ``noise``: ``k, k_r, k_phi, sigma_r_min, sigma_phi_min``, ``gate_probability`` (``None``: no gate) and
    the calibration keys; default :func:`load_noise`. ``stream``: default ``calibrate(robot, noise).events()``
    (the whole span); pass ``calibrate(robot, noise).events(...).subsample(n)`` for a quick run (a stream
    is used as given). ``association``: per-frame association (the measurements at one time form a frame)
    scored against the barcodes' ids; nn and jcbb gate inside the associator, so the filter has no gate.
    """
    noise = dict(load_noise() if noise is None else noise)
    spec = FilterSpec.from_mapping(noise, "noise")
    stream = calibrate(robot, noise).events() if stream is None else stream
    start = robot.truth_at(stream.t[0])
    own_gate = association is None or isinstance(association, KnownAssociation)
    slam = make_filter(spec, pose=start, wheelbase=robot.wheelbase,
                       gate_probability=spec.gate_probability if own_gate else None)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=stream.t.size, desc=f"ekf-slam {robot.name}", unit="step", mininterval=0.5)
    try:
        trace = drive(slam, mrclam_events(stream), association=association, bar=bar)
    finally:
        if bar is not None:
            bar.close()
    dr = dead_reckoning(start, stream.ds_l, stream.ds_r, robot.wheelbase)
    truth, ok = robot.truth_at(stream.t), robot.truth_valid(stream.t)
    re_obs = [u for _, u in trace.updates if not u.new_landmark]
    rejected = sum(1 for u in re_obs if not u.accepted)
    t = np.asarray(stream.t, dtype=float)
    sensor = sensor_limit(trace, robot.truth_at, robot.landmarks, slam.sensor.cov)
    head = {"dataset": robot.folder.name, "robot": robot.robot}
    tail = {"rejected_fraction": rejected / len(re_obs) if re_obs else 0.0,
            "dead_reckoning_rmse_aligned_m": _aligned_position_rmse(dr[ok], truth[ok]),
            "duration_s": float(t[-1] - t[0]),
            "start_time_s": float(t[0]),          # seconds after the first Vicon sample
            "dropped": dict(robot.dropped), "odometry_gaps": robot.odometry_gaps, "noise": dict(noise)}
    return RunResult(name=robot.name, source=f"MR.CLAM {robot.folder.name} robot {robot.robot}, "
                                             f"{t[-1] - t[0]:.0f} s of commanded odometry",
                     t=t, poses=trace.poses, pose_covs=trace.pose_covs, dead_reckoning=dr, truth=truth,
                     truth_ok=ok, true_landmarks=robot.landmarks, slam=slam, updates=trace.updates,
                     frame_t=np.asarray(trace.frame_t, dtype=float), refused=trace.dropped, seconds=trace.seconds,
                     association=association, association_log=score_association(trace), sensor_scores=sensor,
                     extra={"head": head, "tail": tail}, robot=robot, stream=stream, noise=noise)
