"""Fit :class:`~ekfslam_edu.models.odometry_noise.ForwardHeading` against Vicon, on one or several robots.

Over windows of ``window`` seconds, the true forward and heading increments (from the Vicon poses at the
window's ends, :func:`~ekfslam_edu.models.motion.wheel_displacements_between`) minus the commanded ones
are the errors ``e_s``, ``e_θ``; the model says ``e_s ~ N(0, a² S)`` and
``e_θ ~ N(0, c² S + d² Θ + e² Θ_in place)`` with ``S = Σ|Δs|``, ``Θ = Σ|Δθ|`` (driving) and
``Θ_in place`` summed over the window's steps (:func:`~ekfslam_edu.models.odometry_noise.step_terms`).
:func:`fit_forward_heading` maximises that likelihood (Nelder–Mead on log-parameters; errors beyond
``OUTLIER_Z`` σ left out, three passes, their share reported). :func:`window_z` scores a fit on windows
it was not fitted on (the variance of ``e/σ``, 1 if the model is honest). The forward error is
correlated over seconds (a speed-scale bias), so ``a`` grows with the window: the window is a choice,
made in docs/mrclam_noise_fit.md by leave-one-robot-out.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize

from ekfslam_edu.models.motion import wheel_displacements_between
from ekfslam_edu.models.odometry_noise import FORWARD_HEADING_KEYS, step_terms

OUTLIER_Z = 4.0
TERMS = ("es", "eth", "S", "TH", "TI")


def windows(robot, window: float, stream=None) -> dict:
    """Per window of ``window`` s with trusted Vicon at both ends: ``{es, eth, S, TH, TI}`` arrays."""
    s = robot.events() if stream is None else stream
    b = robot.wheelbase
    S, TH, TI = step_terms(s.ds_l, s.ds_r, b)
    cum = lambda a: np.concatenate([[0.0], np.cumsum(a)])          # noqa: E731
    cS, cT, cI = cum(S), cum(TH), cum(TI)
    cs, cth = cum(0.5 * (s.ds_l + s.ds_r)), cum((s.ds_r - s.ds_l) / b)
    starts = np.arange(s.t[0], s.t[-1] - window, window)
    ia = np.searchsorted(s.t, starts)
    ib = np.minimum(np.searchsorted(s.t, starts + window), s.t.size - 1)
    good = (ib > ia) & robot.truth_valid(s.t[ia]) & robot.truth_valid(s.t[ib])
    ia, ib = ia[good], ib[good]
    tl, tr = wheel_displacements_between(robot.truth_at(s.t[ia]), robot.truth_at(s.t[ib]), b)
    return {"es": 0.5 * (tl + tr) - (cs[ib] - cs[ia]), "eth": (tr - tl) / b - (cth[ib] - cth[ia]),
            "S": cS[ib] - cS[ia], "TH": cT[ib] - cT[ia], "TI": cI[ib] - cI[ia]}


def merge(parts) -> dict:
    """The windows of several robots as one set."""
    parts = list(parts)
    if not parts:
        raise ValueError("merge: no windows")
    return {k: np.concatenate([p[k] for p in parts]) for k in TERMS}


def variances(params: dict, w: dict):
    """The model's ``(var e_s, var e_θ)`` for windows ``w``."""
    a, c, d, e = (params[k] for k in FORWARD_HEADING_KEYS)
    return a * a * w["S"], c * c * w["S"] + d * d * w["TH"] + e * e * w["TI"]


def _fit_one(e, columns, keep_z: float):
    """ML of ``e ~ N(0, Σ_j p_j² X_j)`` over the rows with some motion; returns ``(p, share trimmed)``."""
    X = np.column_stack(columns)
    rows = X.sum(axis=1) > 1e-9
    X, e = X[rows], e[rows]
    if e.size < 10 * X.shape[1]:
        raise ValueError(f"odometry fit: only {e.size} windows with motion for {X.shape[1]} parameters")
    keep = np.ones(e.size, dtype=bool)
    p = np.full(X.shape[1], 0.05)
    for _ in range(3):
        Xk, ek = X[keep], e[keep]

        def nll(q, Xk=Xk, ek=ek):
            v = np.maximum(Xk @ np.exp(2 * q), 1e-14)
            return 0.5 * float(np.sum(np.log(v) + ek * ek / v))
        r = optimize.minimize(nll, np.log(p), method="Nelder-Mead",
                              options={"xatol": 1e-6, "fatol": 1e-6, "maxiter": 4000})
        p = np.exp(r.x)
        keep = np.abs(e) <= keep_z * np.sqrt(np.maximum(X @ (p * p), 1e-14))
    p = np.where(p < 1e-6, 0.0, p)                     # a term the data do not need
    return p, float(1.0 - keep.mean())


def fit_forward_heading(w: dict, outlier_z: float = OUTLIER_Z) -> dict:
    """Maximum-likelihood :data:`~ekfslam_edu.models.odometry_noise.FORWARD_HEADING_KEYS` on windows ``w``,
    with ``windows`` and the shares ``trimmed_forward`` / ``trimmed_heading`` left out as outliers."""
    for k in TERMS:
        if k not in w:
            raise ValueError(f"odometry fit: windows miss {k!r}")
    (a,), trim_s = _fit_one(np.asarray(w["es"], float), [np.asarray(w["S"], float)], outlier_z)
    (c, d, e), trim_t = _fit_one(np.asarray(w["eth"], float), [np.asarray(w[k], float) for k in ("S", "TH", "TI")],
                                 outlier_z)
    out = dict(zip(FORWARD_HEADING_KEYS, (float(a), float(c), float(d), float(e)), strict=True))
    out.update(windows=int(np.asarray(w["es"]).size), trimmed_forward=trim_s, trimmed_heading=trim_t)
    return out


def window_z(params: dict, w: dict) -> dict:
    """Honesty of ``params`` on windows ``w``: the median of ``(e/σ)²`` over windows with motion
    (0.455 for a Gaussian, χ²(1)'s median: robust to outliers) for the forward and the heading error."""
    vs, vt = variances(params, w)
    out = {}
    for name, e, v in (("forward", w["es"], vs), ("heading", w["eth"], vt)):
        m = v > 1e-12
        out[name] = float(np.median(e[m] ** 2 / v[m])) / 0.4549364 if m.any() else math.nan
    return out
