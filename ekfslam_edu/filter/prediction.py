"""The prediction (eq. 5-8) of the robot block on plain floats: one step, or a run of steps between observations.

``G_ξ = I + g e_θᵀ`` (eq. 3, ``g = (−Δs sin, Δs cos, 0)``), so ``Σ_ξξ ← G_ξ Σ_ξξ G_ξᵀ + G_u′ Σ_u G_u′ᵀ``
(eq. 6, with ``G_u = F G_u′``, eq. 8) takes a few float products, and ``Σ_ξm ← G_ξ Σ_ξm`` is left to the
filter's pending sum of ``g`` (:class:`~ekfslam_edu.filter.state.StateStore`). :func:`robot_step` is that
arithmetic, once; :func:`run_steps` repeats it over the encoder steps between two observations and keeps the
state in floats until the end. A run's prediction is thousands of steps per observation, so this is where an
MR.CLAM run spends its time. Both give the same bits: :meth:`EKFSLAM.predict
<ekfslam_edu.filter.slam.EKFSLAM.predict>` is ``robot_step`` once, :meth:`EKFSLAM.predict_steps
<ekfslam_edu.filter.slam.EKFSLAM.predict_steps>` is ``run_steps``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.filter import bias as biases
from ekfslam_edu.filter import numerics
from ekfslam_edu.filter.state import StateStore
from ekfslam_edu.models import motion
from ekfslam_edu.util.validate import finite_scalar, nonnegative_scalar

Block = tuple[float, float, float, float, float, float, float]   # Σ_ξξ's p00, p01, p02, p10, p11, p12, p22


def robot_step(x: float, y: float, th: float, p: Block, ds_l: float, ds_r: float,
               sigma_u: Sequence[float], b: float, column: Callable) -> tuple:
    """One step of eq. 5-8 on the robot block: ``(x', y', θ', g0, g1, r)`` with ``r`` the new ``Σ_ξξ`` as
    ``(r00, r01, r02, r11, r12, r22)``; ``sigma_u`` is ``Σ_u`` (eq. 2) as ``(s00, s01, s10, s11)`` and ``column``
    the linearisation's heading column of ``G_ξ`` (:meth:`~ekfslam_edu.filter.linearisation.Standard.motion_column`).
    Unchecked: a non-finite result is the caller's to refuse."""
    x, y, th, ds, c, s = motion.odometry_step_scalars(x, y, th, ds_l, ds_r, b)          # eq. 1
    g0, g1 = column(x, y, -ds * s, ds * c)                                               # eq. 3
    s00, s01, s10, s11 = sigma_u
    a, ib = ds / (2.0 * b), 1.0 / b                                                      # G_u′, eq. 4
    u00, u01, u10, u11 = 0.5 * c + a * s, 0.5 * c - a * s, 0.5 * s - a * c, 0.5 * s + a * c
    t00, t01 = s00 * u00 + s01 * u01, s10 * u00 + s11 * u01      # Σ_u G_u′ᵀ, column by column
    t10, t11 = s00 * u10 + s01 * u11, s10 * u10 + s11 * u11
    t20, t21 = (s01 - s00) * ib, (s11 - s10) * ib
    p00, p01, p02, p10, p11, p12, p22 = p
    q00, q01, q02 = p00 + g0 * p02, p01 + g0 * p12, p02 + g0 * p22                    # G_ξ Σ_ξξ, rows 0-1
    q10, q11, q12 = p10 + g1 * p02, p11 + g1 * p12, p12 + g1 * p22
    r00 = q00 + q02 * g0 + (u00 * t00 + u01 * t01)                                        # eq. 6, robot block
    r01 = 0.5 * ((q01 + q02 * g1) + (q10 + q12 * g0)) + (u00 * t10 + u01 * t11)
    r02, r12 = q02 + (u00 * t20 + u01 * t21), q12 + (u10 * t20 + u11 * t21)
    r11, r22 = q11 + q12 * g1 + (u10 * t10 + u11 * t11), p22 + (t21 - t20) * ib
    return x, y, th, g0, g1, (r00, r01, r02, r11, r12, r22)


def run_steps(pose: Sequence[float], p: Block, ds_l: Sequence[float], ds_r: Sequence[float],
              sigma_u: Sequence[Sequence[float]], b: float, column: Callable, predicted: Callable,
              start: int, pending: tuple[float, float] | None, bound: tuple[float, float] | None,
              poses: list, covs: list) -> tuple:
    """:func:`robot_step` for steps ``start, start + 1, …`` while each result is finite and, with landmarks
    (``bound`` not ``None``: the maxima of ``|Σ_ξm|`` and ``|Σ_θm|``), the pending sum of ``g`` stays safe to
    apply (the test of :meth:`~ekfslam_edu.filter.state.StateStore._defer_cross`). Each step's pose and ``r`` are
    appended to ``poses`` and ``covs`` (its ``Σ_ξξ``, 9 entries row by row) and ``predicted(x, y)`` is told, as after one ``predict``.

    Returns ``(stop, pose, p, pending)``: the first step not done (``len(ds_l)`` when all were) and the state
    after the last step done, for the caller to commit."""
    x, y, th = pose
    for k in range(start, len(ds_l)):
        nx, ny, nth, g0, g1, r = robot_step(x, y, th, p, ds_l[k], ds_r[k], sigma_u[k], b, column)
        r00, r01, r02, r11, r12, r22 = r
        if not math.isfinite(nx + ny + nth + r00 + r01 + r02 + r11 + r12 + r22 + g0 + g1):
            return k, (x, y, th), p, pending
        if bound is not None:
            a0, a1 = (g0, g1) if pending is None else (pending[0] + g0, pending[1] + g1)
            if not math.isfinite(bound[0] + max(abs(a0), abs(a1)) * bound[1]):
                return k, (x, y, th), p, pending
            pending = (a0, a1)
        x, y, th, p = nx, ny, nth, (r00, r01, r02, r01, r11, r12, r22)
        predicted(x, y)
        poses.append((x, y, th))
        covs.append((r00, r01, r02, r01, r11, r12, r02, r12, r22))
    return len(ds_l), (x, y, th), p, pending


def _stepped_with_predict(cls: type) -> bool:
    """Whether the class whose ``predict`` is in effect also wrote the float run's ``_stepped`` hook: a subclass
    with a ``predict`` of its own and no hook (a learner's) is stepped through its ``predict``."""
    owner = next((klass for klass in cls.__mro__ if "predict" in vars(klass)), None)
    return owner is not None and "_stepped" in vars(owner)


class Prediction(StateStore):
    """The filter's prediction (eq. 5-8) over its state store; :class:`~ekfslam_edu.filter.slam.EKFSLAM` adds the
    update and the augmentation. Needs ``wheelbase``, ``odometry``, ``linearisation`` and ``bias_block``."""

    def predict(self, ds_l: float, ds_r: float, dt: float | None = None) -> None:
        """Move the robot by wheel displacements ``ds_l``, ``ds_r`` (metres) over ``dt`` seconds (``None``: unknown).

        The pose moves by eq. 1 (the mean prediction, eq. 5); the covariance follows eq. 6 (with ``G_t``, eq. 7, and
        ``G_u = F G_u′``, eq. 8) in blocks: ``Σ_ξξ ← G_ξ Σ_ξξ G_ξᵀ + G_u′ Σ_u G_u′ᵀ`` (``Σ_u``: the odometry
        model's ``cov(ds_l, ds_r, dt)``, eq. 2) and ``Σ_ξm ← G_ξ Σ_ξm``; the map block is untouched.
        With the wheels' scale biases, eq. 1 runs on ``(1 + s) Δs`` and eq. 6 gains their columns.
        """
        ds_l, ds_r = finite_scalar(ds_l, "ds_l"), finite_scalar(ds_r, "ds_r")
        dt = None if dt is None else nonnegative_scalar(dt, "dt")
        if self.bias_block is not None and self.bias_block.has_wheels:
            if not biases.predict_with_wheel_scales(self._mu, self._cov, self._n, ds_l, ds_r, dt, self.wheelbase,
                                                     self.linearisation, self.odometry):
                self._refuse_prediction(ds_l, ds_r)
        else:
            self._predict_blocks(ds_l, ds_r, dt)
        self.linearisation.predicted(float(self._mu[0]), float(self._mu[1]))

    def _refuse_prediction(self, ds_l: float, ds_r: float, *values: float) -> None:   # unless all values are finite
        if not values or not all(map(math.isfinite, values)):
            raise ValueError(f"predict(ds_l={ds_l!r}, ds_r={ds_r!r}) gives a non-finite state: ds_l, ds_r or the filter's "
                             f"wheelbase={self.wheelbase!r}, odometry={self.odometry!r} are too extreme")

    def _predict_blocks(self, ds_l: float, ds_r: float, dt: float | None) -> None:
        """eq. 5-8 in scalars (:func:`~ekfslam_edu.filter.prediction.robot_step`); ``Σ_ξm ← G_ξ Σ_ξm`` is deferred:
        ``g`` is added to the pending sum (:class:`~ekfslam_edu.filter.state.StateStore`'s ``_cov``) when a bound
        shows that applying it stays finite; otherwise it is applied now, in a buffer, checked, copied."""
        n, P, mu = self._n, self._P, self._mu
        (p00, p01, p02), (p10, p11, p12), (_, _, p22) = P[:3, :3].tolist()
        x, y, th, g0, g1, r = robot_step(
            *mu[:3].tolist(), (p00, p01, p02, p10, p11, p12, p22), ds_l, ds_r,
            self.odometry.cov_unchecked(ds_l, ds_r, dt).ravel().tolist(), self.wheelbase,
            self.linearisation.motion_column)
        r00, r01, r02, r11, r12, r22 = r
        if not math.isfinite(x + y + th + r00 + r01 + r02 + r11 + r12 + r22 + g0 + g1):   # a finite sum: all finite
            self._refuse_prediction(ds_l, ds_r, x, y, th, *r, g0, g1)
        if n > 3 and not self._defer_cross(g0, g1, n) and not self._cross_now(g0, g1, n):    # eq. 6, robot-map
            self._refuse_prediction(ds_l, ds_r, *self._cross_buffer[:, :n - 3].ravel().tolist())
        self._commit_pose(x, y, th, r)

    def _commit_pose(self, x: float, y: float, th: float, r: tuple) -> None:
        P, mu = self._P, self._mu
        r00, r01, r02, r11, r12, r22 = r
        mu[0], mu[1], mu[2] = x, y, th
        P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2] = r00, r01, r02, r11, r12, r22
        P[1, 0], P[2, 0], P[2, 1] = r01, r02, r12

    def predict_steps(self, ds_l: ArrayLike, ds_r: ArrayLike, dt: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` for each step of the arrays in turn; returns the pose and its covariance before the first
        step and after each, ``(K+1, 3)`` and ``(K+1, 3, 3)``: the same bits as ``pose`` and ``pose_cov`` read after
        each ``predict``. The steps run on floats (:func:`~ekfslam_edu.filter.prediction.run_steps`); a step the
        float run cannot take (a refusal, a cross term to apply now) goes through :meth:`predict` itself."""
        ds_l, ds_r = np.asarray(ds_l, dtype=float).ravel(), np.asarray(ds_r, dtype=float).ravel()
        dts = None if dt is None else np.asarray(dt, dtype=float).ravel()
        if ds_r.size != ds_l.size or (dts is not None and dts.size != ds_l.size):
            raise ValueError(f"predict_steps: ds_l, ds_r and dt must have one entry per step, got "
                             f"{ds_l.size}, {ds_r.size} and {'None' if dts is None else dts.size}")
        poses, covs = [tuple(self._mu[:3].tolist())], [tuple(self._P[:3, :3].ravel().tolist())]
        on_floats = (_stepped_with_predict(type(self)) and hasattr(self.odometry, "cov_steps")
                     and numerics.all_finite(ds_l, ds_r)
                     and not (self.bias_block is not None and self.bias_block.has_wheels)
                     and (dts is None or (numerics.all_finite(dts) and not (dts < 0).any())))
        sigma_u = self.odometry.cov_steps(ds_l, ds_r, dts).reshape(-1, 4).tolist() if on_floats else None
        ds_l, ds_r, dt_list = ds_l.tolist(), ds_r.tolist(), None if dts is None else dts.tolist()
        k = 0
        while k < len(ds_l):
            if on_floats:
                k = self._run_on_floats(ds_l, ds_r, sigma_u, dt_list, k, poses, covs)
                if k == len(ds_l):
                    break
            self.predict(ds_l[k], ds_r[k], None if dt_list is None else dt_list[k])
            poses.append(tuple(self._mu[:3].tolist()))
            covs.append(tuple(self._P[:3, :3].ravel().tolist()))
            k += 1
        return np.array(poses).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3)

    def _run_on_floats(self, ds_l, ds_r, sigma_u, dt, start, poses, covs) -> int:
        n = self._n
        bound = self._cross_maxima(n) if n > 3 else None       # as _defer_cross tests each step's sum
        (p00, p01, p02), (p10, p11, p12), (_, _, p22) = self._P[:3, :3].tolist()
        pending = None if self._pending is None else self._pending[:2]
        stop, (x, y, th), p, pending = run_steps(
            self._mu[:3].tolist(), (p00, p01, p02, p10, p11, p12, p22), ds_l, ds_r, sigma_u, self.wheelbase,
            self.linearisation.motion_column, self.linearisation.predicted, start, pending, bound, poses, covs)
        if stop > start:
            self._commit_pose(x, y, th, (p[0], p[1], p[2], p[4], p[5], p[6]))
            self._pending = None if pending is None else (pending[0], pending[1], n)
            self._stepped(None if dt is None else dt[start:stop])
        return stop

    def _stepped(self, dt: list | None) -> None:
        """The float run did these steps (their ``dt``): what a subclass's :meth:`predict` adds, it adds here
        (a class that defines ``predict`` defines ``_stepped`` beside it, or its steps go through its ``predict``)."""
