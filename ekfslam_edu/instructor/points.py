"""Points per exercise, keyed by the exercise's ``@exercise`` name (stable when chapters are renumbered).

An exercise not listed is worth :data:`DEFAULT` point. The gradebook (:mod:`ekfslam_edu.instructor.gradebook`)
gives an exercise its points when its status is ``passed`` and none otherwise.
"""

from __future__ import annotations

DEFAULT = 1
POINTS: dict[str, int] = {
    # 00-02: the motion model and the prediction
    "ticks_to_displacements": 1, "dead_reckon": 1, "kf_1d_step": 1, "odometry_step": 2, "wheel_displacements": 1,
    "predict_covariance": 2,
    # 03-05: measurements, the update, new landmarks
    "marker_range_bearing": 2, "measurement_noise": 1, "observe": 2, "update": 3, "inverse_observe": 2,
    "augment": 3, "large_prior_init": 1,
    # 06-07: the whole filter and its evaluation
    "slam_loop": 3, "landmark_rmse": 1, "pose_nees": 1, "chi2_bounds": 1,
    # real data, honesty, association
    "commands_to_wheels": 1, "fit_k": 1, "anchor": 2, "honest_heading": 3, "mahalanobis": 1, "nn_decision": 1,
    "joint_test": 1, "jcbb": 3, "refuse": 1, "quality_rule": 2,
    # calibration and the capstone
    "range_ratio": 1, "offset_edges": 2, "capstone": 8,
}


def points(exercise: str) -> int:
    """The points ``exercise`` is worth."""
    return POINTS.get(exercise, DEFAULT)
