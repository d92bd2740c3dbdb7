"""The smoothers as estimators of a run: the filter's own run, re-solved as a factor graph.

:func:`smooth` takes the filter's :class:`~ekfslam_edu.runs.result.RunResult` and the run's events and
solves the same data in batch or with iSAM2 (:mod:`ekfslam_edu.smoothing.solve`): the same start (the true
start pose, zero covariance), the same odometry and the filter's own noise models and only the observations the
filter used (its gate's and refusals' decisions hold for the graph too, so both see the same data).
Batch starts at the filter's poses (from dead reckoning alone Levenberg–Marquardt stalls in a local minimum
on the room run); iSAM2 starts every new pose from its own last estimate. :func:`as_run_result` returns the
smoother's estimate as a ``RunResult``, so ``run`` prints, writes and exports it as it does the filter's.
A room run's filter may carry a range-offset state (``pipeline.ROOM_FILTER``); the graph has none.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ekfslam_edu.smoothing import solve
from ekfslam_edu.smoothing.graph import GraphData, graph_data

#: the estimators ``run --estimator`` offers (``ekf`` is the filter itself)
ESTIMATORS = ("ekf", "batch", "isam2")


def accepted_observations(result) -> dict:
    """``{t: [(id, r, φ), …]}``: the observations the filter used (new landmarks and accepted updates)."""
    out = {}
    for t, u in result.updates:
        if u.accepted:
            out.setdefault(float(t), []).append((int(u.marker_id), float(u.z[0]), float(u.z[1])))
    return out


def run_graph_data(result, events) -> GraphData:
    """The keyframes of the filter's run ``result`` (its ``events`` replayed: ``runs.events``)."""
    return graph_data(events, result.truth[0], result.slam.wheelbase, result.slam,     # the filter's typed models
                      observations=accepted_observations(result))


def filter_keyframe_poses(result, data: GraphData) -> np.ndarray:
    """The filter's pose at each keyframe (its last recorded pose at or before the keyframe's time)."""
    i = np.searchsorted(np.asarray(result.t, dtype=float), np.asarray(data.key_t, dtype=float), side="right") - 1
    return np.asarray(result.poses)[np.clip(i, 0, len(result.t) - 1)]


def smooth(result, events, method: str, data: GraphData | None = None) -> solve.Smoothed:
    """The run's data solved by ``method`` (``"batch"`` or ``"isam2"``); ``data`` if already built."""
    if method not in ("batch", "isam2"):
        raise ValueError(f"method must be 'batch' or 'isam2', got {method!r}")
    data = run_graph_data(result, events) if data is None else data
    if method == "batch":
        return solve.batch(data, initial_poses=filter_keyframe_poses(result, data))
    return solve.isam2(data)


def as_run_result(result, smoothed: solve.Smoothed):
    """The filter's ``result`` with the smoother's trajectory, covariances and map in its place.

    The updates keep their decisions (what was used, what the gate rejected) but no NIS: a smoother has no
    innovation, so the summary's NIS numbers are ``null``. ``seconds`` is the smoother's own time (the
    filter's run it started from is not counted).
    """
    if smoothed.t is None or len(smoothed.t) != len(result.t) or not np.allclose(smoothed.t, result.t):
        raise ValueError("smoothed: its samples are not the filter run's (built from other events?)")
    updates = [(t, dataclasses.replace(u, z_hat=None, innovation=None, S=None, nis=None)) for t, u in result.updates]
    return dataclasses.replace(result, source=f"{result.source}; {smoothed.method} smoother (GTSAM)",
                               poses=smoothed.poses, pose_covs=smoothed.pose_covs, slam=smoothed, updates=updates,
                               frame_means=[], frame_landmark_ids=[], frame_covs=[], seconds=smoothed.seconds,
                               extra={**result.extra, "estimator": smoothed.method})
