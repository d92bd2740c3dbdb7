"""Differential-drive odometry (Siegwart et al.): the motion model of the course, eq. 1-4.

Eq. 1 is the pose step, eq. 2 the control noise ``Σ_u``, eq. 3 ``G_ξ`` and eq. 4 ``G_u′`` (called
``G_u`` here; the filter lifts it to the full state as ``G_u = F G_u′``, eq. 8).

Every function returns its value together with the Jacobians the EKF needs. Wheel displacements are
always passed left first, ``(ds_l, ds_r)``, and the control vector is ``u = [Δs_l, Δs_r]`` (the
columns of ``G_u`` and the entries of ``Σ_u`` in that order). The article prints eq. 4 with the
right wheel first; its columns are ours swapped.

The public functions check their arguments; the ``_``-prefixed kernels do the same arithmetic
unchecked, for callers (the filter) that have checked them once already.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.util.validate import finite_array, finite_scalar, nonnegative_scalar, positive_scalar
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.noise import WheelSlip


def wheel_displacements(delta_ticks_l: ArrayLike, delta_ticks_r: ArrayLike, metres_per_tick_l: float,
                        metres_per_tick_r: float) -> tuple:
    """Encoder tick increments → wheel displacements in metres: ``Δs_l/r = k_l/r · Δe_l/r`` (eq. 1).

    ``metres_per_tick_l/_r`` (2π·wheel radius / ticks per revolution) are what the article writes
    ``k_l``, ``k_r``; the package calls them by their unit, since ``k_r`` is eq. 10's range coefficient.
    Works on scalars or arrays of increments; returns ``(ds_l, ds_r)``.
    """
    k_l = positive_scalar(metres_per_tick_l, "metres_per_tick_l")
    k_r = positive_scalar(metres_per_tick_r, "metres_per_tick_r")
    e_l = np.asarray(delta_ticks_l, dtype=float)
    e_r = np.asarray(delta_ticks_r, dtype=float)
    if e_l.shape != e_r.shape:
        raise ValueError(f"delta_ticks_l and delta_ticks_r differ in shape: {e_l.shape} vs {e_r.shape}")
    if not (np.all(np.isfinite(e_l)) and np.all(np.isfinite(e_r))):
        raise ValueError("encoder tick increments must be finite (found NaN or inf)")
    ds_l, ds_r = k_l * e_l, k_r * e_r
    if ds_l.ndim == 0:
        return float(ds_l), float(ds_r)
    return ds_l, ds_r


def odometry_step(pose: ArrayLike, ds_l: float, ds_r: float,
                  wheelbase: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One odometry step, eq. 1, with its Jacobians eq. 3 and eq. 4.

    Parameters
    ----------
    pose : (3,) array_like
        Robot pose ``ξ = (x, y, θ)`` before the step.
    ds_l, ds_r : float
        Left and right wheel displacements in metres.
    wheelbase : float
        Distance ``b`` between the wheels in metres.

    Returns
    -------
    new_pose : (3,) ndarray
        ``ξ + [Δs cos(θ+Δθ/2), Δs sin(θ+Δθ/2), Δθ]`` with ``Δs = (Δs_r+Δs_l)/2``,
        ``Δθ = (Δs_r-Δs_l)/b``; the heading is wrapped to (-π, π].   (eq. 1)
    G_xi : (3, 3) ndarray
        ``∂ξ'/∂ξ``.                                                   (eq. 3)
    G_u : (3, 2) ndarray
        ``∂ξ'/∂[Δs_l, Δs_r]`` (eq. 4; the article orders the columns right wheel first).
    """
    pose = finite_array(pose, "pose", (3,))
    return odometry_step_unchecked(pose, finite_scalar(ds_l, "ds_l"), finite_scalar(ds_r, "ds_r"),
                          positive_scalar(wheelbase, "wheelbase"))


def odometry_step_unchecked(pose: ArrayLike, ds_l: float, ds_r: float,
                            b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`odometry_step` without the argument checks."""
    x, y, theta, ds, c, s = odometry_step_scalars(*(float(v) for v in pose), ds_l, ds_r, b)
    new_pose = np.array([x, y, theta])

    G_xi = np.array([[1.0, 0.0, -ds * s],
                     [0.0, 1.0, ds * c],
                     [0.0, 0.0, 1.0]])
    # d(ds)/d(ds_l) = d(ds)/d(ds_r) = 1/2;  d(heading)/d(ds_l) = -d(heading)/d(ds_r) = -1/(2b)
    a = ds / (2.0 * b)
    G_u = np.array([[0.5 * c + a * s, 0.5 * c - a * s],
                    [0.5 * s - a * c, 0.5 * s + a * c],
                    [-1.0 / b, 1.0 / b]])
    return new_pose, G_xi, G_u


def odometry_step_scalars(x: float, y: float, theta: float, ds_l: float, ds_r: float,
                          b: float) -> tuple[float, float, float, float, float, float]:
    """eq. 1 on plain floats, unchecked: ``(x', y', θ', Δs, cos, sin)`` of the mid-step heading ``θ + Δθ/2``
    (``G_ξ``'s heading column is ``(−Δs sin, Δs cos)``, eq. 3). The filter's prediction runs on these."""
    ds = 0.5 * (ds_r + ds_l)
    dtheta = (ds_r - ds_l) / b
    heading = theta + 0.5 * dtheta  # the chord's direction: mid-step heading
    if not math.isfinite(heading):  # math.cos(inf) raises; a NaN pose lets the caller name the bad input
        heading = math.nan
    c, s = math.cos(heading), math.sin(heading)
    return x + ds * c, y + ds * s, wrap_angle(float(theta + dtheta)), ds, c, s


def odometry_step_batch(poses: ArrayLike, ds_l: ArrayLike, ds_r: ArrayLike, wheelbase: float) -> np.ndarray:
    """eq. 1 on arrays (no Jacobians): ``poses (..., 3)``, displacements broadcastable to ``poses[..., 0]``.

    The same arithmetic as :func:`odometry_step`, for simulating many robots (or runs) at once.
    """
    poses = np.asarray(poses, dtype=float)
    ds = 0.5 * (ds_r + ds_l)
    dtheta = (ds_r - ds_l) / wheelbase
    heading = poses[..., 2] + 0.5 * dtheta
    out = np.empty(np.broadcast_shapes(poses.shape, np.shape(ds) + (3,)))
    out[..., 0] = poses[..., 0] + ds * np.cos(heading)
    out[..., 1] = poses[..., 1] + ds * np.sin(heading)
    out[..., 2] = wrap_angle(poses[..., 2] + dtheta)
    return out


def control_covariance(ds_l: float, ds_r: float, k: float) -> np.ndarray:
    """Control noise ``Σ_u = diag((k Δs_l)², (k Δs_r)²)`` (eq. 2; ordered like ``u = [Δs_l, Δs_r]``,
    the article prints it right wheel first).

    ``k`` is the dimensionless error growth: the standard deviation of a wheel's displacement is
    ``k`` times the displacement, so a robot standing still is certain of standing still
    (:class:`ekfslam_edu.models.noise.WheelSlip`, the model this evaluates).
    """
    return control_covariance_unchecked(finite_scalar(ds_l, "ds_l"), finite_scalar(ds_r, "ds_r"),
                               nonnegative_scalar(k, "k"))


def control_covariance_unchecked(ds_l: float, ds_r: float, k: float) -> np.ndarray:
    """:func:`control_covariance` with ``ds_l``, ``ds_r`` unchecked (``WheelSlip(k).cov_unchecked``)."""
    return WheelSlip(k).cov_unchecked(ds_l, ds_r)


def dead_reckoning(start_pose: ArrayLike, ds_l: ArrayLike, ds_r: ArrayLike, wheelbase: float) -> np.ndarray:
    """Integrate eq. 1 over arrays of wheel displacements; returns the ``(len+1, 3)`` pose history."""
    ds_l = np.asarray(ds_l, dtype=float).reshape(-1)
    ds_r = np.asarray(ds_r, dtype=float).reshape(-1)
    if ds_l.shape != ds_r.shape:
        raise ValueError(f"ds_l and ds_r differ in length: {ds_l.shape} vs {ds_r.shape}")
    if not (np.all(np.isfinite(ds_l)) and np.all(np.isfinite(ds_r))):
        raise ValueError("ds_l and ds_r must be finite (found NaN or inf)")
    b = positive_scalar(wheelbase, "wheelbase")
    poses = np.empty((ds_l.size + 1, 3))
    poses[0] = finite_array(start_pose, "start_pose", (3,))
    # eq. 1 step after step, as running sums: the heading unwrapped, each chord along its mid-step heading
    ds, dtheta = 0.5 * (ds_r + ds_l), (ds_r - ds_l) / b
    theta = poses[0, 2] + np.concatenate([[0.0], np.cumsum(dtheta)])
    heading = theta[:-1] + 0.5 * dtheta
    poses[1:, 0] = poses[0, 0] + np.cumsum(ds * np.cos(heading))
    poses[1:, 1] = poses[0, 1] + np.cumsum(ds * np.sin(heading))
    poses[1:, 2] = wrap_angle(theta[1:])
    return poses


def wheel_displacements_between(start_poses: ArrayLike, end_poses: ArrayLike,
                                wheelbase: float) -> tuple[np.ndarray, np.ndarray]:
    """The wheel displacements ``(Δs_l, Δs_r)`` that carry each start pose to its end pose on one circular arc.

    ``Δθ`` from the headings, the arc length from the chord ``f`` along the mid heading,
    ``Δs = f / sinc(Δθ/2)``, and ``Δs_l,r = Δs ∓ bΔθ/2``: the limit of many small steps of eq. 1 (one step
    of eq. 1 moves the chord ``Δs`` instead, which differs by O(Δθ²)). Poses are ``(N, 3)`` arrays; the
    odometry fits compare the commanded or measured wheel motion over a window with this.
    """
    A, B = np.asarray(start_poses, dtype=float), np.asarray(end_poses, dtype=float)
    dth = wrap_angle(B[:, 2] - A[:, 2])
    mid = A[:, 2] + dth / 2
    chord = (B[:, 0] - A[:, 0]) * np.cos(mid) + (B[:, 1] - A[:, 1]) * np.sin(mid)
    arc = chord / np.sinc(dth / (2 * np.pi))           # np.sinc(x) = sin(πx)/(πx)
    half = 0.5 * float(wheelbase) * dth
    return arc - half, arc + half
