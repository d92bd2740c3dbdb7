"""EKF-SLAM written literally, with the full matrices of Probabilistic Robotics, Table 10.1.

This is the filter of the article as a learner would first write it: the projection ``F_x``, the full
``G_t``, the lifted Jacobian ``H_t = H_ν F_i`` and a Kalman gain with an explicit ``S⁻¹``. It costs
O(n³) per step. It exists to teach and as the oracle that :class:`ekfslam_edu.filter.slam.EKFSLAM` (the
efficient block form) is tested against, so it imports nothing from :mod:`ekfslam_edu.filter.slam`. Same
constructor arguments and public face (``UpdateResult``, ``index``, ``landmark_cov``, copies), no
gating, no Joseph form.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.util import validate as _validate
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.util.validate import covariance, finite_array, finite_scalar, nonnegative_scalar, positive_scalar
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.filter.results import UpdateResult


def projection_F_x(n: int) -> np.ndarray:
    """``F_x`` (3 x n): picks the robot pose out of the state (eq. 5)."""
    F = np.zeros((3, n))
    F[:, :3] = np.eye(3)
    return F


def projection_F_i(n: int, index: int) -> np.ndarray:
    """``F_i`` (5 x n): picks the pose and landmark rows ``index, index+1`` out of the state (eq. 14)."""
    F = np.zeros((5, n))
    F[:3, :3] = np.eye(3)
    F[3, index] = 1.0
    F[4, index + 1] = 1.0
    return F


class TextbookEKFSLAM:
    """The literal full-matrix EKF-SLAM. Arguments as :class:`ekfslam_edu.filter.slam.EKFSLAM` (no gate, no Joseph)."""

    MIN_LANDMARK_RANGE = 0.05
    MAX_ABS_BEARING = 1e6

    def __init__(self, pose: ArrayLike = (0.0, 0.0, 0.0), pose_cov: ArrayLike | None = None, *, wheelbase: float,
                 k: float, k_r: float, k_phi: float, sigma_r_min: float = 0.0, sigma_phi_min: float = 0.0,
                 min_landmark_range: float = MIN_LANDMARK_RANGE):
        self._mean = finite_array(pose, "pose", (3,))
        self._mean[2] = wrap_angle(float(self._mean[2]))
        self._cov = np.zeros((3, 3)) if pose_cov is None else covariance(pose_cov, "pose_cov", 3)
        self.wheelbase = positive_scalar(wheelbase, "wheelbase")
        self.k = nonnegative_scalar(k, "k")
        self.k_r = nonnegative_scalar(k_r, "k_r")
        self.k_phi = nonnegative_scalar(k_phi, "k_phi")
        self.sigma_r_min = nonnegative_scalar(sigma_r_min, "sigma_r_min")
        self.sigma_phi_min = nonnegative_scalar(sigma_phi_min, "sigma_phi_min")
        self.min_landmark_range = positive_scalar(min_landmark_range, "min_landmark_range")
        self._ids: list[int] = []

    @classmethod
    def from_state(cls, mean: ArrayLike, cov: ArrayLike, landmark_ids: Iterable[int],
                   **params: float) -> TextbookEKFSLAM:
        """A filter holding a given state ``(X, Σ)`` with ``landmark_ids`` in state order (for checks)."""
        mean = np.array(mean, dtype=float)
        ids = [_validate.marker_id(m) for m in landmark_ids]
        if mean.ndim != 1 or mean.size != 3 + 2 * len(ids):
            raise ValueError(f"mean must have 3 + 2·{len(ids)} entries, got shape {mean.shape}")
        f = cls(pose=mean[:3], **params)
        f._mean = finite_array(mean, "mean", mean.shape)
        f._cov = finite_array(cov, "cov", (mean.size, mean.size))
        f._ids = ids
        return f

    # ------------------------------------------------------------ read-only views (copies)
    @property
    def mean(self) -> np.ndarray:
        return self._mean.copy()

    @property
    def cov(self) -> np.ndarray:
        return self._cov.copy()

    @property
    def state_dim(self) -> int:
        return self._mean.size

    @property
    def pose(self) -> np.ndarray:
        return self._mean[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        return self._cov[:3, :3].copy()

    @property
    def n_landmarks(self) -> int:
        return len(self._ids)

    @property
    def landmark_ids(self) -> list[int]:
        return list(self._ids)

    @property
    def landmarks(self) -> dict[int, np.ndarray]:
        return {mid: self._mean[3 + 2 * j: 5 + 2 * j].copy() for j, mid in enumerate(self._ids)}

    def index(self, marker_id: int) -> int:
        """Row of ``m_x`` of ``marker_id`` in the state vector (``m_y`` is the next row)."""
        marker_id = _validate.marker_id(marker_id)
        if marker_id not in self._ids:
            raise KeyError(f"marker {marker_id} is not in the map (known: {sorted(self._ids)})")
        return 3 + 2 * self._ids.index(marker_id)

    def landmark_cov(self, marker_id: int) -> np.ndarray:
        i = self.index(marker_id)
        return self._cov[i:i + 2, i:i + 2].copy()

    # ------------------------------------------------------------ Table 10.1
    def predict(self, ds_l: float, ds_r: float) -> None:
        """Table 10.1 lines 2-5 with the odometry model: ``μ = μ + F_xᵀ δ`` (eq. 5), ``Σ = G_t Σ G_tᵀ + F_xᵀ R F_x``
        (eq. 6, with ``G_t`` of eq. 7 and ``F_xᵀ R F_x = G_u Σ_u G_uᵀ``, ``G_u = F G_u′`` of eq. 8)."""
        n = self._mean.size
        F_x = projection_F_x(n)
        new_pose, G_xi, G_u = motion.odometry_step(self._mean[:3], ds_l, ds_r, self.wheelbase)
        sigma_u = motion.control_covariance(ds_l, ds_r, self.k)
        delta = new_pose - self._mean[:3]
        delta[2] = wrap_angle(float(delta[2]))
        mean = self._mean + F_x.T @ delta                                # eq. 5
        mean[2] = wrap_angle(float(mean[2]))
        G_t = np.eye(n) + F_x.T @ (G_xi - np.eye(3)) @ F_x               # eq. 7
        with np.errstate(over="ignore", invalid="ignore"):
            R_t = G_u @ sigma_u @ G_u.T                                 # F_xᵀ R_t F_x = G_u Σ_u G_uᵀ, G_u = F G_u′ (eq. 8)
            cov = G_t @ self._cov @ G_t.T + F_x.T @ R_t @ F_x           # eq. 6
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise ValueError(f"predict(ds_l={ds_l!r}, ds_r={ds_r!r}) gives a non-finite state: ds_l, ds_r "
                             f"or the filter's wheelbase={self.wheelbase!r}, k={self.k!r} are too extreme")
        self._mean, self._cov = mean, cov

    def update(self, marker_id: int, r: float, phi: float, Q: ArrayLike | None = None) -> UpdateResult:
        """Table 10.1 lines 6-17 for one observation; a new id is appended with eq. 17-20."""
        marker_id = _validate.marker_id(marker_id)
        r = finite_scalar(r, "r")
        if r <= 0:
            raise ValueError(f"r must be > 0, got {r}")
        phi = finite_scalar(phi, "phi")
        if abs(phi) > self.MAX_ABS_BEARING:
            raise ValueError(f"phi={phi!r} is not a usable bearing: |phi| must be <= {self.MAX_ABS_BEARING:g} rad")
        phi = wrap_angle(phi)
        with np.errstate(over="ignore"):
            if Q is None:       # eq. 10 at the wrapped bearing
                Q = measurement.measurement_noise(r, phi, self.k_r, self.k_phi, self.sigma_r_min, self.sigma_phi_min)
            else:
                Q = _validate.measurement_cov(Q)
        if not np.all(np.isfinite(Q)):
            raise ValueError(f"the noise model's Q at r={r!r} overflows: k_r={self.k_r!r}, k_phi={self.k_phi!r} "
                             "or r are too large")
        z = np.array([r, phi])
        n = self._mean.size
        if marker_id not in self._ids:
            if r < self.min_landmark_range:
                raise ValueError(f"r={r!r} m of new marker {marker_id} is below min_landmark_range="
                                 f"{self.min_landmark_range!r} m: too close to initialise a landmark")
            m, G_p, G_z = measurement.inverse_observe(self._mean[:3], r, phi)     # eq. 17, 19-20
            F_x = projection_F_x(n)
            with np.errstate(over="ignore", invalid="ignore"):
                sigma_mx = G_p @ F_x @ self._cov                                  # Σ_mx, 2 x n
                sigma_m = G_p @ self._cov[:3, :3] @ G_p.T + G_z @ Q @ G_z.T       # eq. 18
            mean = np.concatenate([self._mean, m])
            cov = np.block([[self._cov, sigma_mx.T], [sigma_mx, sigma_m]])
            self._commit(mean, cov, marker_id, z)
            self._ids.append(marker_id)
            return UpdateResult(marker_id=marker_id, new_landmark=True, accepted=True, z=z)
        index = self.index(marker_id)
        z_hat, H_nu = measurement.observe(self._mean[:3], self._mean[index:index + 2])   # eq. 12, 13
        F_i = projection_F_i(n, index)
        H_t = H_nu @ F_i                                                  # eq. 14
        with np.errstate(over="ignore", invalid="ignore"):
            S = H_t @ self._cov @ H_t.T + Q
            K = self._cov @ H_t.T @ np.linalg.inv(S)                      # eq. 15
            nu = z - z_hat
            nu[1] = wrap_angle(float(nu[1]))
            mean = self._mean + K @ nu
            mean[2] = wrap_angle(float(mean[2]))
            cov = (np.eye(n) - K @ H_t) @ self._cov
        self._commit(mean, cov, marker_id, z)
        return UpdateResult(marker_id=marker_id, new_landmark=False, accepted=True, z=z, z_hat=z_hat,
                            innovation=nu, S=S, nis=float(nu @ np.linalg.solve(S, nu)))

    def _commit(self, mean, cov, marker_id, z) -> None:
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise ValueError(f"the update with marker {marker_id} (r={z[0]!r}, phi={z[1]!r}) gives a "
                             "non-finite state: the observation or Q is too extreme")
        self._mean, self._cov = mean, cov
