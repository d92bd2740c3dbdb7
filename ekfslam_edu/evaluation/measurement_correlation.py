"""How a landmark's measurement errors correlate over time, and the coloured-noise model fitted to it.

:func:`lag_products` pairs every two sightings of the same landmark by their time apart (bins
:data:`LAG_EDGES`, seconds) and sums the products of their errors against the truth;
:func:`correlations` turns the sums of one or several robots into the correlation per bin, and
:func:`fit_coloured` fits ``ρ(lag) = f e^{−lag/τ}`` for range and bearing by least squares weighted by
√(pairs per bin) — the :class:`~ekfslam_edu.models.coloured_noise.ColouredRangeBearing` a filter uses.
Errors beyond ``clip`` (0.6 m, 0.3 rad: misreads) are left out. :func:`robot_lag_products` does it for an
MR.CLAM robot against Vicon (errors of :func:`ekfslam_edu.evaluation.mrclam_fit.measurement_residuals`).
"""

from __future__ import annotations

import numpy as np
from scipy import optimize

from ekfslam_edu.evaluation.mrclam_fit import measurement_residuals
from ekfslam_edu.models.coloured_noise import ColouredRangeBearing

LAG_EDGES = np.array([0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0])
CLIP = {"range": 0.6, "bearing": 0.3}


def lag_products(t, subject, errors: dict) -> dict:
    """``{"range"|"bearing": (bins, 4)}`` sums of ``e_i e_j, e_i², e_j², 1`` over pairs of sightings of one
    subject ``0 < t_j − t_i ≤ LAG_EDGES[-1]`` apart (``errors``: ``{"range": e_r, "bearing": e_φ}``)."""
    t, subject = np.asarray(t, dtype=float), np.asarray(subject)
    out = {}
    for key, e in errors.items():
        e = np.asarray(e, dtype=float)
        acc = np.zeros((LAG_EDGES.size - 1, 4))
        for s in np.unique(subject):
            m = (subject == s) & (np.abs(e) < CLIP[key])
            tt, ee = t[m], e[m]
            dt = tt[None, :] - tt[:, None]
            i, j = np.nonzero((dt > 0) & (dt <= LAG_EDGES[-1]))
            b = np.searchsorted(LAG_EDGES, dt[i, j], side="left") - 1
            for c, w in enumerate((ee[i] * ee[j], ee[i] ** 2, ee[j] ** 2, None)):    # None: the count
                acc[:, c] += np.bincount(b, weights=w, minlength=acc.shape[0])     # np.add.at, 2x faster
        out[key] = acc
    return out


def robot_lag_products(robot) -> dict:
    """:func:`lag_products` of an MR.CLAM robot's measurements against Vicon (trusted Vicon only)."""
    ok = robot.truth_valid(robot.meas_t)
    res = measurement_residuals(robot)
    return lag_products(robot.meas_t[ok], robot.meas_subject[ok], {"range": res["e_r"], "bearing": res["e_phi"]})


def correlations(products) -> dict:
    """``{"range"|"bearing": (ρ per bin, pairs per bin)}`` of one or several :func:`lag_products`."""
    products = list(products)
    out = {}
    for key in ("range", "bearing"):
        acc = sum(p[key] for p in products)
        with np.errstate(invalid="ignore", divide="ignore"):
            rho = acc[:, 0] / np.sqrt(acc[:, 1] * acc[:, 2])
        out[key] = (rho, acc[:, 3])
    return out


def fit_coloured(products) -> ColouredRangeBearing:
    """``f e^{−lag/τ}`` fitted to the correlations of ``products`` (bins at their geometric centres)."""
    mids = np.sqrt(LAG_EDGES[:-1] * LAG_EDGES[1:])
    mids[0] = 0.5 * LAG_EDGES[1]
    fitted = {}
    for key, (rho, n) in correlations(products).items():
        ok = n > 0
        if ok.sum() < 3:
            raise ValueError(f"coloured-noise fit: {key} errors have pairs in only {int(ok.sum())} lag bins")
        w = np.sqrt(n[ok])

        def residual(q, rho=rho[ok], w=w, lag=mids[ok]):
            f, tau = 0.99 / (1.0 + np.exp(-q[0])), np.exp(q[1])
            return w * (rho - f * np.exp(-lag / tau))
        q = optimize.least_squares(residual, [1.0, np.log(5.0)]).x
        fitted[key] = (float(0.99 / (1.0 + np.exp(-q[0]))), float(np.exp(q[1])))
    return ColouredRangeBearing(fitted["range"][0], fitted["range"][1], fitted["bearing"][0], fitted["bearing"][1])
