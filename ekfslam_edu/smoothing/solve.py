"""Solving the factor graph of :mod:`ekfslam_edu.smoothing.graph`: batch, incremental and fixed-lag.

- :func:`batch`: Levenberg–Marquardt over the whole graph at once (``gtsam.LevenbergMarquardtOptimizer``);
- :func:`isam2`: one ``gtsam.ISAM2`` update per keyframe, each new pose started at the last estimate composed
  with its odometry and each new landmark at the inverse observation (eq. 17) from it; ``cost`` records, per
  update, the variables iSAM2 re-eliminated (the filter touches all ``n²`` entries of its covariance instead);
- :func:`fixed_lag`: ``gtsam.BatchFixedLagSmoother`` keeping the poses of the last ``lag`` seconds and the
  whole map (each landmark's time stamp is renewed at every update, so only poses leave the window); a
  pose's estimate is the one it had when it left — lag 0 is a filter (an iterated EKF: GTSAM relinearises
  the window where the EKF linearises once), a long lag is the batch solution.

Marginal covariances come from ``gtsam.Marginals`` (joint for the map) and are returned in the filter's
world frame ``(x, y, θ)`` (GTSAM's ``Pose2`` tangent is body-frame; :func:`graph.rotation_block`). Between
keyframes a recorded pose is its keyframe composed with the odometry since (covariance propagated likewise).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ekfslam_edu.smoothing.graph import (L, X, GraphData, as_array, build_graph, compose, gtsam, keyframe_factors,
                                         new_landmarks, pose2, require_gtsam, rotation_block)
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.util.validate import finite_scalar


@dataclass
class Smoothed:
    """A smoother's estimate: keyframes, the map with its joint covariance, and every recorded sample."""

    method: str                           # "batch", "isam2" or "fixed-lag"
    key_t: np.ndarray                     # (K,)
    key_poses: np.ndarray                 # (K, 3)
    key_covs: np.ndarray                  # (K, 3, 3) marginals, world frame (None where not computed)
    landmark_ids: list                    # the map's order
    map_mean: np.ndarray                  # (2n,)
    map_cov: np.ndarray                   # (2n, 2n) joint marginal of the map
    t: np.ndarray = None                  # (N,) the recorded samples
    poses: np.ndarray = None              # (N, 3)
    pose_covs: np.ndarray = None          # (N, 3, 3)
    seconds: float = 0.0
    cost: list = field(default_factory=list)     # isam2: variables re-eliminated per update
    error: float = math.nan               # the graph's final error (½ Σ whitened residual², GTSAM's)
    last_joint: np.ndarray = None         # (3+2n, 3+2n) joint marginal of the last keyframe's pose and the map

    # the filter's state face (``[x, y, θ, m_1, …]`` at the last keyframe), so reports and exports read either
    @property
    def mean(self) -> np.ndarray:
        return np.concatenate([self.key_poses[-1], self.map_mean])

    @property
    def cov(self) -> np.ndarray:
        """The joint marginal of the last pose and the map (a fixed lag: the map's, the pose's block NaN)."""
        if self.last_joint is not None:
            return self.last_joint.copy()
        out = np.full((3 + self.map_mean.size,) * 2, np.nan)
        out[3:, 3:] = self.map_cov
        return out

    def index(self, marker_id) -> int:
        """The row of landmark ``marker_id`` in :attr:`mean` (``ValueError`` if it is not mapped)."""
        if int(marker_id) not in self.landmark_ids:
            raise ValueError(f"marker_id: {marker_id} is not in the map")
        return 3 + 2 * self.landmark_ids.index(int(marker_id))

    @property
    def landmarks(self) -> dict:
        return {m: self.map_mean[2 * j:2 * j + 2].copy() for j, m in enumerate(self.landmark_ids)}

    def landmark_cov(self, marker_id) -> np.ndarray:
        j = 2 * self.landmark_ids.index(int(marker_id))
        return self.map_cov[j:j + 2, j:j + 2].copy()


def world_cov(pose, cov_body) -> np.ndarray:
    """A ``Pose2`` marginal (body-frame tangent) as the filter's world-frame ``(x, y, θ)`` covariance."""
    A = rotation_block(float(pose[2]))
    return A @ cov_body @ A.T


def marginals(graph, values, data: GraphData, ids, all_keyframes: bool = True):
    """``(key_covs, map_mean, map_cov, last_joint)`` from ``gtsam.Marginals`` at ``values``; ``last_joint`` is
    the joint covariance of the last pose and the map (world frame), as the filter's final ``Σ``."""
    m = gtsam.Marginals(graph, values)
    K = data.n_keyframes
    poses = np.array([as_array(values.atPose2(X(i))) for i in range(K)])
    key_covs = np.full((K, 3, 3), np.nan)
    for i in (range(K) if all_keyframes else [K - 1]):
        key_covs[i] = world_cov(poses[i], m.marginalCovariance(X(i)))
    keys = gtsam.KeyVector()
    keys.append(X(K - 1))
    for mid in ids:
        keys.append(L(mid))
    joint = m.jointMarginalCovariance(keys).fullMatrix()
    A = np.eye(joint.shape[0])
    A[:3, :3] = rotation_block(float(poses[-1, 2]))
    joint = A @ joint @ A.T
    mean = np.concatenate([values.atPoint2(L(mid)) for mid in ids]) if ids else np.zeros(0)
    return key_covs, mean, joint[3:, 3:], joint


def samples(data: GraphData, key_poses, key_covs):
    """The recorded samples: each keyframe composed with the odometry since it (eq. 1), covariance propagated.

    All samples at once; each keyframe's cos and sin taken once (``math``, as :func:`graph.compose` does), the
    rest the same arithmetic as ``compose`` and ``J Σ_i Jᵀ + R Σ_rel Rᵀ`` sample by sample."""
    key_poses, key_covs = np.asarray(key_poses, dtype=float), np.asarray(key_covs, dtype=float)
    k, rel = np.asarray(data.sample_key, dtype=int), np.asarray(data.sample_rel, dtype=float).reshape(-1, 3)
    theta = key_poses[:, 2]
    c = np.array([math.cos(v) for v in theta])[k]
    s = np.array([math.sin(v) for v in theta])[k]
    p = key_poses[k]
    poses = np.empty((k.size, 3))
    poses[:, 0] = p[:, 0] + c * rel[:, 0] - s * rel[:, 1]
    poses[:, 1] = p[:, 1] + s * rel[:, 0] + c * rel[:, 1]
    poses[:, 2] = wrap_angle(p[:, 2] + rel[:, 2])
    J = np.zeros((k.size, 3, 3))
    J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
    J[:, 0, 2] = -s * rel[:, 0] - c * rel[:, 1]
    J[:, 1, 2] = c * rel[:, 0] - s * rel[:, 1]
    R = np.zeros((k.size, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    RT, JT = R.transpose(0, 2, 1), J.transpose(0, 2, 1)
    covs = J @ key_covs[k] @ JT + R @ np.asarray(data.sample_rel_cov, dtype=float).reshape(-1, 3, 3) @ RT
    return poses, covs


def finish(method, data, graph, values, t0, cost=(), all_keyframes=True) -> Smoothed:
    """The :class:`Smoothed` of ``values``: marginals, samples, the graph's error, the time since ``t0``."""
    ids = data.landmark_ids
    key_covs, mean, cov, last_joint = marginals(graph, values, data, ids, all_keyframes)
    key_poses = np.array([as_array(values.atPose2(X(i))) for i in range(data.n_keyframes)])
    out = Smoothed(method=method, key_t=np.asarray(data.key_t, dtype=float), key_poses=key_poses, key_covs=key_covs,
                   landmark_ids=ids, map_mean=mean, map_cov=cov, cost=list(cost), error=graph.error(values),
                   last_joint=last_joint)
    if all_keyframes:
        out.t = data.sample_t
        out.poses, out.pose_covs = samples(data, key_poses, key_covs)
    out.seconds = time.perf_counter() - t0
    return out


def batch(data: GraphData, initial_poses=None, max_iterations: int = 100, all_keyframes: bool = True) -> Smoothed:
    """Levenberg–Marquardt over the whole graph (``initial_poses``: see :func:`graph.build_graph`)."""
    require_gtsam("batch")
    t0 = time.perf_counter()
    graph, initial = build_graph(data, initial_poses)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-10)
    values = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
    return finish("batch", data, graph, values, t0, all_keyframes=all_keyframes)


def isam2(data: GraphData, relinearize_threshold: float = 1e-3, all_keyframes: bool = True,
          final_updates: int = 5, factorization: str = "QR") -> Smoothed:
    """One iSAM2 update per keyframe (relinearising variables whose update exceeds the threshold), QR
    factorisation (the odometry factors of a robot standing still are very tight), then ``final_updates``
    updates with no new factor, which relinearise what the last steps moved."""
    require_gtsam("isam2")
    t0 = time.perf_counter()
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(finite_scalar(relinearize_threshold, "relinearize_threshold"))
    params.relinearizeSkip = 1
    params.setFactorization(factorization)
    solver, known, cost, pose = gtsam.ISAM2(params), set(), [], data.start
    for i in range(data.n_keyframes):
        factors, values = keyframe_factors(data, i), gtsam.Values()
        if i > 0:
            pose = compose(pose, data.odometry[i - 1][0])
        values.insert(X(i), pose2(pose))
        for mid, m in new_landmarks(data, i, pose, known).items():
            values.insert(L(mid), gtsam.Point2(float(m[0]), float(m[1])))
            known.add(mid)
        result = solver.update(factors, values)
        cost.append(int(result.getVariablesReeliminated()))
        pose = as_array(solver.calculateEstimatePose2(X(i)))
    for _ in range(int(final_updates)):
        solver.update()
    values = solver.calculateEstimate()
    return finish("isam2", data, solver.getFactorsUnsafe(), values, t0, cost, all_keyframes)


def fixed_lag(data: GraphData, lag: float, incremental: bool = False) -> Smoothed:
    """``gtsam.BatchFixedLagSmoother`` over the keyframes with a window of ``lag`` seconds of poses; each
    pose's estimate is the one it had when it left the window (the last ones: at the end). The map and its
    joint covariance are the smoother's at the end (it never marginalises a landmark); the wheel's Python
    binding has no marginal covariance of a pose, so ``key_covs`` and ``pose_covs`` are NaN.
    ``incremental``: ``gtsam.IncrementalFixedLagSmoother`` instead (iSAM2 inside: each update costs what it
    changes, not the whole window; one Gauss-Newton step per update where the batch one iterates to
    convergence, so at a short lag the two differ slightly)."""
    require_gtsam("fixed_lag")
    lag = finite_scalar(lag, "lag")
    if lag < 0:
        raise ValueError(f"lag must be >= 0 seconds, got {lag}")
    t0 = time.perf_counter()
    if incremental:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(1e-3)
        params.relinearizeSkip = 1
        params.setFactorization("QR")
        smoother = gtsam.IncrementalFixedLagSmoother(lag, params)
    else:
        smoother = gtsam.BatchFixedLagSmoother(lag)
    known, map_keys, pose = set(), [], data.start
    K = data.n_keyframes
    key_t = [float(v) for v in data.key_t]
    in_order = bool(np.all(np.diff(key_t) >= 0)) if K > 1 else True
    key_poses, window = np.empty((K, 3)), []
    for i in range(K):
        t = key_t[i]
        if in_order:                                   # the window's oldest poses leave first
            n = 0
            while n < len(window) and key_t[window[n]] < t - lag:
                n += 1
            leaving, window = window[:n], window[n:]
        else:
            leaving = [j for j in window if key_t[j] < t - lag]
            window = [j for j in window if key_t[j] >= t - lag]
        for j in leaving:                              # marginalised by this update: their estimate before it
            key_poses[j] = as_array(smoother.calculateEstimatePose2(X(j)))
        window.append(i)
        factors, values, stamps = keyframe_factors(data, i), gtsam.Values(), gtsam.FixedLagSmootherKeyTimestampMap()
        if i > 0:
            pose = compose(pose, data.odometry[i - 1][0])
        values.insert(X(i), pose2(pose))
        stamps.insert((X(i), t))
        for mid, m in new_landmarks(data, i, pose, known).items():
            values.insert(L(mid), gtsam.Point2(float(m[0]), float(m[1])))
            known.add(mid)
            map_keys.append(L(mid))
        for key in map_keys:                           # the map never leaves the window
            stamps.insert((key, t))
        smoother.update(factors, values, stamps)
        pose = as_array(smoother.calculateEstimatePose2(X(i)))
    estimate = smoother.calculateEstimate()
    for j in window:
        key_poses[j] = as_array(estimate.atPose2(X(j)))
    gone = [j for j in window if not estimate.exists(X(j))]
    if gone:                                           # the window's bookkeeping disagrees with GTSAM's
        raise RuntimeError(f"fixed_lag: poses {gone[:3]} left the window unrecorded")
    ids = data.landmark_ids
    factors = gtsam.NonlinearFactorGraph()
    for n in range(smoother.getFactors().size()):      # removed factors leave empty slots
        f = smoother.getFactors().at(n)
        if f is not None:
            factors.add(f)
    keys = gtsam.KeyVector()
    for mid in ids:
        keys.append(L(mid))
    cov = gtsam.Marginals(factors, estimate).jointMarginalCovariance(keys).fullMatrix()
    out = Smoothed(method="fixed-lag", key_t=np.asarray(data.key_t, dtype=float), key_poses=key_poses,
                   key_covs=np.full((K, 3, 3), np.nan), landmark_ids=list(ids),
                   map_mean=np.concatenate([estimate.atPoint2(L(mid)) for mid in ids]), map_cov=cov, t=data.sample_t)
    out.poses, out.pose_covs = samples(data, key_poses, out.key_covs)
    out.seconds = time.perf_counter() - t0
    return out
