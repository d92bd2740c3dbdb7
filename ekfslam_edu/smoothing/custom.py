"""The odometry factor written by hand, in the filter's own terms: a ``gtsam.CustomFactor``.

GTSAM's ``BetweenFactorPose2`` hides its error and Jacobians; chapter 10's exercise writes them in the
filter's world-frame ``(x, y, θ)`` coordinates instead: :func:`odometry_error` gives
``e = x_j − (x_i ⊕ rel)`` (heading wrapped) with ``∂e/∂x_i = −G`` and ``∂e/∂x_j = I``, where
``G = [[1, 0, −d_y], [0, 1, d_x], [0, 0, 1]]`` and ``(d_x, d_y)`` is ``rel``'s displacement in the world:
for one step of eq. 1 that is eq. 3's ``G_ξ``. GTSAM differentiates with respect to each ``Pose2``'s
body-frame tangent, so :func:`odometry_custom_factor` multiplies each Jacobian by ``diag(R(θ), 1)``
(:func:`graph.rotation_block`). :func:`batch_with_odometry` solves the graph with a given error function in
place of GTSAM's factor: with the right one it reaches GTSAM's own answer, with a wrong Jacobian another.
"""

from __future__ import annotations

import time

import numpy as np

from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.smoothing.graph import (FLOOR, GraphData, L, X, as_array, compose, gtsam, new_landmarks,
                                         observation_noise, pose2, pose_noise, require_gtsam, rotation_block)
from ekfslam_edu.smoothing.solve import Smoothed, finish
from ekfslam_edu.util.validate import finite_array


def odometry_error(xi, xj, rel):
    """``(e, H_i, H_j)``: the odometry factor's error ``x_j − (x_i ⊕ rel)`` (heading wrapped) and its
    Jacobians in world-frame ``(x, y, θ)`` coordinates (``H_i = −G``; one eq. 1 step: ``−G_ξ``, eq. 3)."""
    xi, xj, rel = (finite_array(v, n, (3,)) for v, n in ((xi, "xi"), (xj, "xj"), (rel, "rel")))
    pred = compose(xi, rel)
    e = xj - pred
    e[2] = wrap_angle(float(e[2]))
    d = pred[:2] - xi[:2]                         # rel's displacement, in the world
    G = np.array([[1.0, 0.0, -d[1]], [0.0, 1.0, d[0]], [0.0, 0.0, 1.0]])
    return e, -G, np.eye(3)


def odometry_custom_factor(error_fn, i: int, rel, cov_world):
    """A ``gtsam.CustomFactor`` between ``X(i-1)`` and ``X(i)`` whose error and Jacobians are ``error_fn``'s
    (world frame, the signature of :func:`odometry_error`), noise ``cov_world`` (plus the graph's floor)."""
    require_gtsam("odometry_custom_factor")
    rel = np.array(rel, dtype=float)
    noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov_world) + FLOOR * FLOOR * np.eye(3))
    ki, kj = X(i - 1), X(i)
    last = [None, None]         # the last (x_i, x_j) and error_fn's answer there: Levenberg–Marquardt asks for
                                # the error at a trial point, then, once accepted, for it and its Jacobians again

    def error(this, values, jacobians):
        xi, xj = as_array(values.atPose2(ki)), as_array(values.atPose2(kj))
        at = (xi.tobytes(), xj.tobytes())
        if last[0] == at:
            e, H_i, H_j = last[1]
        else:
            e, H_i, H_j = (np.array(v, dtype=float) for v in error_fn(xi.copy(), xj.copy(), rel.copy()))
            last[0], last[1] = at, (e, H_i, H_j)
        if jacobians is not None:
            jacobians[0] = H_i @ rotation_block(xi[2])
            jacobians[1] = H_j @ rotation_block(xj[2])
        return e.copy()

    return gtsam.CustomFactor(noise, [ki, kj], error)


def batch_with_odometry(data: GraphData, error_fn, initial_poses=None, max_iterations: int = 50) -> Smoothed:
    """Levenberg–Marquardt on ``data``'s graph with every odometry factor written by ``error_fn``.

    The factor's world-frame noise is the filter's compounded covariance rotated by ``x_i``'s heading at its
    initial value (the filter, too, evaluates it at its estimate); the rest is :func:`graph.build_graph`'s.
    """
    require_gtsam("batch_with_odometry")
    t0 = time.perf_counter()
    graph, initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pose, known = data.start, set()
    if initial_poses is not None:
        initial_poses = finite_array(initial_poses, "initial_poses", (data.n_keyframes, 3))
        pose = initial_poses[0]
    graph.add(gtsam.PriorFactorPose2(X(0), pose2(data.start), pose_noise(data.start, data.start_cov)))
    for i in range(data.n_keyframes):
        if i > 0:
            rel, cov = data.odometry[i - 1]
            prev = pose
            pose = initial_poses[i] if initial_poses is not None else compose(prev, rel)
            R = rotation_block(float(prev[2]))
            graph.add(odometry_custom_factor(error_fn, i, rel, R @ cov @ R.T))
        initial.insert(X(i), pose2(pose))
        for mid, r, phi in data.observations[i]:
            graph.add(gtsam.BearingRangeFactor2D(X(i), L(mid), gtsam.Rot2(phi), r, observation_noise(r, phi, data.sensor)))
        for mid, m in new_landmarks(data, i, pose, known).items():
            initial.insert(L(mid), gtsam.Point2(float(m[0]), float(m[1])))
            known.add(mid)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    values = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
    return finish("batch (hand-written odometry)", data, graph, values, t0)

