"""Accuracy and consistency: RMSE, NEES, NIS and χ² bounds (Bar-Shalom et al., ch. 5.4).

The χ² quantiles are computed here (regularised incomplete gamma + bisection) so the package needs
no SciPy; they match the tables to better than 1e-8.
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.geometry import wrap_angle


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


def nees(error, cov) -> float:
    """Normalised estimation error squared ``eᵀ Σ⁻¹ e`` (χ² with dim(e) dof for a consistent filter)."""
    error = np.asarray(error, dtype=float).reshape(-1)
    cov = np.asarray(cov, dtype=float)
    if not (np.all(np.isfinite(error)) and np.all(np.isfinite(cov))):
        raise ValueError("NEES/NIS: error and cov must be finite (found NaN or inf)")
    if cov.shape != (error.size, error.size):
        raise ValueError(f"cov must be {error.size}x{error.size}, got {cov.shape}")
    try:
        L = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError("cov is not positive definite; NEES is undefined") from None
    w = np.linalg.solve(L, error)
    return float(w @ w)


def nis(innovation, S) -> float:
    """Normalised innovation squared ``νᵀ S⁻¹ ν``."""
    return nees(innovation, S)


# ------------------------------------------------------------------ χ² distribution
def _lower_regularized_gamma(a: float, x: float) -> float:
    """P(a, x) by its series (x < a+1) or the continued fraction of Q (Numerical Recipes §6.2)."""
    if x <= 0:
        return 0.0
    log_prefix = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        ap = a
        for _ in range(10000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return total * math.exp(log_prefix)
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return 1.0 - math.exp(log_prefix) * h


def chi2_cdf(x: float, dof: float) -> float:
    """Cumulative distribution of χ² with ``dof`` degrees of freedom."""
    if dof <= 0:
        raise ValueError(f"dof must be > 0, got {dof}")
    return _lower_regularized_gamma(0.5 * dof, 0.5 * x)


def chi2_ppf(probability: float, dof: float) -> float:
    """Quantile of χ² with ``dof`` degrees of freedom (bisection on :func:`chi2_cdf`)."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must lie in (0, 1), got {probability}")
    if dof <= 0:
        raise ValueError(f"dof must be > 0, got {dof}")
    lo, hi = 0.0, max(1.0, dof)
    while chi2_cdf(hi, dof) < probability:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < probability:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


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
