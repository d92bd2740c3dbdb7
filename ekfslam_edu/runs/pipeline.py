"""The room run: a recorded run → (ArUco front end) → EKF-SLAM, through the one loop.

:func:`run_slam` turns a :class:`ekfslam_edu.datasets.room.Run` into events
(:func:`~ekfslam_edu.runs.events.room_events`: each encoder sample predicts, a frame taken at ``t_f`` is
used right after the last encoder sample with ``t ≤ t_f``), drives the filter over them
(:func:`~ekfslam_edu.runs.loop.drive`) and returns a :class:`~ekfslam_edu.runs.result.RunResult`. The
observations come from the frames (:mod:`ekfslam_edu.runs.frames`) or the precomputed
``observations.csv``. The filter starts at the ground-truth start pose with zero covariance (the map
frame *is* the start pose) and uses the run's filter spec (``run.spec``, parsed from ``robot.json``),
built by :func:`ekfslam_edu.filter.build.make_filter`. :mod:`ekfslam_edu.runs.report` summarises and draws it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ekfslam_edu.association.interface import Association
from ekfslam_edu.datasets.room import Run

from ekfslam_edu.filter.build import make_filter
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.spec import SPEC_KEYS, FilterSpec
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.motion import dead_reckoning
from ekfslam_edu.runs.events import room_events
from ekfslam_edu.runs.frames import frame_observations
from ekfslam_edu.runs.loop import drive
from ekfslam_edu.runs.replay import score_association, sensor_limit
from ekfslam_edu.runs.result import RunResult
from ekfslam_edu.vision.aruco import MarkerFrontEnd


def room_filter(run: Run, filter_kwargs: dict | None = None) -> EKFSLAM:
    """The filter a room run starts with, at the true start pose: ``run.spec`` with the spec's keys of
    ``filter_kwargs`` changed (``filter``, ``bias``, ``gate_probability``, ``k``, …); its other keys
    (``joseph=…``) are the filter's options."""
    kw = dict(filter_kwargs or {})
    changes = {k: kw.pop(k) for k in list(kw) if k in SPEC_KEYS}
    spec = getattr(run, "spec", None) or FilterSpec.from_mapping(run.noise, "run.noise")   # a stand-in run: its noise
    spec = spec.replaced(changes, "filter_kwargs") if changes else spec
    return make_filter(spec, pose=np.array(run.truth_poses[0], dtype=float), wheelbase=run.wheelbase, **kw)


#: The filter ``run`` uses on a room run (the course's chapters use the textbook EKF, run_slam's default):
#: the right-invariant EKF with a range-offset state estimated online (prior σ 1 cm), which takes out the
#: mount's range bias — landmark NEES 5.65 → 1.64 and 87.5 → 100 % of markers inside 3σ on the bundled run,
#: landmark RMSE 0.85 → 0.79 cm (docs/honest_ekf_slam.md).
ROOM_FILTER = {"filter": "invariant", "bias": "estimate", "bias_prior_std": [0.01, 0.0, 0.0, 0.0]}


def truth_at(run: Run) -> Callable[[float], np.ndarray]:
    """The room run's true pose at any time ``t``: ``truth_at(run)(t)`` (linear in position, on the circle
    in heading; the arrays are prepared once, then each call is three interpolations)."""
    enc_t, T = np.asarray(run.encoder_t, dtype=float), np.asarray(run.truth_poses, dtype=float)
    heading = np.unwrap(T[:, 2])
    return lambda t: np.array([np.interp(t, enc_t, T[:, 0]), np.interp(t, enc_t, T[:, 1]),
                               wrap_angle(float(np.interp(t, enc_t, heading)))])


def run_slam(run: Run, use_frames: bool = True, progress: bool = False, filter_kwargs: dict | None = None,
             front_end: MarkerFrontEnd | None = None, record_covariances: bool = False,
             association: Association | None = None) -> RunResult:
    """EKF-SLAM over a whole room run.

    ``use_frames``: decode every frame and run the vision front end (default ``MarkerFrontEnd.from_run(run)``
    or ``front_end``), or use the precomputed ``run.observations``. ``filter_kwargs`` overrides the run's
    noise (e.g. ``{"gate_probability": 0.999}``). ``record_covariances`` keeps the whole state covariance
    after every frame (``frames × n²`` memory; for replays such as
    :func:`ekfslam_edu.course.widgets.slam_time_slider`). ``association``: an
    :class:`~ekfslam_edu.association.rules.Association` that decides per frame and is scored against the
    observations' ids (``None``: every observation updates the landmark of its id).
    """
    slam = room_filter(run, filter_kwargs)
    if use_frames:                  # the front end's observations, scored against their own ids
        observed, seen = frame_observations(run, front_end), {}
        seen_next = lambda k: seen.setdefault(k, next(observed))            # noqa: E731
        events = room_events(run, seen_next, lambda k: [int(o[0]) for o in seen.pop(k)])
    else:
        observed, events = None, room_events(run)
    bar = None
    if progress:                    # imported only when drawn: tqdm.auto's import is a tenth of the short job
        from tqdm.auto import tqdm
        bar = tqdm(total=run.encoder_t.size, desc="ekf-slam" + (" (frames)" if use_frames else ""),
                   unit="sample", mininterval=0.5)
    try:
        trace = drive(slam, events, association=association, record_frames=True,
                      record_covariances=record_covariances, bar=bar)
    finally:
        if bar is not None:
            bar.close()
        if observed is not None:
            observed.close()
    ds_l, ds_r = run.wheel_displacements()
    start = np.array(run.truth_poses[0], dtype=float)
    truth = np.asarray(run.truth_poses, dtype=float)
    sensor = sensor_limit(trace, truth_at(run), run.markers, slam.sensor.cov)
    return RunResult(name=run.name, source="frames" if use_frames else "observations", t=trace.pose_t,
                     poses=trace.poses, pose_covs=trace.pose_covs,
                     dead_reckoning=dead_reckoning(start, ds_l, ds_r, run.wheelbase), truth=truth,
                     truth_ok=np.ones(len(truth), dtype=bool), true_landmarks=run.markers, slam=slam,
                     updates=trace.updates, frame_t=np.asarray(run.frame_t, dtype=float),
                     frame_means=trace.frame_means, frame_landmark_ids=trace.frame_landmark_ids,
                     frame_covs=trace.frame_covs, refused=trace.dropped, seconds=trace.seconds, association=association,
                     association_log=score_association(trace), sensor_scores=sensor, noise=dict(run.noise))
