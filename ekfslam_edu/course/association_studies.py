"""Chapter 12's study of misread ids: known association on a room run whose ids are partly wrong."""

from __future__ import annotations

import numpy as np

from ekfslam_edu.association.rules import KnownAssociation
from ekfslam_edu.evaluation.association_eval import inject_misread_ids
from ekfslam_edu.runs.events import room_events
from ekfslam_edu.runs.loop import drive
from ekfslam_edu.runs.pipeline import room_filter


def misread_run(run, fraction: float, seed: int = 0, gate_probability=None, quality=None) -> dict:
    """Known association on a room run whose ids are misread: what the χ² gate catches.

    A seeded ``fraction`` of all observations of ``run`` (its precomputed ``observations``) get a
    random other marker id (:func:`inject_misread_ids`); :class:`KnownAssociation` with
    ``gate_probability`` (``None``: no gate) and the landmark-quality rule ``quality`` (a
    :class:`~ekfslam_edu.association.landmark_quality.LandmarkQuality` or ``None``) then runs the whole run. A misread is *caught* when the
    gate rejects it. One that is not caught either updates the wrong landmark or, if its wrong id is
    not mapped yet, founds a landmark at the wrong place (later re-observations of that id are then
    compared against it).

    Returns the counts (``misread``, ``caught``, ``uncaught_updates``, ``uncaught_new``,
    ``false_rejects`` — correct ids the gate rejected), ``caught_fraction``, and the final map's
    ``landmark_rmse`` over the true markers and ``max_landmark_error``.
    """
    obs = run.observations
    frames = np.asarray(obs.frame_index)
    all_obs = [(int(m), float(r), float(p)) for m, r, p in zip(obs.marker_id, obs.r, obs.phi, strict=True)]
    wrong, true_ids, flipped = inject_misread_ids(all_obs, fraction, run.markers.keys(), seed)
    by_frame: dict[int, list[int]] = {}
    for k, f in enumerate(frames):
        by_frame.setdefault(int(f), []).append(k)
    slam = room_filter(run)
    assoc = KnownAssociation(gate_probability, quality=quality)
    counts = dict(misread=int(flipped.sum()), caught=0, uncaught_updates=0, uncaught_new=0, false_rejects=0)
    events = room_events(run, lambda k: [wrong[i] for i in by_frame.get(k, [])],
                         lambda k: [true_ids[i] for i in by_frame.get(k, [])])
    frame = iter(range(run.n_frames))          # the loop hands the frames over in order 0, 1, …

    def tally(observations, ids, outcomes):
        for o, i in zip(outcomes, by_frame.get(next(frame), []), strict=True):
            rejected = o.landmark_id is None
            if flipped[i]:
                if rejected:
                    counts["caught"] += 1
                elif o.result.new_landmark:
                    counts["uncaught_new"] += 1
                else:
                    counts["uncaught_updates"] += 1
            elif rejected:
                counts["false_rejects"] += 1

    drive(slam, events, association=assoc, on_frame=tally)
    lms = slam.landmarks
    err = np.array([np.hypot(*(lms[m] - run.markers[m])) for m in run.markers if m in lms])
    counts["markers_mapped"] = int(err.size)
    counts["caught_fraction"] = counts["caught"] / counts["misread"] if counts["misread"] else float("nan")
    counts["landmark_rmse"] = float(np.sqrt(np.mean(err ** 2)))
    counts["max_landmark_error"] = float(err.max())
    counts["slam"] = slam
    return counts
