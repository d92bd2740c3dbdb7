"""Association replayed over a run and scored against the truth: what chapters 11-12 and ``bench`` measure.

:func:`replay` drives a filter with an associator over a run's events (:func:`ekfslam_edu.runs.loop.drive`)
and scores its decisions after the run (:func:`score_association`); :func:`sensor_limit` scores the same rule given the true pose and map (the sensor's
share of the errors); :func:`evaluate` adds the map and trajectory against the truth (as estimated and
after the rigid alignment of the map) and, given known association's result on the same run, the ratios.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.association.interface import Association
from ekfslam_edu.association.jcbb import JCBB
from ekfslam_edu.association.rules import KnownAssociation
from ekfslam_edu.evaluation import metrics
from ekfslam_edu.evaluation.association_eval import AssociationLog, sensor_scores
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.runs.loop import Trace, drive


def replay(slam: EKFSLAM, association: Association, events: Iterable) -> Trace:
    """Run ``slam`` with ``association`` over ``events`` (:mod:`ekfslam_edu.runs.events`), scoring every
    frame against the true ids: the loop's :class:`~ekfslam_edu.runs.loop.Trace` (``slam``, ``poses``,
    ``association_log``, ``frame_cost``)."""
    trace = drive(slam, events, association=association)
    trace.association_log = score_association(trace)
    return trace


def score_association(trace: Trace) -> AssociationLog | None:
    """The associator's decisions of ``trace`` scored against the true ids, after the run (``None``
    without an associator): :class:`~ekfslam_edu.evaluation.association_eval.AssociationLog`."""
    if trace.association is None:
        return None
    log = AssociationLog()
    for outcomes, true_ids, mapped_before in trace.frame_decisions:
        log.record(trace.slam, outcomes, true_ids, mapped_before)
    return log


def evaluate(slam: EKFSLAM, association: Association, events: Iterable, true_markers: dict,
             truth_poses: ArrayLike | None = None, truth_valid: ArrayLike | None = None,
             reference: dict | None = None) -> dict:
    """Replay ``events`` with ``association`` and score it.

    :meth:`AssociationLog.summary` (precision, recall, spurious and missed landmarks, landmark RMSE as
    estimated) plus ``landmark_rmse_aligned`` (after the rigid 2-D alignment of the representatives onto
    the truth: the map frame's gauge drifts on long runs), ``pose_rmse`` against ``truth_poses`` (one per
    recorded pose; ``truth_valid`` masks samples without trustworthy truth), and, given the ``reference``
    result of known association on the same run, ``landmark_rmse_ratio`` and
    ``landmark_rmse_aligned_ratio`` (this / known's). ``replay`` holds the loop's trace.
    """
    rp = replay(slam, association, events)
    s = rp.association_log.summary(rp.slam, true_markers)
    rep = s["representatives"]
    if len(rep) >= 2:
        est = np.array([rp.slam.landmarks[rep[t]] for t in rep])
        tru = np.array([np.asarray(true_markers[t], dtype=float) for t in rep])
        R, t = metrics.rigid_alignment_2d(est, tru)
        e = metrics.apply_alignment_2d(R, t, est) - tru
        s["landmark_rmse_aligned"] = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
    else:
        s["landmark_rmse_aligned"] = float("nan")
    s["pose_rmse"] = float("nan")
    if truth_poses is not None:
        truth_poses = np.asarray(truth_poses, dtype=float).reshape(-1, 3)
        if truth_poses.shape != rp.poses.shape:
            raise ValueError(f"truth_poses: {truth_poses.shape[0]} poses for {rp.poses.shape[0]} recorded ones")
        ok = np.ones(len(truth_poses), bool) if truth_valid is None else np.asarray(truth_valid, bool)
        s["pose_rmse"] = metrics.position_rmse(rp.poses[ok], truth_poses[ok])
    if reference is not None:
        s["landmark_rmse_ratio"] = s["landmark_rmse"] / reference["landmark_rmse"]
        s["landmark_rmse_aligned_ratio"] = s["landmark_rmse_aligned"] / reference["landmark_rmse_aligned"]
    nodes = [c[1] for c in rp.frame_cost] if isinstance(association, JCBB) else []   # hypotheses per frame
    s["jcbb_nodes_max"] = max(nodes) if nodes else 0
    s["replay"] = rp
    return s


def sensor_limit(trace: Trace, truth_at: Callable, true_markers: dict, measurement_cov: Callable) -> dict:
    """The associator of ``trace`` given the true pose (``truth_at(t)``) and map at every frame it saw:
    :func:`ekfslam_edu.evaluation.association_eval.sensor_scores` (empty for known ids);
    ``measurement_cov(r, φ)`` is ``Q`` (a filter's ``sensor.cov``, eq. 10 with floors)."""
    if trace.association is None or isinstance(trace.association, KnownAssociation):
        return {}
    frames = [(truth_at(t), obs, ids) for t, obs, ids in trace.frame_observations]
    return sensor_scores(trace.association, frames, true_markers, measurement_cov)
