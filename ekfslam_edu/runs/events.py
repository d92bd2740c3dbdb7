"""A run as a time-ordered stream of events, whatever the data source.

Every source — a recorded room run (from its frames or its observations), an MR.CLAM robot, a run with
misread ids — becomes the same three kinds of event, which :func:`ekfslam_edu.runs.loop.drive` consumes:

- ``(PREDICT, ds_l, ds_r[, dt])``: one odometry interval (wheel displacements in metres, eq. 1; MR.CLAM's
  also its duration ``dt`` in seconds, for noise models in time);
- ``(FRAME, observations, true_ids, t)``: the observations ``[(id, r, φ), …]`` of one camera frame (or
  of one MR.CLAM measurement time) at time ``t``, with the ids the truth gives them;
- ``(POSE, t)``: the pose is recorded here (after each odometry sample and the frames it reached).

Synchronisation: a frame taken at ``t_f`` is used right after the last odometry sample with ``t ≤ t_f``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from ekfslam_edu.datasets.mrclam import EventStream

PREDICT, FRAME, POSE = "predict", "frame", "pose"


# ``run`` is a datasets.room.Run, typed Any: importing it would bring OpenCV into every run's loop
def room_events(run: Any, observations_for_frame: Callable[[int], list] | None = None,
                true_ids_for_frame: Callable[[int], list] | None = None) -> Iterator[tuple]:
    """The events of a recorded room run (:class:`ekfslam_edu.datasets.room.Run`).

    ``observations_for_frame(k)`` gives frame ``k``'s observations (default ``run.observations.for_frame``;
    the front end, or misread ids, go here) and is called for ``k = 0, 1, …`` in order, each time before
    ``true_ids_for_frame(k)``, the ground-truth ids (default: the ids of ``run.observations``).
    """
    get_obs = observations_for_frame or run.observations.for_frame
    get_true = true_ids_for_frame or (lambda k: [o.marker_id for o in run.observations.for_frame(k)])
    ds_l, ds_r = run.wheel_displacements()
    enc_t = np.asarray(run.encoder_t, dtype=float)
    frame_t = np.asarray(run.frame_t, dtype=float)
    k = 0
    for i in range(enc_t.size):
        if i > 0:
            yield PREDICT, ds_l[i - 1], ds_r[i - 1]
        t_next = enc_t[i + 1] if i + 1 < enc_t.size else math.inf
        while k < frame_t.size and frame_t[k] < t_next - 1e-9:     # the prediction has reached the frame's time
            obs = list(get_obs(k))
            yield FRAME, obs, list(get_true(k)), float(frame_t[k])
            k += 1
        yield POSE, float(enc_t[i])


def mrclam_events(stream: EventStream, subjects: Iterable[int] | None = None) -> Iterator[tuple]:
    """The events of an MR.CLAM robot's :class:`ekfslam_edu.datasets.mrclam.EventStream`.

    Grid step ``i`` predicts, the measurements at one grid time form one frame, and the pose is recorded
    after every grid time. ``subjects`` replaces the ids handed to the filter (e.g. misread ones); the
    true ids are always ``stream.obs_subject``.
    """
    true = np.asarray(stream.obs_subject).tolist()
    given = true if subjects is None else [int(s) for s in subjects]
    rr, ph = np.asarray(stream.obs_r).tolist(), np.asarray(stream.obs_phi).tolist()
    obs_step = np.asarray(stream.obs_step)
    ds_l, ds_r = np.asarray(stream.ds_l).tolist(), np.asarray(stream.ds_r).tolist()
    t = np.asarray(stream.t, dtype=float).tolist()
    j, n_obs = 0, obs_step.size
    for i in range(len(t)):
        if i > 0:
            yield PREDICT, ds_l[i - 1], ds_r[i - 1], t[i] - t[i - 1]
        if j < n_obs and obs_step[j] == i:
            k = j
            while j < n_obs and obs_step[j] == i:
                j += 1
            yield FRAME, [(given[m], rr[m], ph[m]) for m in range(k, j)], true[k:j], t[i]
        yield POSE, t[i]
