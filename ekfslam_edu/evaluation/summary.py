"""The numbers of one SLAM run against its ground truth — from plain arrays, for any data source.

:func:`summarize_estimate` takes what every run produces (the filtered poses and their covariances, dead
reckoning, the map and its covariances, the true poses and map, the NIS values, the counts) and returns
the summary both ``run`` commands print and write with ``--json`` (the room run in
:mod:`ekfslam_edu.runs.pipeline`, an MR.CLAM run likewise). Every value is a plain JSON type; a number that
cannot be computed (no truth, nothing mapped) is ``None`` (``null`` in JSON). The keys are listed in
:func:`summarize_estimate`'s docstring.
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.evaluation import metrics


def _none_if_nan(x):
    return None if x is None or not math.isfinite(x) else float(x)


def well_conditioned(covs: np.ndarray) -> np.ndarray:
    """Which symmetric 3×3 covariances ``(N, 3, 3)`` are well conditioned: smallest eigenvalue > 1e-9 × largest.

    Most samples are decided in closed form: if the leading minors are positive (positive definite) and
    ``det / trace³ > 1e-7``, then ``λ_min / λ_max ≥ det / λ_max³ ≥ det / trace³`` passes with a wide margin;
    only the others (the exactly known start, rank-deficient steps) go through ``eigvalsh``. The same
    answer as ``eigvalsh`` on every sample, a small fraction of its cost.
    """
    covs = np.asarray(covs, dtype=float)
    n = covs.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    a, b, c = covs[:, 0, 0], covs[:, 1, 1], covs[:, 2, 2]
    d, e, f = covs[:, 0, 1], covs[:, 0, 2], covs[:, 1, 2]
    minor2 = a * b - d * d
    det = a * (b * c - f * f) - d * (d * c - f * e) + e * (d * f - b * e)
    trace = a + b + c
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        sure = (a > 0) & (minor2 > 0) & (det > 0) & (det > 1e-7 * trace ** 3)
    out = sure.copy()
    rest = np.flatnonzero(~sure)
    if rest.size:
        eig = np.linalg.eigvalsh(covs[rest])
        out[rest] = eig[:, 0] > 1e-9 * np.maximum(eig[:, -1], 1e-300)
    return out


def _pose_nees(err: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Per-sample NEES ``eᵀ Σ⁻¹ e`` of the samples whose covariance is well conditioned."""
    if covs.shape[0] == 0:
        return np.zeros(0)
    usable = well_conditioned(covs)
    e, C = err[usable], covs[usable]
    if e.shape[0] == 0:
        return np.zeros(0)
    return np.einsum("ni,ni->n", e, np.linalg.solve(C, e[..., None])[..., 0])


def summarize_estimate(*, poses, pose_covs, dead_reckoning, landmarks: dict, landmark_covs: dict,
                       truth=None, true_landmarks: dict | None = None, nis=(), observations: int = 0,
                       rejected: int = 0, seconds: float = 0.0) -> dict:
    """The summary of one run (its keys under Returns).

    Parameters
    ----------
    poses, pose_covs, dead_reckoning : (N, 3), (N, 3, 3), (N, 3)
        The filtered pose and its covariance at every sample, and dead reckoning at the same samples.
    landmarks, landmark_covs : dict
        The final map ``{id: (2,)}`` and its ``{id: (2, 2)}`` covariances.
    truth : (N, 3), optional
        The true pose at the same samples (``None``: every pose number is ``None``).
    true_landmarks : dict, optional
        The true map ``{id: (2,)}`` (``None``: every landmark number is ``None``).
    nis : sequence of float
        NIS of the accepted re-observations.
    observations, rejected : int
        Observations given to the filter; re-observations rejected by the gate.
    seconds : float
        Wall time of the filter.

    Returns
    -------
    dict
        These keys:

        ``markers_mapped``, ``markers_total``
            landmarks in the map whose id is in the true map; landmarks in the true map.
        ``unknown_ids``
            ids in the map that are not in the true map.
        ``landmark_rmse_m``, ``landmark_max_error_m``
            RMS and largest distance between mapped and true landmarks, **as estimated** (no alignment).
        ``landmark_rmse_aligned_m``, ``landmark_max_error_aligned_m``
            the same **after** the least-squares rigid 2-D transform of the map onto the truth
            (:func:`metrics.rigid_alignment_2d`; the map frame's gauge is free). Needs ≥ 2 mapped landmarks.
        ``landmark_nees_mean``, ``landmark_fraction_in_3sigma``
            NEES (2 dof) of each mapped landmark at the end, its mean (2 when consistent) and the fraction ≤ 9.
        ``pose_rmse_m``, ``pose_rmse_aligned_m``, ``heading_rmse_rad``, ``final_position_error_m``
            SLAM trajectory against truth as estimated, and with the map's alignment applied (one gauge for the
            whole estimate).
        ``dead_reckoning_rmse_m``, ``dead_reckoning_final_position_error_m``, ``dead_reckoning_heading_rmse_rad``
            the same odometry integrated without updates.
        ``observations``, ``rejected``
            observations the filter was given (new landmarks included), re-observations the χ² gate rejected.
        ``nis_mean``, ``nis_fraction_in_95``
            NIS of the accepted re-observations: mean (2 when consistent), fraction inside the two-sided 95 %
            χ²(2) bounds (``nis_bounds_95``).
        ``pose_nees_mean``, ``pose_nees_fraction_in_95``
            NEES (3 dof) of the filtered pose at every sample whose covariance is well conditioned (the exactly
            known start and its rank-deficient first steps are skipped): mean (3 when consistent) and the
            fraction inside the two-sided 95 % χ²(3) bounds.
        ``seconds``
            wall time of the filter run.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    pose_covs = np.asarray(pose_covs, dtype=float).reshape(-1, 3, 3)
    dr = np.asarray(dead_reckoning, dtype=float).reshape(-1, 3)
    nis = np.asarray(nis, dtype=float).reshape(-1)
    true_landmarks = true_landmarks if true_landmarks is not None else {}
    mapped = sorted(i for i in landmarks if i in true_landmarks)
    est = np.array([landmarks[i] for i in mapped], dtype=float).reshape(-1, 2)
    tru = np.array([true_landmarks[i] for i in mapped], dtype=float).reshape(-1, 2)
    err = np.hypot(*(est - tru).T) if mapped else np.zeros(0)
    R = t = None
    err_al = None
    if len(mapped) >= 2:
        R, t = metrics.rigid_alignment_2d(est, tru)
        err_al = np.hypot(*(metrics.apply_alignment_2d(R, t, est) - tru).T)
    lm_nees = np.array([metrics.nees(est[k] - tru[k], landmark_covs[i]) for k, i in enumerate(mapped)])
    lo, hi = metrics.chi2_bounds(2, 1, 0.95)
    plo, phi = metrics.chi2_bounds(3, 1, 0.95)
    s = {
        "markers_mapped": len(mapped),
        "markers_total": len(true_landmarks),
        "unknown_ids": sorted(int(i) for i in set(landmarks) - set(true_landmarks)),
        "landmark_rmse_m": float(np.sqrt(np.mean(err ** 2))) if mapped else None,
        "landmark_max_error_m": float(err.max()) if mapped else None,
        "landmark_rmse_aligned_m": float(np.sqrt(np.mean(err_al ** 2))) if err_al is not None else None,
        "landmark_max_error_aligned_m": float(err_al.max()) if err_al is not None else None,
        "landmark_nees_mean": float(lm_nees.mean()) if mapped else None,
        "landmark_fraction_in_3sigma": float(np.mean(lm_nees <= 9.0)) if mapped else None,
        "pose_rmse_m": None, "pose_rmse_aligned_m": None, "heading_rmse_rad": None,
        "final_position_error_m": None,
        "dead_reckoning_rmse_m": None, "dead_reckoning_heading_rmse_rad": None,
        "dead_reckoning_final_position_error_m": None,
        "observations": int(observations),
        "rejected": int(rejected),
        "nis_mean": float(nis.mean()) if nis.size else None,
        "nis_fraction_in_95": metrics.fraction_inside(nis, lo, hi) if nis.size else None,
        "nis_bounds_95": [lo, hi],
        "pose_nees_mean": None, "pose_nees_fraction_in_95": None,
        "seconds": float(seconds),
    }
    if truth is not None and poses.shape[0]:
        truth = np.asarray(truth, dtype=float).reshape(-1, 3)
        s["pose_rmse_m"] = metrics.position_rmse(poses, truth)
        if R is not None:
            s["pose_rmse_aligned_m"] = metrics.position_rmse(metrics.apply_alignment_2d(R, t, poses[:, :2]),
                                                             truth[:, :2])
        s["heading_rmse_rad"] = metrics.heading_rmse(poses, truth)
        s["final_position_error_m"] = float(np.hypot(*(poses[-1, :2] - truth[-1, :2])))
        s["dead_reckoning_rmse_m"] = metrics.position_rmse(dr, truth)
        s["dead_reckoning_heading_rmse_rad"] = metrics.heading_rmse(dr, truth)
        s["dead_reckoning_final_position_error_m"] = float(np.hypot(*(dr[-1, :2] - truth[-1, :2])))
        nees = _pose_nees(metrics.pose_error(poses, truth), pose_covs)
        if nees.size:
            s["pose_nees_mean"] = float(nees.mean())
            s["pose_nees_fraction_in_95"] = metrics.fraction_inside(nees, plo, phi)
    return {k: (_none_if_nan(v) if isinstance(v, float) else v) for k, v in s.items()}
