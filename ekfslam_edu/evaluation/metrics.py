"""Accuracy and consistency: RMSE, NEES, NIS, χ² bounds and the consistency horizon (Bar-Shalom et al., ch. 5.4).

The χ² distribution and its quantile are :mod:`ekfslam_edu.models.chi2`'s (the one place they are
written, on plain floats): the numbers of :data:`scipy.stats.chi2` to 1e-12, without the import of SciPy
that every command would pay.
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.models import chi2
from ekfslam_edu.models.chi2 import chi2_ppf
from ekfslam_edu.models.geometry import wrap_angle


def _paired(estimated, truth, min_cols: int, what: str):
    """Both arrays as floats of one shape ``(…, ≥min_cols)``, finite and non-empty, else a named error."""
    est = np.asarray(estimated, dtype=float)
    tru = np.asarray(truth, dtype=float)
    if est.shape != tru.shape:
        raise ValueError(f"{what}: estimated has shape {est.shape}, truth {tru.shape}; they must match")
    if est.ndim == 0 or est.shape[-1] < min_cols or est.size == 0:
        raise ValueError(f"{what} needs arrays of shape (N, {min_cols}+), got {est.shape}")
    for name, arr in (("estimated", est), ("truth", tru)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what}: {name} contains NaN or inf")
    return est, tru


def position_rmse(estimated, truth) -> float:
    """Root-mean-square Euclidean error of ``(N, ≥2)`` positions (only x, y are used)."""
    est, tru = _paired(estimated, truth, 2, "position_rmse")
    e = est[..., :2] - tru[..., :2]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=-1))))


def heading_rmse(estimated, truth) -> float:
    """RMS of the wrapped heading error of ``(N, 3)`` poses, in radians."""
    est, tru = _paired(estimated, truth, 3, "heading_rmse")
    d = wrap_angle(est[..., 2] - tru[..., 2])
    return float(np.sqrt(np.mean(np.square(d))))


def pose_error(estimated, truth) -> np.ndarray:
    """``estimated - truth`` for poses with the heading difference wrapped."""
    est, tru = _paired(estimated, truth, 3, "pose_error")
    e = est - tru
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def nees(error, cov):
    """Normalised estimation error squared ``eᵀ Σ⁻¹ e`` (χ² with dim(e) dof for a consistent filter;
    Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4.2).

    ``error`` ``(..., d)`` and ``cov`` ``(..., d, d)`` may be stacks (then an array of NEES values is
    returned, one per stack entry); a single ``(d,)`` error gives a float.
    """
    error = np.asarray(error, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if error.ndim == 0:
        error = error.reshape(1)
    if not (np.all(np.isfinite(error)) and np.all(np.isfinite(cov))):
        raise ValueError("NEES/NIS: error and cov must be finite (found NaN or inf)")
    d = error.shape[-1]
    if cov.shape[-2:] != (d, d) or cov.shape[:-2] != error.shape[:-1]:
        raise ValueError(f"cov must be {d}x{d} per error (error shape {error.shape}), got {cov.shape}")
    try:
        L = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError("cov is not positive definite; NEES is undefined") from None
    w = np.linalg.solve(L, error[..., None])[..., 0]
    out = np.sum(w * w, axis=-1)
    return float(out) if out.ndim == 0 else out


def pose_nees(poses, pose_covs, true_poses):
    """Pose NEES ``eᵀ P⁻¹ e`` (3 dof) for stacks of poses ``(..., 3)`` and covariances ``(..., 3, 3)``.

    The heading error is wrapped (:func:`pose_error`); raises if a covariance is not positive definite.
    """
    return nees(pose_error(poses, true_poses), pose_covs)


def nis(innovation, S) -> float:
    """Normalised innovation squared ``νᵀ S⁻¹ ν`` with ``S`` of eq. 15 (Bar-Shalom et al. 2001, sec. 5.4.2)."""
    return nees(innovation, S)


# ------------------------------------------------------------------ χ² distribution
def chi2_cdf(x: float, dof: float) -> float:
    """Cumulative distribution of χ² with ``dof`` degrees of freedom (``scipy.stats.chi2.cdf``)."""
    return chi2.chi2_cdf(float(x), dof)


def chi2_bounds(dof: int, runs: int = 1, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds on the average of ``runs`` independent χ²(``dof``) values.

    ``runs`` NEES values averaged: ``runs · mean ~ χ²(runs · dof)``, so the bounds are
    ``χ²⁻¹((1∓confidence)/2, runs·dof) / runs`` (Bar-Shalom, eq. 5.4.2-8).
    """
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    tail = 0.5 * (1.0 - confidence)
    total = dof * runs
    return chi2_ppf(tail, total) / runs, chi2_ppf(1.0 - tail, total) / runs


def fraction_inside(values, lower, upper) -> float:
    """Share of finite ``values`` inside ``[lower, upper]`` (bounds may be arrays)."""
    v = np.asarray(values, dtype=float)
    lower = np.broadcast_to(np.asarray(lower, dtype=float), v.shape)
    upper = np.broadcast_to(np.asarray(upper, dtype=float), v.shape)
    ok = np.isfinite(v)
    if not np.any(ok):
        raise ValueError("fraction_inside needs at least one finite value")
    return float(np.mean((v[ok] >= lower[ok]) & (v[ok] <= upper[ok])))


def horizon(inside, window: int = 100, min_fraction: float = 0.9, steps=None):
    """First step at which fewer than ``min_fraction`` of the last ``window`` steps were inside their band.

    ``inside`` is a boolean (or NaN-able float) array over steps; NaN entries (no data) are skipped.
    ``steps`` names the steps (default ``1, 2, …``). Returns ``None`` if the fraction never drops —
    so the horizon is at least ``window``.
    """
    x = np.asarray(inside, dtype=float)
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise ValueError(f"window must be a positive integer, got {window!r}")
    steps = np.arange(1, x.size + 1) if steps is None else np.asarray(steps)
    if x.size < window:
        return None
    valid = np.isfinite(x)
    c_in = np.concatenate([[0.0], np.cumsum(np.where(valid, x, 0.0))])
    c_ok = np.concatenate([[0.0], np.cumsum(valid)])
    n_in = c_in[window:] - c_in[:-window]
    n_ok = c_ok[window:] - c_ok[:-window]
    frac = np.divide(n_in, n_ok, out=np.ones_like(n_in), where=n_ok > 0)
    bad = np.flatnonzero(frac < min_fraction)
    return None if bad.size == 0 else int(steps[bad[0] + window - 1])


def rigid_alignment_2d(source, target) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``R`` (2x2, det +1) and translation ``t`` minimising ``Σ |R sᵢ + t − tᵢ|²`` (Umeyama/Horn).

    EKF-SLAM's map frame is the start pose, so its gauge (where the origin is and which way x points)
    is free; comparing with truth in another frame needs this least-squares alignment first. Any
    number reported after it must say "aligned". Needs at least two distinct points.
    """
    src, tgt = _paired(source, target, 2, "rigid_alignment_2d")
    src, tgt = src[..., :2].reshape(-1, 2), tgt[..., :2].reshape(-1, 2)
    if len(src) < 2:
        raise ValueError(f"rigid_alignment_2d needs at least 2 point pairs, got {len(src)}")
    cs, ct = src.mean(axis=0), tgt.mean(axis=0)
    A, B = src - cs, tgt - ct
    # the optimal angle of a 2-D rotation in closed form: atan2 of the summed cross and dot products
    angle = math.atan2(float(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0])), float(np.sum(A * B)))
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    return R, ct - R @ cs


def apply_alignment_2d(R, t, points) -> np.ndarray:
    """``R p + t`` for ``(N, 2)`` points, or for ``(N, 3)`` poses (then the heading is rotated too)."""
    p = np.array(points, dtype=float)
    out = p.copy()
    out[..., :2] = p[..., :2] @ np.asarray(R).T + t
    if p.shape[-1] >= 3:
        out[..., 2] = wrap_angle(p[..., 2] + math.atan2(R[1, 0], R[0, 0]))
    return out
