"""Compatibility of observations with the map: are they the landmarks we predict? (Probabilistic Robotics 10.3).

The statistics every association rule (:mod:`ekfslam_edu.association.rules`) decides with:

- the innovation ``ν = z − ẑ`` of an observation against a landmark's predicted observation
  ``(ẑ, S)`` (eq. 12-16) and its Mahalanobis distance ``d² = νᵀ S⁻¹ ν`` (:func:`mahalanobis2`),
  χ²(2)-distributed when the pairing is right — *individual compatibility*, the gate
  ``d² ≤ χ²₂(p)`` (:func:`chi2_threshold`);
- :class:`MapPrediction`: every landmark's ``ẑ_j`` and the joint covariance ``H Σ Hᵀ`` of all of
  them, whose off-diagonal blocks carry the correlation through the shared robot pose; from it the
  ``d²`` of every observation-landmark pair, their Gaussian log-likelihoods (what the likelihood-ratio
  ambiguity test compares), and a hypothesis' *joint compatibility*: the joint NIS ``D²`` of its
  stacked innovation, χ²(2k) for k right pairings (Neira & Tardós, IEEE T-RA 17(6), 2001).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.models.chi2 import chi2_ppf
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.measurement import observe_unchecked


def chi2_threshold(probability: float, dof: int) -> float:
    """The gate on ``d²`` (or on a joint ``D²`` with ``dof = 2k``): a correct pairing passes it with ``probability``.

    The χ²(``dof``) quantile, :func:`ekfslam_edu.models.chi2.chi2_ppf` (the one place it is written).
    """
    return chi2_ppf(probability, dof)


def mahalanobis2(z: ArrayLike, z_hat: ArrayLike, S: ArrayLike) -> float:
    """``d² = νᵀ S⁻¹ ν`` with ``ν = z − ẑ``, its bearing wrapped to (−π, π] (eq. 15's innovation).

    χ²(2)-distributed when ``z`` really is an observation of the landmark predicted as ``(ẑ, S)``.
    """
    nu = np.asarray(z, dtype=float) - np.asarray(z_hat, dtype=float)
    nu[1] = wrap_angle(nu[1])
    return float(nu @ np.linalg.solve(np.asarray(S, dtype=float), nu))


@dataclass(frozen=True)
class MapPrediction:
    """Every mapped landmark's predicted observation and the joint covariance of all of them.

    ``z_hat[j]`` = ``h(ξ, m_j)`` (eq. 12, 16); ``HPH`` = ``H Σ Hᵀ`` for the stacked Jacobian
    ``H = [H_1; …; H_N]`` with ``H_j = H_ν,j F_j`` (eq. 13-14), a ``2N x 2N`` matrix whose off-diagonal
    blocks are the correlations between predictions through the shared robot pose and map. The joint
    innovation covariance of a hypothesis pairing observations ``i`` with landmarks ``j_i`` is the
    sub-block of ``HPH`` for ``j_1 … j_k`` plus ``blockdiag(Q_i)``.
    """

    ids: list
    z_hat: np.ndarray     # (N, 2)
    HPH: np.ndarray       # (2N, 2N)

    @classmethod
    def of(cls, slam: EKFSLAM) -> MapPrediction:
        ids = slam.landmark_ids
        rows = getattr(slam, "observation_rows", None)   # a filter with more to its observation model (its errors)
        model = [rows(mid) for mid in ids] if rows is not None else None
        mu, P = slam.mean, slam.cov
        N = len(ids)
        H = np.zeros((2 * N, mu.size))
        z_hat = np.empty((N, 2))
        for j, mid in enumerate(ids):
            if model is not None:
                z_hat[j], H[2 * j:2 * j + 2] = model[j]
                continue
            i = slam.index(mid)
            z_hat[j], H_nu = observe_unchecked(mu[:3], mu[i:i + 2])     # eq. 12, 16 and eq. 13
            H[2 * j:2 * j + 2, :3] = H_nu[:, :3]                         # F_j (eq. 14): the robot block ...
            H[2 * j:2 * j + 2, i:i + 2] = H_nu[:, 3:]                    # ... and landmark j's
        HPH = H @ P @ H.T
        return cls(ids, z_hat, 0.5 * (HPH + HPH.T))

    def innovations(self, z: np.ndarray) -> np.ndarray:
        """``ν_ij = z_i - ẑ_j`` for observations ``z`` (M, 2): shape (M, N, 2), bearings wrapped."""
        nu = z[:, None, :] - self.z_hat[None, :, :]
        nu[..., 1] = wrap_angle(nu[..., 1])
        return nu

    def _individual(self, z: np.ndarray, Q: np.ndarray):
        """``(d²_ij, S_ij)`` for every observation i and landmark j: shapes (M, N) and (M, N, 2, 2)."""
        N = len(self.ids)
        blocks = np.stack([self.HPH[2 * j:2 * j + 2, 2 * j:2 * j + 2] for j in range(N)])   # (N, 2, 2)
        S = blocks[None, :, :, :] + Q[:, None, :, :]                                       # (M, N, 2, 2)
        nu = self.innovations(z)
        return np.einsum("mni,mnij,mnj->mn", nu, np.linalg.inv(S), nu), S

    def mahalanobis(self, z: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Individual ``d²_ij = ν_ijᵀ S_ij⁻¹ ν_ij`` with ``S_ij = H_j Σ H_jᵀ + Q_i``: shape (M, N)."""
        if not self.ids:
            return np.empty((z.shape[0], 0))
        return self._individual(z, Q)[0]

    def log_likelihoods(self, z: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """``ℓ_ij = −½ (d²_ij + ln det S_ij)`` (the Gaussian log-likelihood up to a shared constant): (M, N).

        What the likelihood-ratio ambiguity test compares; ``d²`` alone would ignore that a landmark
        with a wide ``S`` explains any observation poorly (Blackman & Popoli 1999, 6.2).
        """
        if not self.ids:
            return np.empty((z.shape[0], 0))
        d2, S = self._individual(z, Q)
        return -0.5 * (d2 + np.log(np.linalg.det(S)))

    def _joint(self, pairs, z: np.ndarray, Q: np.ndarray):
        """Joint ``D²`` of ``pairs`` (k ≥ 1) and the Cholesky factor ``L`` of their joint ``S``."""
        k = len(pairs)
        idx = np.array([[2 * j, 2 * j + 1] for _, j in pairs]).reshape(-1)
        S = self.HPH[np.ix_(idx, idx)].copy()
        nu = np.empty(2 * k)
        for a, (i, j) in enumerate(pairs):
            S[2 * a:2 * a + 2, 2 * a:2 * a + 2] += Q[i]
            d = z[i] - self.z_hat[j]
            nu[2 * a:2 * a + 2] = d[0], wrap_angle(d[1])
        L = np.linalg.cholesky(S)
        w = np.linalg.solve(L, nu)
        return float(w @ w), L

    def joint_nis(self, pairs: Sequence[tuple[int, int]], z: np.ndarray, Q: np.ndarray) -> float:
        """Joint ``D² = νᵀ S⁻¹ ν`` of the stacked innovation of ``pairs`` [(obs i, landmark slot j)].

        ``S`` is the full joint covariance (cross terms included), so D² follows χ²(2k) when every
        pairing is right (Neira & Tardós 2001, eq. 9-10).
        """
        return self._joint(pairs, z, Q)[0] if pairs else 0.0

    def joint_log_likelihood(self, pairs: Sequence[tuple[int, int]], z: np.ndarray,
                             Q: np.ndarray) -> tuple[float, float]:
        """``(D², ℓ)`` of a hypothesis: its joint NIS and ``ℓ = −½ (D² + ln det S)`` with the joint ``S``."""
        if not pairs:
            return 0.0, 0.0
        D2, L = self._joint(pairs, z, Q)
        return D2, -0.5 * (D2 + 2.0 * float(np.sum(np.log(np.diag(L)))))


def observation_arrays(slam: EKFSLAM, observations: Sequence[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """``z`` (M, 2) and the filter's noise ``Q_i`` at each observation (M, 2, 2) — what ``update`` uses."""
    z = np.array([[float(o[1]), wrap_angle(float(o[2]))] for o in observations], dtype=float).reshape(-1, 2)
    Q = np.array([slam.noise(r, phi) for r, phi in z]).reshape(-1, 2, 2)
    return z, Q
