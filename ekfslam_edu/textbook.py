"""EKF-SLAM written literally, with the full matrices of Probabilistic Robotics, Table 10.1.

This is the filter of the article as a learner would first write it: the projection ``F_x``, the full
``G_t``, the lifted Jacobian ``H_t = H_ν F_i`` and a Kalman gain with an explicit ``S⁻¹``. It costs
O(n³) per step. It exists to teach and as the oracle that :class:`ekfslam_edu.slam.EKFSLAM` (the
efficient block form) is tested against. Same constructor arguments and public face, no gating.
"""

from __future__ import annotations

import numpy as np

from ekfslam_edu import measurement, motion
from ekfslam_edu.geometry import wrap_angle
from ekfslam_edu.slam import check_marker_id, check_measurement_cov
from ekfslam_edu._validate import covariance, finite_array, finite_scalar, nonnegative_scalar, positive_scalar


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
    """The literal full-matrix EKF-SLAM. Arguments as :class:`ekfslam_edu.slam.EKFSLAM` (no gate, no Joseph)."""

    def __init__(self, pose=(0.0, 0.0, 0.0), pose_cov=None, *, wheelbase, k, k_r, k_phi,
                 sigma_r_min=0.0, sigma_phi_min=0.0):
        self.mean = finite_array(pose, "pose", (3,))
        self.mean[2] = wrap_angle(self.mean[2])
        self.cov = np.zeros((3, 3)) if pose_cov is None else covariance(pose_cov, "pose_cov", 3)
        self.wheelbase = positive_scalar(wheelbase, "wheelbase")
        self.k = nonnegative_scalar(k, "k")
        self.k_r = nonnegative_scalar(k_r, "k_r")
        self.k_phi = nonnegative_scalar(k_phi, "k_phi")
        self.sigma_r_min = nonnegative_scalar(sigma_r_min, "sigma_r_min")
        self.sigma_phi_min = nonnegative_scalar(sigma_phi_min, "sigma_phi_min")
        self.landmark_ids: list[int] = []

    @property
    def pose(self) -> np.ndarray:
        return self.mean[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        return self.cov[:3, :3].copy()

    @property
    def landmarks(self) -> dict[int, np.ndarray]:
        return {mid: self.mean[3 + 2 * j: 5 + 2 * j].copy() for j, mid in enumerate(self.landmark_ids)}

    def predict(self, ds_l, ds_r) -> None:
        """Table 10.1 lines 2-5 with the odometry model: ``μ = μ + F_xᵀ δ``, ``Σ = G_t Σ G_tᵀ + F_xᵀ R F_x``."""
        n = self.mean.size
        F_x = projection_F_x(n)
        new_pose, G_xi, G_u = motion.odometry_step(self.mean[:3], ds_l, ds_r, self.wheelbase)
        sigma_u = motion.control_covariance(ds_l, ds_r, self.k)
        delta = new_pose - self.mean[:3]
        delta[2] = wrap_angle(delta[2])
        self.mean = self.mean + F_x.T @ delta                           # eq. 5
        self.mean[2] = wrap_angle(self.mean[2])
        G_t = np.eye(n) + F_x.T @ (G_xi - np.eye(3)) @ F_x               # eq. 6
        R_t = G_u @ sigma_u @ G_u.T                                     # eq. 7
        self.cov = G_t @ self.cov @ G_t.T + F_x.T @ R_t @ F_x           # eq. 8

    def update(self, marker_id, r, phi, Q=None) -> dict:
        """Table 10.1 lines 6-17 for one observation; a new id is appended with eq. 17-20."""
        marker_id = check_marker_id(marker_id)
        r = finite_scalar(r, "r")
        phi = finite_scalar(phi, "phi")
        if Q is None:
            Q = measurement.measurement_noise(r, phi, self.k_r, self.k_phi, self.sigma_r_min, self.sigma_phi_min)
        else:
            Q = check_measurement_cov(Q)
        z = np.array([r, wrap_angle(phi)])
        if marker_id not in self.landmark_ids:
            m, G_p, G_z = measurement.inverse_observe(self.mean[:3], r, phi)      # eq. 17-19
            n = self.mean.size
            F_x = projection_F_x(n)
            sigma_mx = G_p @ F_x @ self.cov                                        # eq. 20, 2 x n
            sigma_m = G_p @ self.cov[:3, :3] @ G_p.T + G_z @ Q @ G_z.T
            self.mean = np.concatenate([self.mean, m])
            self.cov = np.block([[self.cov, sigma_mx.T], [sigma_mx, sigma_m]])
            self.landmark_ids.append(marker_id)
            return {"new_landmark": True}
        n = self.mean.size
        index = 3 + 2 * self.landmark_ids.index(marker_id)
        z_hat, H_nu = measurement.observe(self.mean[:3], self.mean[index:index + 2])   # eq. 12, 13
        F_i = projection_F_i(n, index)
        H_t = H_nu @ F_i                                                  # eq. 14
        S = H_t @ self.cov @ H_t.T + Q
        K = self.cov @ H_t.T @ np.linalg.inv(S)                           # eq. 15
        nu = z - z_hat
        nu[1] = wrap_angle(nu[1])
        self.mean = self.mean + K @ nu
        self.mean[2] = wrap_angle(self.mean[2])
        self.cov = (np.eye(n) - K @ H_t) @ self.cov
        return {"new_landmark": False, "innovation": nu, "S": S, "nis": float(nu @ np.linalg.solve(S, nu))}
