"""Angles and rigid transforms: SE(2) poses ``(x, y, θ)`` and SE(3) 4x4 homogeneous matrices."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: ArrayLike) -> float | np.ndarray:
    """Wrap an angle (or array of angles) in radians to the half-open interval (-π, π].

    ``π`` maps to ``π`` and ``-π`` maps to ``π`` too, so a bearing difference never jumps by 2π.
    """
    if isinstance(angle, float):        # the filter's scalar case; Python's % is numpy's mod, bit for bit
        return math.pi - (math.pi - angle) % _TWO_PI
    a = np.asarray(angle, dtype=float)
    out = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return float(out) if out.ndim == 0 else out


# ---------------------------------------------------------------- SE(2)
def se2_compose(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Pose ``a ⊕ b``: the pose ``b`` given in frame ``a``, expressed in ``a``'s parent frame."""
    xa, ya, ta = a
    xb, yb, tb = b
    c, s = np.cos(ta), np.sin(ta)
    return np.array([xa + c * xb - s * yb, ya + s * xb + c * yb, wrap_angle(ta + tb)])


def se2_inverse(a: ArrayLike) -> np.ndarray:
    """The pose ``⊖a`` with ``a ⊕ (⊖a) = (0, 0, 0)``."""
    x, y, t = a
    c, s = np.cos(t), np.sin(t)
    return np.array([-c * x - s * y, s * x - c * y, wrap_angle(-t)])


def se2_to_matrix(a: ArrayLike) -> np.ndarray:
    """3x3 homogeneous matrix of the pose ``(x, y, θ)``."""
    x, y, t = a
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------- SE(3)
def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def se3(rotation: ArrayLike, translation: ArrayLike) -> np.ndarray:
    """4x4 homogeneous transform from a 3x3 rotation and a 3-vector translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(rotation, dtype=float)
    T[:3, 3] = np.asarray(translation, dtype=float).reshape(3)
    return T


def se3_inverse(T: ArrayLike) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (uses Rᵀ, not a general matrix inverse)."""
    T = np.asarray(T, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    return se3(R.T, -R.T @ t)


def se3_compose(*transforms: ArrayLike) -> np.ndarray:
    """``T_1 T_2 … T_k``; e.g. ``se3_compose(T_rc, T_cm)`` is ``T_rm``."""
    out = np.eye(4)
    for T in transforms:
        out = out @ np.asarray(T, dtype=float)
    return out


def rodrigues(rvec: ArrayLike) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (OpenCV's ``rvec`` convention), without needing cv2."""
    r = np.asarray(rvec, dtype=float).reshape(3)
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return np.eye(3)
    k = r / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def se3_from_rvec_tvec(rvec: ArrayLike, tvec: ArrayLike) -> np.ndarray:
    """4x4 transform ``T_cm`` from OpenCV's ``solvePnP`` output (marker frame → camera frame)."""
    return se3(rodrigues(rvec), np.asarray(tvec, dtype=float).reshape(3))


def se2_from_se3(T: ArrayLike) -> np.ndarray:
    """Planar pose ``(x, y, yaw)`` of a 4x4 transform whose z axis is (close to) vertical."""
    T = np.asarray(T, dtype=float)
    return np.array([T[0, 3], T[1, 3], float(np.arctan2(T[1, 0], T[0, 0]))])


# ---------------------------------------------------------------- SE(2) exponential, left Jacobian, retraction
def se2_left_jacobian_terms(a: float) -> tuple[float, float]:
    """``(sin a / a, (1 − cos a) / a)``, the two entries of :func:`se2_left_jacobian` (series below 1e-6)."""
    if abs(a) < 1e-6:
        return 1.0 - a * a / 6.0, 0.5 * a
    return math.sin(a) / a, (1.0 - math.cos(a)) / a


def se2_left_jacobian(a: float) -> np.ndarray:
    """``V(a) = (sin a / a) I + ((1 − cos a) / a) J``, ``J = [[0, −1], [1, 0]]``: the translation part of
    SE(2)'s exponential (its left Jacobian's position block)."""
    s, c = se2_left_jacobian_terms(a)
    return np.array([[s, -c], [c, s]])


def se2_exp(xi: ArrayLike) -> np.ndarray:
    """SE(2)'s exponential of the tangent vector ``ξ = (ρ_x, ρ_y, a)``: the pose ``(V(a) ρ, a)``."""
    rho_x, rho_y, a = (float(v) for v in xi)
    s, c = se2_left_jacobian_terms(a)
    return np.array([s * rho_x - c * rho_y, c * rho_x + s * rho_y, wrap_angle(a)])


def se2_retract_points(qx: np.ndarray, qy: np.ndarray, dx: np.ndarray, dy: np.ndarray,
                       a: float) -> tuple[np.ndarray, np.ndarray]:
    """The right-invariant retraction ``exp(ξ) χ̂`` of a set of points rotated together with a heading.

    For points ``q`` (arrays ``qx``, ``qy``), an additive correction ``δ_q = (dx, dy)`` and a heading
    correction ``a``: ``ξ_q = δ_q − a J q``, ``q ← R(a) q + V(a) ξ_q`` (equals ``q + δ_q`` to first order).
    Returns the new ``(x, y)`` arrays; the heading itself moves by ``a``.
    """
    vs, vc = se2_left_jacobian_terms(a)
    c, s = math.cos(a), math.sin(a)
    xi_x, xi_y = dx + a * qy, dy - a * qx                  # ξ_q = δ_q − a J q
    return (c * qx - s * qy + vs * xi_x - vc * xi_y,
            s * qx + c * qy + vc * xi_x + vs * xi_y)
