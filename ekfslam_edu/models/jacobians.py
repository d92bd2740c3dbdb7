"""One finite-difference Jacobian checker for every model in the package (and the learners' own)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.models.geometry import wrap_angle


def numerical_jacobian(f: Callable, x0: ArrayLike, eps: float = 1e-6, angle_outputs: Sequence[int] = ()) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``x0``.

    ``f`` maps a 1-D float array to a 1-D array (only its value is used). Output components listed in
    ``angle_outputs`` are angles: their differences are wrapped, so a heading near ±π does not produce
    a spurious 2π/eps entry.
    """
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    f0 = np.asarray(f(x0), dtype=float).reshape(-1)
    J = np.empty((f0.size, x0.size))
    angle_outputs = list(angle_outputs)
    for j in range(x0.size):
        step = np.zeros_like(x0)
        step[j] = eps
        diff = np.asarray(f(x0 + step), dtype=float).reshape(-1) - np.asarray(f(x0 - step), dtype=float).reshape(-1)
        if angle_outputs:
            diff[angle_outputs] = wrap_angle(diff[angle_outputs])
        J[:, j] = diff / (2.0 * eps)
    return J


def jacobian_error(f: Callable, J_analytic: ArrayLike, x0: ArrayLike, eps: float = 1e-6,
                   angle_outputs: Sequence[int] = ()) -> float:
    """Largest absolute difference between an analytic Jacobian and the central-difference one."""
    J_num = numerical_jacobian(f, x0, eps=eps, angle_outputs=angle_outputs)
    J_analytic = np.asarray(J_analytic, dtype=float)
    if J_analytic.shape != J_num.shape:
        raise ValueError(f"analytic Jacobian has shape {J_analytic.shape}, finite differences give {J_num.shape}")
    return float(np.max(np.abs(J_analytic - J_num)))


def assert_jacobian(f: Callable, J_analytic: ArrayLike, x0: ArrayLike, name: str = "Jacobian", tol: float = 1e-6,
                    eps: float = 1e-6, angle_outputs: Sequence[int] = ()) -> None:
    """Raise ``AssertionError`` naming the worst entry if ``J_analytic`` disagrees with finite differences."""
    J_num = numerical_jacobian(f, x0, eps=eps, angle_outputs=angle_outputs)
    J_analytic = np.asarray(J_analytic, dtype=float)
    if J_analytic.shape != J_num.shape:
        raise AssertionError(f"{name}: shape {J_analytic.shape}, expected {J_num.shape}")
    err = np.abs(J_analytic - J_num)
    i, j = np.unravel_index(int(np.argmax(err)), err.shape)
    if err[i, j] > tol:
        raise AssertionError(
            f"{name}: entry [{i}, {j}] is {J_analytic[i, j]:.6g}, finite differences give {J_num[i, j]:.6g} "
            f"(error {err[i, j]:.2g} > {tol:g})")
