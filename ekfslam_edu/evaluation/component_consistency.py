"""Honesty by component: the heading, the position and the map's shape, each judged on its own.

A pose NEES of 3 can hide a vacuous heading σ behind an overconfident position, and a world-frame
landmark NEES mostly measures how well the filter covers its own drift: where the whole map sits (its
*gauge*: a shift in x, y and a rotation) is unobservable. So each part gets its own statistic, from plain
arrays (any estimator: the filter, a smoother), each with a known value for an honest estimate:

- **heading NEES** ``e_θ² / σ_θ²`` (1 dof), and the share of samples whose ``3σ_θ ≥ 180°`` (a vacuous
  heading: any heading counts as inside);
- **position NEES** ``e_xyᵀ Σ_xy⁻¹ e_xy`` (2 dof: its mean is 2 for an honest position);
- **the map's shape**: the landmarks' joint NEES with the three gauge directions projected out, per degree
  of freedom. With ``U`` an orthonormal basis of the complement of the gauge directions (x, y, rotation
  about the estimate's centroid, linearised there), ``e' = Uᵀe``, ``P' = UᵀPU`` and
  ``NEES = e'ᵀ P'⁻¹ e' / (2N − 3)``. The truth is first rigidly aligned onto the estimate (least squares),
  so a finite rotation of the gauge leaves no second-order remnant; to first order the projection alone
  removes it;
- **landmark pairs**: the share of landmark-to-landmark differences (all pairs) whose 2-dof NEES is ≤ 9,
  i.e. inside their 3σ ellipse (98.9 % for an honest map, ``chi2.cdf(9, 2)``).

Undefined numbers are ``None`` with a reason in ``components_undefined`` (JSON has no NaN).
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.evaluation import metrics
from ekfslam_edu.evaluation.summary import well_conditioned

#: NEES of a 2-D difference inside its 3σ ellipse, and the share of honest ones: chi2.cdf(9, 2)
PAIR_THRESHOLD = 9.0
PAIR_EXPECTED = 1.0 - math.exp(-PAIR_THRESHOLD / 2.0)
#: the 3σ_θ at or beyond which a heading is vacuous
VACUOUS_3SIGMA = math.pi
KEYS = ("heading_nees_mean", "heading_vacuous_fraction", "position_nees_mean", "map_shape_nees_per_dof",
        "map_shape_dof", "landmark_pairs_fraction_in_3sigma")


def _pose_arrays(poses, pose_covs, truth):
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    covs = np.asarray(pose_covs, dtype=float)
    if covs.shape != (poses.shape[0], 3, 3):
        raise ValueError(f"pose_covs must have shape ({poses.shape[0]}, 3, 3), got {covs.shape}")
    if not np.all(np.isfinite(covs)):
        raise ValueError("pose_covs contains NaN or inf")
    if poses.shape[0] == 0:
        return np.zeros((0, 3)), covs
    return metrics.pose_error(poses, np.asarray(truth, dtype=float).reshape(-1, 3)), covs


def heading_nees(poses, pose_covs, truth) -> np.ndarray:
    """Per-sample heading NEES ``e_θ² / Σ_θθ`` (wrapped error) of the samples whose 3×3 pose covariance is
    well conditioned (the exactly known start and its rank-deficient first steps are skipped)."""
    err, covs = _pose_arrays(poses, pose_covs, truth)
    ok = well_conditioned(covs)
    return err[ok, 2] ** 2 / covs[ok, 2, 2]


def position_nees(poses, pose_covs, truth) -> np.ndarray:
    """Per-sample position NEES ``e_xyᵀ Σ_xy⁻¹ e_xy`` (2 dof) over the same samples as :func:`heading_nees`."""
    err, covs = _pose_arrays(poses, pose_covs, truth)
    ok = well_conditioned(covs)
    return np.atleast_1d(metrics.nees(err[ok, :2], covs[ok, :2, :2])) if ok.any() else np.zeros(0)


def vacuous_heading_fraction(pose_covs) -> float:
    """Share of the samples whose ``3σ_θ ≥ 180°``."""
    covs = np.asarray(pose_covs, dtype=float).reshape(-1, 3, 3)
    if covs.shape[0] == 0:
        raise ValueError("vacuous_heading_fraction needs at least one sample")
    return float(np.mean(3.0 * np.sqrt(np.maximum(covs[:, 2, 2], 0.0)) >= VACUOUS_3SIGMA))


def _map_arrays(landmarks, true_landmarks, cov):
    est = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    tru = np.asarray(true_landmarks, dtype=float).reshape(-1, 2)
    P = np.asarray(cov, dtype=float)
    n = 2 * est.shape[0]
    if tru.shape != est.shape:
        raise ValueError(f"true_landmarks has shape {tru.shape}, landmarks {est.shape}; they must match")
    if P.shape != (n, n):
        raise ValueError(f"cov must be the joint ({n}, {n}) covariance of the landmarks, got {P.shape}")
    for name, a in (("landmarks", est), ("true_landmarks", tru), ("cov", P)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or inf")
    return est, tru, 0.5 * (P + P.T)


def gauge_basis(landmarks) -> np.ndarray:
    """The ``(2N, 3)`` gauge directions of a stacked map ``[x1, y1, …]``: shift in x, shift in y, and the
    rotation about the map's centroid linearised at ``landmarks`` (``[−(y_i − ȳ), x_i − x̄]``)."""
    m = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    d = m - m.mean(axis=0)
    G = np.zeros((2 * m.shape[0], 3))
    G[0::2, 0] = 1.0
    G[1::2, 1] = 1.0
    G[0::2, 2], G[1::2, 2] = -d[:, 1], d[:, 0]
    return G


def shape_complement(landmarks) -> np.ndarray:
    """An orthonormal ``(2N, 2N − 3)`` basis ``U`` of the complement of :func:`gauge_basis` (needs N ≥ 2
    landmarks that do not all coincide)."""
    G = gauge_basis(landmarks)
    n = G.shape[0]
    if n < 4:
        raise ValueError(f"the map's shape needs at least 2 landmarks, got {n // 2}")
    Q, R = np.linalg.qr(G, mode="complete")
    if abs(R[2, 2]) <= 1e-9 * max(1.0, abs(R[0, 0])):
        raise ValueError("the landmarks coincide: the rotation about their centroid is undefined")
    return Q[:, 3:]


def shape_nees(landmarks, true_landmarks, cov) -> tuple[float, int]:
    """The map's shape NEES per degree of freedom and the degrees of freedom ``2N − 3``.

    ``landmarks``, ``true_landmarks`` ``(N, 2)`` in the same order, ``cov`` their joint ``(2N, 2N)``
    covariance. The truth is aligned onto the estimate (rigid, least squares), then error and covariance
    are projected onto the complement ``U`` of the gauge: ``e'ᵀ (UᵀPU)⁻¹ e' / (2N − 3)``. ``ValueError``
    if the projected covariance is not positive definite.
    """
    est, tru, P = _map_arrays(landmarks, true_landmarks, cov)
    U = shape_complement(est)
    R, t = metrics.rigid_alignment_2d(tru, est)
    e = (est - metrics.apply_alignment_2d(R, t, tru)).reshape(-1)
    dof = U.shape[1]
    return float(metrics.nees(U.T @ e, U.T @ P @ U)) / dof, dof


def pair_nees(landmarks, true_landmarks, cov) -> np.ndarray:
    """NEES (2 dof) of every landmark-to-landmark difference ``(m_i − m_j) − (t_i − t_j)`` with covariance
    ``P_ii + P_jj − P_ij − P_ji``, for all pairs ``i < j`` (in ``np.triu_indices`` order)."""
    est, tru, P = _map_arrays(landmarks, true_landmarks, cov)
    i, j = np.triu_indices(est.shape[0], k=1)
    d = (est[i] - est[j]) - (tru[i] - tru[j])
    blocks = P.reshape(est.shape[0], 2, est.shape[0], 2).transpose(0, 2, 1, 3)     # blocks[a, b] = P_ab
    C = blocks[i, i] + blocks[j, j] - blocks[i, j] - blocks[j, i]
    return np.atleast_1d(metrics.nees(d, C)) if i.size else np.zeros(0)


def summarize_components(*, poses=None, pose_covs=None, truth=None, landmarks=None, true_landmarks=None,
                         landmark_cov=None) -> dict:
    """The component statistics as plain JSON values (keys :data:`KEYS` and ``components_undefined``).

    ``poses``, ``pose_covs``, ``truth`` ``(K, 3)``, ``(K, 3, 3)``, ``(K, 3)``: the samples to judge.
    ``landmarks``, ``true_landmarks`` ``(N, 2)`` in the same order and ``landmark_cov`` their joint
    ``(2N, 2N)`` covariance. Keys:

    ``heading_nees_mean`` (1 for an honest heading), ``heading_vacuous_fraction`` (share of the samples
    with 3σ_θ ≥ 180°), ``position_nees_mean`` (2 dof: 2 when honest), ``map_shape_nees_per_dof``
    (1 when honest), ``map_shape_dof`` (2N − 3), ``landmark_pairs_fraction_in_3sigma`` (98.9 % when
    honest). A number that cannot be computed is ``None`` and ``components_undefined[key]`` says why.
    """
    out = dict.fromkeys(KEYS)
    why = {}
    if poses is None or truth is None or len(poses) == 0:
        for k in KEYS[:3]:
            why[k] = "no pose samples with truth"
    else:
        out["heading_vacuous_fraction"] = vacuous_heading_fraction(pose_covs)
        h, p = heading_nees(poses, pose_covs, truth), position_nees(poses, pose_covs, truth)
        if h.size:
            out["heading_nees_mean"], out["position_nees_mean"] = float(h.mean()), float(p.mean())
        else:
            for k in ("heading_nees_mean", "position_nees_mean"):
                why[k] = "no sample has a well-conditioned pose covariance"
    n = 0 if landmarks is None else len(landmarks)
    if n < 2:
        for k in KEYS[3:]:
            why[k] = f"needs at least 2 mapped landmarks with truth, got {n}"
    else:
        try:
            out["map_shape_nees_per_dof"], out["map_shape_dof"] = shape_nees(landmarks, true_landmarks,
                                                                            landmark_cov)
        except ValueError as exc:
            why["map_shape_nees_per_dof"] = why["map_shape_dof"] = str(exc)
        try:
            out["landmark_pairs_fraction_in_3sigma"] = float(
                np.mean(pair_nees(landmarks, true_landmarks, landmark_cov) <= PAIR_THRESHOLD))
        except ValueError as exc:
            why["landmark_pairs_fraction_in_3sigma"] = str(exc)
    for k, v in out.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k], why[k] = None, "not finite"
    out["components_undefined"] = why
    return out
