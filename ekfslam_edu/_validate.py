"""Small argument checks shared by the package: bad input must fail loudly, naming the argument."""

from __future__ import annotations

import numbers

import numpy as np


def finite_scalar(value, name: str) -> float:
    """Return ``value`` as a float, or raise naming ``name`` if it is not a finite real number."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 0 and arr.shape != (1,):
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}")
    out = float(arr.reshape(()))
    if not np.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def nonnegative_scalar(value, name: str) -> float:
    out = finite_scalar(value, name)
    if out < 0:
        raise ValueError(f"{name} must be >= 0, got {out}")
    return out


def positive_scalar(value, name: str) -> float:
    out = finite_scalar(value, name)
    if out <= 0:
        raise ValueError(f"{name} must be > 0, got {out}")
    return out


def finite_array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``value`` as a float array of exactly ``shape`` with finite entries, else raise."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be numeric with shape {shape}: {exc}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def covariance(value, name: str, size: int, strict: bool = False) -> np.ndarray:
    """Return a symmetric positive semi-definite (``strict``: definite) ``size``x``size`` matrix, else raise."""
    arr = finite_array(value, name, (size, size))
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-12 * scale):
        raise ValueError(f"{name} must be symmetric")
    eig_min = float(np.min(np.linalg.eigvalsh(arr))) if size else 0.0
    if strict and eig_min <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {eig_min:.3g})")
    if eig_min < -1e-12 * scale:
        raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {eig_min:.3g})")
    return 0.5 * (arr + arr.T)
