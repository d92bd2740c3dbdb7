"""Which package functions are the answer to which exercise.

:data:`REFERENCES` maps an exercise's name (its ``@exercise("…")`` name, stable when chapters are
renumbered) to the dotted names of the package functions that compute its answer. Two rules use it:

- a check given one of them as the learner's function refuses it in one line (:func:`reference_given`);
- ``python -m ekfslam_edu grade`` runs each exercise's learner code in a sandbox whose copy of the package
  has that exercise's references physically removed (:mod:`ekfslam_edu.instructor.sandbox`): no guard to
  switch off, no reload that brings them back.

:func:`refusing` and :class:`ReferenceRefused` remain for :func:`ekfslam_edu.exercises.call`, which catches
them; nothing raises them any more. Every name must resolve: tests/test_command_table.py fails on one that
does not (a module renamed), rather than the sandbox skipping it.
"""

from __future__ import annotations

import contextlib
import importlib

_P = "ekfslam_edu."
_EX = _P + "exercises."
REFERENCES: dict[str, tuple[str, ...]] = {
    "anchor": (_P + "filter.linearisation.anchor",),
    "honest_heading": (_P + "evaluation.consistency_fit.fit_scale", _P + "evaluation.consistency_fit.fit_odometry_k"),
    "ticks_to_displacements": (_EX + "ch00_introduction.reference_displacements", _P + "models.motion.wheel_displacements",
                               _P + "datasets.room.Run.wheel_displacements"),
    "dead_reckon": (_P + "models.motion.dead_reckoning", _P + "models.motion.odometry_step_batch"),
    "odometry_step": (_P + "models.motion.odometry_step", _P + "models.motion.odometry_step_unchecked",
                      _P + "models.motion.odometry_step_batch"),
    "wheel_displacements": (_P + "models.motion.wheel_displacements",),
    "predict_covariance": (_EX + "ch02_prediction.full_matrix_prediction", _P + "filter.textbook.TextbookEKFSLAM.predict",
                           _P + "filter.prediction.Prediction.predict",
                           _P + "filter.prediction.Prediction.predict_steps", _P + "filter.prediction.robot_step",
                           _P + "filter.prediction.run_steps"),
    "marker_range_bearing": (_EX + "ch03_aruco.reference_range_bearing",),
    "measurement_noise": (_P + "models.measurement.measurement_noise", _P + "models.measurement.measurement_noise_unchecked",
                          _P + "models.measurement.noise_std_batch"),
    "observe": (_P + "models.measurement.observe", _P + "models.measurement.observe_unchecked",
                _P + "models.measurement.observe_batch"),
    "update": (_P + "filter.textbook.TextbookEKFSLAM.update", _P + "filter.slam.EKFSLAM.update",
               _EX + "ch04_update._reference", _EX + "ch06_full_slam._package_update"),
    "inverse_observe": (_P + "models.measurement.inverse_observe", _P + "models.measurement.inverse_observe_unchecked"),
    "augment": (_EX + "ch05_initialization.reference_augment", _EX + "ch05_initialization._reference_augment",
                _P + "filter.textbook.TextbookEKFSLAM.update", _P + "filter.slam.EKFSLAM.update"),
    "large_prior_init": (_EX + "ch05_initialization.reference_large_prior_init",
                         _EX + "ch05_initialization._reference_large_prior_init"),
    "slam_loop": (_EX + "ch06_full_slam.reference_slam_loop", _P + "runs.pipeline.run_slam"),
    "landmark_rmse": (_EX + "ch06_full_slam.reference_landmark_rmse", _P + "evaluation.metrics.position_rmse"),
    "pose_nees": (_P + "evaluation.metrics.nees",),
    "chi2_bounds": (_P + "evaluation.metrics.chi2_bounds",),
    "commands_to_wheels": (_P + "datasets.mrclam.wheel_displacements",),
    "mahalanobis": (_P + "association.compatibility.mahalanobis2",),
    "nn_decision": (_P + "association.interface.decide",),
    "joint_test": (_P + "association.compatibility.MapPrediction.joint_nis",),
    "refuse": (_P + "association.interface.GeometricAssociation.is_ambiguous", _EX + "ch12_association_real.refuse_variant"),
    "quality_rule": (_P + "association.landmark_quality.LandmarkQuality.after_frame",
                     _EX + "ch12_association_real.quality_variant"),
    "jcbb": (_P + "association.jcbb.jcbb",),
    "kf_1d_step": (_EX + "ch00_introduction.kalman_1d",),
    "odometry_factor": (_P + "smoothing.custom.odometry_error",),
    "capstone": (_P + "filter.prediction.Prediction.predict", _P + "filter.prediction.Prediction.predict_steps",
                 _P + "filter.prediction.robot_step", _P + "filter.prediction.run_steps", _P + "filter.slam.EKFSLAM.update",
                 _P + "filter.textbook.TextbookEKFSLAM.predict", _P + "filter.textbook.TextbookEKFSLAM.update"),
    "offset_edges": (_P + "vision.edge_refinement.offset_edges", _P + "vision.edge_refinement.offset_edges_many"),
}


class ReferenceRefused(Exception):
    """The learner's code called the package's own answer to the exercise being graded."""


def resolve(dotted: str):
    """The object named ``dotted`` (a module attribute or a class attribute), or ``None``."""
    parts = dotted.split(".")
    for k in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for name in parts[k:]:
            obj = obj.__dict__.get(name) if isinstance(obj, type) else getattr(obj, name, None)
            if obj is None:
                return None
        return obj
    return None


def _originals(exercise: str) -> dict[str, object]:
    found = {}
    for dotted in REFERENCES.get(exercise, ()):
        obj = resolve(dotted)
        obj = getattr(obj, "__graded_original__", obj)
        if obj is not None:
            found[dotted] = obj
    return found


def _unwrap(func):
    for _ in range(10):
        inner = getattr(func, "__graded_original__", None) or getattr(func, "__func__", None)
        if inner is None:
            return func
        func = inner
    return func


def reference_given(func, exercise: str) -> str | None:
    """The dotted name of the reference ``func`` is (itself or bound to an instance), else ``None``.

    A wrapper or a ``functools.partial`` is not the reference: it may change the answer on purpose."""
    target = _unwrap(func)
    for dotted, obj in _originals(exercise).items():
        if target is obj:
            return dotted.removeprefix(_P)
    return None


# ------------------------------------------------------------------ kept for exercises.call
_state = {"active": None, "hits": None}


@contextlib.contextmanager
def refusing(exercise: str):
    """Yields the list of refused references the block called: always empty now (the sandbox removes the
    references instead, see the module docstring)."""
    previous = _state["active"], _state["hits"]
    hits: list[str] = []
    _state["active"], _state["hits"] = exercise, hits
    try:
        yield hits
    finally:
        _state["active"], _state["hits"] = previous
