"""How good is the front end? Its observations against a run's ground truth.

:func:`observation_errors` (measured − true ``(r, φ)`` of every accepted detection), :func:`detection_report`
(detection rate against true range for markers wholly in frame, error statistics, false positives) and
:func:`format_report`. This is evaluation: it sits above :mod:`ekfslam_edu.datasets.room` (it takes a loaded
:class:`~ekfslam_edu.datasets.room.Run`) and the front end :mod:`ekfslam_edu.vision.aruco`.
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.vision.aruco import MarkerFrontEnd
from ekfslam_edu.vision.camera import markers_in_view_batch
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.evaluation.noise_fit import ObservationErrors, errors_against_truth, true_observation

__all__ = ["ObservationErrors", "detection_report", "format_report", "observation_errors", "true_observation"]


def _frame_poses(run) -> np.ndarray:
    """Ground-truth pose at each frame time (interpolated; heading unwrapped first)."""
    th = np.unwrap(run.truth_poses[:, 2])
    x = np.interp(run.frame_t, run.truth_t, run.truth_poses[:, 0])
    y = np.interp(run.frame_t, run.truth_t, run.truth_poses[:, 1])
    return np.column_stack([x, y, wrap_angle(np.interp(run.frame_t, run.truth_t, th))])


def _frame_list(run, frames):
    return list(range(run.n_frames)) if frames is None else [int(i) for i in frames]


def observation_errors(run, front_end=None, frames=None, observations=None) -> ObservationErrors:
    """Run the front end on ``frames`` (default all) and compare every accepted observation with truth.

    ``observations`` may be given as ``{frame_index: [Observation, ...]}`` to skip the image work.
    """
    fe = front_end or MarkerFrontEnd.from_run(run)
    poses = _frame_poses(run)
    frames = _frame_list(run, frames)
    obs = {i: (observations[i] if observations is not None else fe.process(run.frame(i))) for i in frames}
    return errors_against_truth(poses, run.markers, obs)


def detection_report(run, front_end=None, frames=None, bins=(0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0),
                     within: float = 1.5) -> dict:
    """Detection rate against true range, for markers wholly inside the frame, and the error statistics.

    A marker counts as *wholly in frame* when the circle circumscribing its black square projects inside
    the image (so the test is independent of the marker's yaw). *Detected* means the front end returned an
    accepted observation of that id in that frame.

    Returns a dict with ``bins`` (edges, m), ``in_view`` and ``detected`` counts per bin, ``rate`` per bin,
    ``rate_within`` (all in-view markers with range ≤ ``within``), and for accepted observations with true
    range ≤ ``within`` and overall: median and 95th percentile of |range error| (m) and |bearing error| (rad),
    plus ``false_positives`` (accepted ids not in the map or not in view at all) and ``errors``
    (the :class:`ObservationErrors`).
    """
    fe = front_end or MarkerFrontEnd.from_run(run)
    poses = _frame_poses(run)
    edges = np.asarray(bins, dtype=float)
    in_view = np.zeros(edges.size - 1, dtype=int)
    detected = np.zeros(edges.size - 1, dtype=int)
    n_within = hit_within = 0
    obs_by_frame = {}
    false_pos = 0
    frame_list = _frame_list(run, frames)
    views = markers_in_view_batch(fe.camera, poses[frame_list], run.markers, 0.5 * fe.marker_length)
    for i, view in zip(frame_list, views, strict=True):
        obs = fe.process(run.frame(i))
        obs_by_frame[i] = obs
        got = {o.marker_id for o in obs}
        false_pos += len(got - set(run.markers))
        for mid, rng in view:
            b = np.searchsorted(edges, rng, side="right") - 1
            if 0 <= b < in_view.size:
                in_view[b] += 1
                detected[b] += mid in got
            if rng <= within:
                n_within += 1
                hit_within += mid in got
    err = observation_errors(run, fe, list(obs_by_frame), observations=obs_by_frame)
    near = err.r_true <= within

    def stats(mask):
        if not np.any(mask):
            return {"n": 0, "range_median": float("nan"), "range_p95": float("nan"),
                    "bearing_median": float("nan"), "bearing_p95": float("nan")}
        re, be = np.abs(err.range_error[mask]), np.abs(err.bearing_error[mask])
        return {"n": int(mask.sum()), "range_median": float(np.median(re)), "range_p95": float(np.percentile(re, 95)),
                "bearing_median": float(np.median(be)), "bearing_p95": float(np.percentile(be, 95))}

    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(in_view > 0, detected / np.maximum(in_view, 1), np.nan)
    return {"bins": edges.tolist(), "in_view": in_view.tolist(), "detected": detected.tolist(),
            "rate": rate.tolist(), "rate_within": hit_within / n_within if n_within else float("nan"),
            "within": within, "near": stats(near), "all": stats(np.ones_like(near, dtype=bool)),
            "false_positives": int(false_pos), "errors": err}


def format_report(rep: dict) -> str:
    """A short text table of :func:`detection_report`'s result."""
    lines = ["range bin [m]   in view  detected  rate"]
    e = rep["bins"]
    for k in range(len(rep["in_view"])):
        rate = rep["rate"][k]
        lines.append(f"{e[k]:.1f}-{e[k + 1]:.1f}        {rep['in_view'][k]:7d}  {rep['detected'][k]:8d}  "
                     + ("  -  " if not np.isfinite(rate) else f"{100 * rate:5.1f}%"))
    lines.append(f"wholly in frame within {rep['within']} m: {100 * rep['rate_within']:.1f}% detected")
    for key, label in (("near", f"r <= {rep['within']} m"), ("all", "all ranges")):
        s = rep[key]
        lines.append(f"{label}: n={s['n']}, |range err| median {100 * s['range_median']:.2f} cm, "
                     f"p95 {100 * s['range_p95']:.2f} cm; |bearing err| median {math.degrees(s['bearing_median']):.4f} deg, "
                     f"p95 {math.degrees(s['bearing_p95']):.4f} deg")
    lines.append(f"false positives: {rep['false_positives']}")
    return "\n".join(lines)


