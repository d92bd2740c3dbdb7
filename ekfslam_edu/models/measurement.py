"""The range-bearing observation of a floor marker: eq. 10-13 and 16-20.

A landmark ``m = (m_x, m_y)`` is seen from the robot pose ``ξ = (x, y, θ)`` as ``z = (r, φ)``.
Every model returns its value and its Jacobians. The public functions check their arguments; the
``_``-prefixed kernels do the same arithmetic unchecked, for the filter, which checks once.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.util.validate import finite_array, finite_scalar, nonnegative_scalar
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.noise import RangeBearing

#: Ranges below this (metres) are rejected: the bearing of a landmark under the robot is undefined.
MIN_RANGE = 1e-9


def range_bearing(x: float, y: float) -> tuple[float, float]:
    """A marker at ``(x, y)`` in the robot frame → ``r = √(x²+y²)``, ``φ = atan2(y, x)``.

    (Unnumbered in the article, between eq. 8 and eq. 10: the translation of ``T_rm``.)
    """
    x = finite_scalar(x, "x")
    y = finite_scalar(y, "y")
    r = math.hypot(x, y)
    if r < MIN_RANGE:
        raise ValueError("the marker is at the robot's origin: range is zero and the bearing undefined")
    return r, math.atan2(y, x)


def observe(pose: ArrayLike, landmark: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Predicted observation ``ẑ = h(ξ, m)`` (eq. 11-12, 16) and its Jacobian ``H_ν`` (eq. 13).

    Returns
    -------
    z_hat : (2,) ndarray
        ``[√q, atan2(δ_y, δ_x) - θ]`` with ``δ = m - (x, y)``, ``q = δᵀδ``; bearing wrapped to (-π, π].
    H_nu : (2, 5) ndarray
        ``∂h/∂[x, y, θ, m_x, m_y]`` =
        ``(1/q) [[-√q δ_x, -√q δ_y, 0, √q δ_x, √q δ_y], [δ_y, -δ_x, -q, -δ_y, δ_x]]``.
    """
    pose = finite_array(pose, "pose", (3,))
    landmark = finite_array(landmark, "landmark", (2,))
    dx, dy = landmark[0] - pose[0], landmark[1] - pose[1]
    if dx * dx + dy * dy < MIN_RANGE ** 2:
        raise ValueError("landmark coincides with the robot position: range is zero, h is not differentiable")
    return observe_unchecked(pose, landmark)


def observe_unchecked(pose: ArrayLike, landmark: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """:func:`observe` without the argument checks (the caller guarantees a nonzero range)."""
    x, y, theta = pose
    dx, dy = float(landmark[0] - x), float(landmark[1] - y)
    q = dx * dx + dy * dy
    r = math.sqrt(q)
    z_hat = np.array([r, wrap_angle(math.atan2(dy, dx) - float(theta))])
    H_nu = np.array([[-dx / r, -dy / r, 0.0, dx / r, dy / r],
                     [dy / q, -dx / q, -1.0, -dy / q, dx / q]])
    return z_hat, H_nu


def observe_batch(poses: ArrayLike, landmarks: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """eq. 11-12 on arrays (no Jacobians): ``poses (..., 3)``, ``landmarks (N, 2)`` → ``r, φ`` of shape ``(..., N)``."""
    poses = np.asarray(poses, dtype=float)[..., None, :]
    landmarks = np.asarray(landmarks, dtype=float)
    dx = landmarks[:, 0] - poses[..., 0]
    dy = landmarks[:, 1] - poses[..., 1]
    return np.hypot(dx, dy), wrap_angle(np.arctan2(dy, dx) - poses[..., 2])


def measurement_noise(r: float, phi: float, k_r: float, k_phi: float, sigma_r_min: float = 0.0,
                      sigma_phi_min: float = 0.0) -> np.ndarray:
    """Measurement noise ``Q = diag(σ_r², σ_φ²)``: eq. 10 with optional floors.

    ``σ_r = max(k_r r, σ_r,min)``, ``σ_φ = max(k_φ |φ|, σ_φ,min)`` with ``φ`` wrapped to (-π, π] first
    (a bearing of −0.3 and one of −0.3 + 2π are the same direction and get the same noise). With both
    floors 0 this is eq. 10 exactly — and then ``σ_φ = 0`` for a marker straight ahead (φ = 0): the
    filter would treat that bearing as perfect. The floors exist to prevent this overconfidence.
    """
    r = finite_scalar(r, "r")
    if r <= 0:
        raise ValueError(f"r must be > 0, got {r}")
    return measurement_noise_unchecked(r, wrap_angle(finite_scalar(phi, "phi")), nonnegative_scalar(k_r, "k_r"),
                              nonnegative_scalar(k_phi, "k_phi"), nonnegative_scalar(sigma_r_min, "sigma_r_min"),
                              nonnegative_scalar(sigma_phi_min, "sigma_phi_min"))


def measurement_noise_unchecked(r: float, phi: float, k_r: float, k_phi: float, sigma_r_min: float,
                                sigma_phi_min: float) -> np.ndarray:
    """:func:`measurement_noise` with ``r``, ``phi`` unchecked (``phi`` wrapped): :class:`RangeBearing`'s ``cov``."""
    return RangeBearing(k_r, k_phi, sigma_r_min, sigma_phi_min).cov_unchecked(r, phi)


def noise_std_batch(r: ArrayLike, phi: ArrayLike, k_r: float, k_phi: float, sigma_r_min: float,
                    sigma_phi_min: float) -> tuple[np.ndarray, np.ndarray]:
    """eq. 10 with floors on arrays: ``σ_r = max(k_r r, σ_r,min)``, ``σ_φ = max(k_φ|φ|, σ_φ,min)`` (φ wrapped)."""
    return RangeBearing(k_r, k_phi, sigma_r_min, sigma_phi_min).std(r, phi)


def inverse_observe(pose: ArrayLike, r: float, phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """New landmark from one observation (eq. 17, 19-20): ``m = g(ξ, z)``, ``G_p = ∂g/∂ξ``, ``G_z = ∂g/∂z``.

    ``m = [x + r cos(θ+φ), y + r sin(θ+φ)]``.
    The landmark covariance is then ``Σ_m = G_p Σ_ξ G_pᵀ + G_z Q G_zᵀ`` (eq. 18) and its
    cross-covariance with the old state ``Σ_mx = G_p Σ_ξ,·`` (unnumbered).
    """
    pose = finite_array(pose, "pose", (3,))
    r = finite_scalar(r, "r")
    if r <= 0:
        raise ValueError(f"r must be > 0, got {r}")
    return inverse_observe_unchecked(pose, r, finite_scalar(phi, "phi"))


def inverse_observe_unchecked(pose: ArrayLike, r: float, phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`inverse_observe` without the argument checks."""
    x, y, theta = pose
    c, s = math.cos(theta + phi), math.sin(theta + phi)
    landmark = np.array([x + r * c, y + r * s])
    G_p = np.array([[1.0, 0.0, -r * s],
                    [0.0, 1.0, r * c]])
    G_z = np.array([[c, -r * s],
                    [s, r * c]])
    return landmark, G_p, G_z
