"""The one loop that drives a filter over a run's events (:mod:`ekfslam_edu.runs.events`).

Every run — the room from frames or observations, an MR.CLAM robot, an association replay, a run with
misread ids — goes through :func:`drive`: ``PREDICT`` calls ``slam.predict`` (eq. 5-8), ``FRAME`` hands
the frame's observations to the filter (known ids: ``slam.update`` each, eq. 14-20) or to an associator
(which decides and updates; its decisions are recorded with the true ids and scored after the run,
:func:`ekfslam_edu.runs.replay.score_association`), and ``POSE`` records the pose. An
observation the filter refuses for a reason in the data (:class:`~ekfslam_edu.filter.results.ObservationRefused`:
a range ≤ 0, an unusable bearing, a new landmark too close) is dropped and counted in ``trace.dropped``.
Chapter 07's Monte Carlo keeps its own model-only loop (:mod:`ekfslam_edu.evaluation.monte_carlo`): it
lives below this layer and reads as Table 10.1 over arrays, with no frames, association or timing.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ekfslam_edu.association.interface import Association
from ekfslam_edu.association.rules import KnownAssociation
from ekfslam_edu.filter.results import ObservationRefused
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.runs.events import FRAME, POSE, PREDICT


@dataclass
class Trace:
    """What :func:`drive` recorded (one entry per ``POSE`` event, per ``FRAME`` event, per update)."""

    slam: object
    pose_t: np.ndarray                 # (N,) times of the recorded poses
    poses: np.ndarray                  # (N, 3) filtered pose at each POSE event
    pose_covs: np.ndarray              # (N, 3, 3)
    updates: list = field(default_factory=list)              # [(t, UpdateResult)] in order
    frame_t: list = field(default_factory=list)              # time of each FRAME event
    frame_means: list = field(default_factory=list)          # state mean after each frame (record_frames)
    frame_landmark_ids: list = field(default_factory=list)   # ids in state order after each frame (record_frames)
    frame_covs: list = field(default_factory=list)           # state covariance after each frame (record_covariances)
    frame_cost: list = field(default_factory=list)           # (observations, JCBB hypotheses or 0, seconds) per frame
    frame_observations: list = field(default_factory=list)   # (t, observations, true_ids) per frame (with an associator)
    frame_decisions: list = field(default_factory=list)      # (outcomes, true_ids, ids mapped before) per such frame
    association: object = None
    association_log: Any = None                 # the decisions scored after the run (replay.score_association)
    dropped: dict = field(default_factory=dict)              # observations the filter refused, by reason
    seconds: float = 0.0


def drive(slam: EKFSLAM, events: Iterable, association: Association | None = None, record_frames: bool = False,
          record_covariances: bool = False, on_frame: Callable | None = None, bar: Any = None) -> Trace:
    """Drive ``slam`` over ``events``; return the :class:`Trace`.

    ``association``: ``None`` updates the landmark of each observation's id; an
    :class:`~ekfslam_edu.association.rules.Association` decides per frame (its decisions and the true ids
    are kept in ``trace.frame_decisions``, for scoring after the run), and at the end its still-provisional
    landmarks leave the map.
    ``on_frame(observations, true_ids, outcomes)`` sees every frame's decisions (with an associator).
    ``bar``: a tqdm bar advanced once per recorded pose.
    """
    t_start = time.perf_counter()
    if association is not None:
        association.reset()
    pose_t, updates = [], []
    steps = _Steps(slam, bar)
    tr = Trace(slam=slam, pose_t=np.empty(0), poses=np.empty((0, 3)), pose_covs=np.empty((0, 3, 3)),
               association=association)
    for ev in events:
        kind = ev[0]
        if kind == PREDICT:
            steps.predict(ev)
        elif kind == POSE:
            pose_t.append(ev[1])
            steps.pose()
        elif kind == FRAME:
            steps.flush()
            obs, true_ids, t = ev[1], ev[2], ev[3]
            tr.frame_t.append(t)
            if association is None:
                for o in obs:
                    try:
                        updates.append((t, slam.update(o[0], o[1], o[2])))
                    except ObservationRefused as exc:            # the filter is unchanged: drop and count
                        tr.dropped[exc.reason] = tr.dropped.get(exc.reason, 0) + 1
            else:
                # without ids any observation may found a landmark: screen it as a new one; with ids only
                # an unmapped id founds one
                mapped = set(slam.landmark_ids) if isinstance(association, KnownAssociation) else set()
                keep = [slam.refusal(float(o[1]), float(o[2]), new=o[0] not in mapped) for o in obs]
                for refused in keep:
                    if refused is not None:
                        tr.dropped[refused[0]] = tr.dropped.get(refused[0], 0) + 1
                true_ids = [i for i, refused in zip(true_ids, keep, strict=True) if refused is None]
                obs = [o for o, refused in zip(obs, keep, strict=True) if refused is None]
                tr.frame_observations.append((t, obs, true_ids))
                before = slam.landmark_ids
                t0 = time.perf_counter()
                outcomes = association.process(slam, obs)
                if obs:
                    tr.frame_cost.append((len(obs), getattr(association, "last_nodes", 0),
                                          time.perf_counter() - t0))
                tr.frame_decisions.append((outcomes, true_ids, before))
                updates.extend((t, o.result) for o in outcomes if o.result is not None)
                if on_frame is not None:
                    on_frame(obs, true_ids, outcomes)
            if record_frames:
                tr.frame_means.append(slam.mean)
                tr.frame_landmark_ids.append(slam.landmark_ids)
            if record_covariances:
                tr.frame_covs.append(slam.cov)
        else:
            raise ValueError(f"events: unknown event kind {kind!r}")
    steps.flush()
    if association is not None:
        association.finish(slam)          # landmarks still provisional never made it into the map
    tr.poses, tr.pose_covs = steps.recorded()
    if bar is not None:
        bar.update(len(tr.poses) - bar.n)
    tr.pose_t = np.asarray(pose_t, dtype=float)
    tr.updates = updates
    tr.seconds = time.perf_counter() - t_start
    return tr


class _Steps:
    """The predictions and pose records between two frames, handed to the filter as one run of steps
    (``predict_steps``: the same bits as ``predict`` after ``predict``, without a Python call per view); a filter
    without it (a learner's own) predicts and is read step by step, as the events say."""

    def __init__(self, slam: Any, bar: Any):
        self.slam, self.bar, self.batched = slam, bar, callable(getattr(slam, "predict_steps", None))
        self.ds_l, self.ds_r, self.dt, self.marks = [], [], None, []   # marks: steps done when each pose is recorded
        self.poses, self.covs, self.n_recorded = [], [], 0

    def predict(self, ev: tuple) -> None:
        if not self.batched:
            self.slam.predict(*ev[1:])
            return
        dt = ev[3] if len(ev) > 3 else None
        if self.ds_l and (dt is None) != (self.dt is None):   # a run of steps is all with dt or all without
            self.flush()
        if not self.ds_l:
            self.dt = None if dt is None else []
        self.ds_l.append(ev[1])
        self.ds_r.append(ev[2])
        if dt is not None:
            self.dt.append(dt)

    def pose(self) -> None:
        if not self.batched:
            self.poses.append(np.asarray(self.slam.pose, dtype=float).reshape(1, 3))
            self.covs.append(np.asarray(self.slam.pose_cov, dtype=float).reshape(1, 3, 3))
            self._advance(1)
        else:
            self.marks.append(len(self.ds_l))

    def flush(self) -> None:
        if not self.batched or not (self.marks or self.ds_l):
            return
        if self.ds_l:
            poses, covs = self.slam.predict_steps(self.ds_l, self.ds_r, self.dt)
        else:
            poses, covs = self.slam.pose[None], self.slam.pose_cov[None]
        self.poses.append(poses[self.marks])
        self.covs.append(covs[self.marks])
        self._advance(len(self.marks))
        self.ds_l, self.ds_r, self.dt, self.marks = [], [], None, []

    def _advance(self, n: int) -> None:
        before, self.n_recorded = self.n_recorded, self.n_recorded + n
        if self.bar is not None and self.n_recorded // 500 > before // 500:
            self.bar.update(500 * (self.n_recorded // 500 - before // 500))

    def recorded(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.poses:
            return np.empty((0, 3)), np.empty((0, 3, 3))
        return np.concatenate(self.poses).astype(float), np.concatenate(self.covs).astype(float)

