"""Differential-drive odometry (Siegwart et al.): the motion model of the course, eq. 1-4.

Every function returns its value together with the Jacobians the EKF needs.
Control vectors are ordered ``u = [Δs_r, Δs_l]`` (right wheel first), as in eq. 4.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu._validate import finite_array, finite_scalar, nonnegative_scalar, positive_scalar
from ekfslam_edu.geometry import wrap_angle


def wheel_displacements(delta_ticks_l, delta_ticks_r, k_l: float, k_r: float):
    """Encoder tick increments → wheel displacements in metres: ``Δs_l/r = k_l/r · Δe_l/r``.

    ``k_l`` and ``k_r`` are metres per tick (2π·wheel radius / ticks per revolution).
    Works on scalars or arrays of increments.
    """
    k_l = positive_scalar(k_l, "k_l")
    k_r = positive_scalar(k_r, "k_r")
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


def odometry_step(pose, ds_l, ds_r, wheelbase):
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
        ``∂ξ'/∂[Δs_r, Δs_l]``.                                        (eq. 4)
    """
    x, y, theta = finite_array(pose, "pose", (3,))
    ds_l = finite_scalar(ds_l, "ds_l")
    ds_r = finite_scalar(ds_r, "ds_r")
    b = positive_scalar(wheelbase, "wheelbase")

    ds = 0.5 * (ds_r + ds_l)
    dtheta = (ds_r - ds_l) / b
    heading = theta + 0.5 * dtheta  # the chord's direction: mid-step heading
    c, s = np.cos(heading), np.sin(heading)

    new_pose = np.array([x + ds * c, y + ds * s, wrap_angle(theta + dtheta)])

    G_xi = np.array([[1.0, 0.0, -ds * s],
                     [0.0, 1.0, ds * c],
                     [0.0, 0.0, 1.0]])
    # d(ds)/d(ds_r) = d(ds)/d(ds_l) = 1/2;  d(heading)/d(ds_r) = -d(heading)/d(ds_l) = 1/(2b)
    a = ds / (2.0 * b)
    G_u = np.array([[0.5 * c - a * s, 0.5 * c + a * s],
                    [0.5 * s + a * c, 0.5 * s - a * c],
                    [1.0 / b, -1.0 / b]])
    return new_pose, G_xi, G_u


def control_covariance(ds_l, ds_r, k):
    """Control noise ``Σ_u = diag((k Δs_r)², (k Δs_l)²)`` (ordered like ``u = [Δs_r, Δs_l]``).

    ``k`` is the dimensionless error growth: the standard deviation of a wheel's displacement is
    ``k`` times the displacement, so a robot standing still is certain of standing still.
    """
    ds_l = finite_scalar(ds_l, "ds_l")
    ds_r = finite_scalar(ds_r, "ds_r")
    k = nonnegative_scalar(k, "k")
    return np.diag([(k * ds_r) ** 2, (k * ds_l) ** 2])


def dead_reckoning(start_pose, ds_l, ds_r, wheelbase) -> np.ndarray:
    """Integrate eq. 1 over arrays of wheel displacements; returns the ``(len+1, 3)`` pose history."""
    ds_l = np.asarray(ds_l, dtype=float).reshape(-1)
    ds_r = np.asarray(ds_r, dtype=float).reshape(-1)
    if ds_l.shape != ds_r.shape:
        raise ValueError(f"ds_l and ds_r differ in length: {ds_l.shape} vs {ds_r.shape}")
    poses = np.empty((ds_l.size + 1, 3))
    poses[0] = finite_array(start_pose, "start_pose", (3,))
    for i in range(ds_l.size):
        poses[i + 1] = odometry_step(poses[i], ds_l[i], ds_r[i], wheelbase)[0]
    return poses
