"""EKF-SLAM with known data association — the efficient filter (Probabilistic Robotics ch. 10).

State ``X = [x, y, θ, m_x1, m_y1, …, m_xN, m_yN]ᵀ``; landmarks are appended in the order first seen.
The mean and covariance live in preallocated buffers that grow geometrically, and each step touches
only what the math says changes:

- ``predict`` (eq. 5-8): the robot block and the robot-map cross-covariance — O(n).
- ``update`` (eq. 14-15): ``ΣHᵀ`` from the five touched columns, then one rank-2 O(n²) pass over Σ.
- augmentation (eq. 17-20): a new 2-row/column block, O(n).

:mod:`ekfslam_edu.textbook` is the same filter written with the literal full matrices; the tests
require both to agree to 1e-9.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from ekfslam_edu import measurement, motion
from ekfslam_edu._validate import covariance, finite_array, finite_scalar, nonnegative_scalar, positive_scalar
from ekfslam_edu.geometry import wrap_angle

POSE_DIM = 3
LANDMARK_DIM = 2


@dataclass(frozen=True)
class UpdateResult:
    """What one call of :meth:`EKFSLAM.update` did.

    ``innovation``, ``S`` and ``nis`` are ``None`` for a new landmark (nothing to compare against).
    ``accepted`` is ``False`` only when the Mahalanobis gate rejected the observation; the state is
    then unchanged.
    """

    marker_id: int
    new_landmark: bool
    accepted: bool
    z: np.ndarray
    z_hat: np.ndarray | None = None
    innovation: np.ndarray | None = None
    S: np.ndarray | None = None
    nis: float | None = None


def check_marker_id(marker_id) -> int:
    if isinstance(marker_id, (bool, np.bool_)) or not isinstance(marker_id, numbers.Integral):
        raise TypeError(f"marker_id must be an integer, got {type(marker_id).__name__} {marker_id!r}")
    return int(marker_id)


def check_measurement_cov(Q) -> np.ndarray:
    """``Q`` must be a symmetric positive-definite 2x2 matrix."""
    return covariance(Q, "Q", 2, strict=True)


def chi2_gate_2dof(probability: float) -> float:
    """Threshold on the NIS that a correct 2-D innovation stays below with ``probability``.

    For 2 degrees of freedom the χ² quantile has the closed form ``-2 ln(1 - p)``.
    """
    return -2.0 * math.log1p(-probability)


class EKFSLAM:
    """EKF-SLAM for a differential-drive robot observing point landmarks by range and bearing.

    Parameters
    ----------
    pose : (3,) array_like
        Initial pose ``(x, y, θ)``; it defines the map frame.
    pose_cov : (3, 3) array_like, optional
        Initial pose covariance (PSD); default zeros (the map frame is the start pose).
    wheelbase : float
        ``b`` in metres (eq. 1).
    k : float
        Odometry error growth: ``Σ_u = diag((kΔs_r)², (kΔs_l)²)``.
    k_r, k_phi, sigma_r_min, sigma_phi_min : float
        Measurement noise model, eq. 10 with floors (see :func:`measurement.measurement_noise`).
    gate_probability : float, optional
        If given (e.g. 0.999), re-observations whose NIS exceeds the 2-dof χ² quantile are rejected.
    joseph : bool
        Use the Joseph form ``(I-KH)Σ(I-KH)ᵀ + KQKᵀ`` (O(n²), a few passes) instead of ``Σ - KSKᵀ``.
    capacity : int
        Landmarks to preallocate for; storage doubles whenever it fills.
    """

    def __init__(self, pose=(0.0, 0.0, 0.0), pose_cov=None, *, wheelbase, k, k_r, k_phi,
                 sigma_r_min=0.0, sigma_phi_min=0.0, gate_probability=None, joseph=False, capacity=16):
        pose = finite_array(pose, "pose", (3,))
        pose[2] = wrap_angle(pose[2])
        pose_cov = np.zeros((3, 3)) if pose_cov is None else covariance(pose_cov, "pose_cov", 3)
        self.wheelbase = positive_scalar(wheelbase, "wheelbase")
        self.k = nonnegative_scalar(k, "k")
        self.k_r = nonnegative_scalar(k_r, "k_r")
        self.k_phi = nonnegative_scalar(k_phi, "k_phi")
        self.sigma_r_min = nonnegative_scalar(sigma_r_min, "sigma_r_min")
        self.sigma_phi_min = nonnegative_scalar(sigma_phi_min, "sigma_phi_min")
        if gate_probability is None:
            self.gate = None
        else:
            p = finite_scalar(gate_probability, "gate_probability")
            if not 0.0 < p < 1.0:
                raise ValueError(f"gate_probability must lie in (0, 1), got {p}")
            self.gate = chi2_gate_2dof(p)
        self.joseph = bool(joseph)
        if isinstance(capacity, bool) or not isinstance(capacity, numbers.Integral) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}")

        size = POSE_DIM + LANDMARK_DIM * int(capacity)
        self._mu = np.zeros(size)
        self._cov = np.zeros((size, size))
        self._mu[:3] = pose
        self._cov[:3, :3] = pose_cov
        self._n = POSE_DIM          # active state dimension
        self._slots: dict[int, int] = {}   # marker id -> landmark slot (0, 1, …) in order first seen
        self._scratch = None                    # n x n work space, only for the Joseph form
        self._set_row_buffer(size)

    def _set_row_buffer(self, size: int) -> None:
        # row blocks of about 512 kB: they stay in cache while the rank-2 update streams over Σ once
        self._block_rows = max(16, min(size, (1 << 16) // max(size, 1)))
        self._row_buffer = np.empty((self._block_rows, size))

    # ------------------------------------------------------------ read-only views (copies)
    @property
    def n_landmarks(self) -> int:
        return len(self._slots)

    @property
    def state_dim(self) -> int:
        return self._n

    @property
    def mean(self) -> np.ndarray:
        """A copy of the state mean ``X`` (length ``3 + 2N``)."""
        return self._mu[: self._n].copy()

    @property
    def cov(self) -> np.ndarray:
        """A copy of the state covariance ``Σ`` (``(3+2N) x (3+2N)``)."""
        return self._cov[: self._n, : self._n].copy()

    @property
    def pose(self) -> np.ndarray:
        return self._mu[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        return self._cov[:3, :3].copy()

    @property
    def landmark_ids(self) -> list[int]:
        """Marker ids in state order (the order first seen)."""
        return list(self._slots)

    @property
    def landmarks(self) -> dict[int, np.ndarray]:
        """``{marker_id: (m_x, m_y)}`` for every mapped marker."""
        return {mid: self._mu[self.index(mid): self.index(mid) + 2].copy() for mid in self._slots}

    def index(self, marker_id) -> int:
        """Row of ``m_x`` of ``marker_id`` in the state vector (``m_y`` is the next row)."""
        marker_id = check_marker_id(marker_id)
        if marker_id not in self._slots:
            raise KeyError(f"marker {marker_id} is not in the map (known: {sorted(self._slots)})")
        return POSE_DIM + LANDMARK_DIM * self._slots[marker_id]

    def landmark_cov(self, marker_id) -> np.ndarray:
        i = self.index(marker_id)
        return self._cov[i:i + 2, i:i + 2].copy()

    def noise(self, r, phi) -> np.ndarray:
        """The filter's measurement noise ``Q`` for an observation ``(r, φ)`` (eq. 10 with floors)."""
        return measurement.measurement_noise(r, phi, self.k_r, self.k_phi, self.sigma_r_min, self.sigma_phi_min)

    # ------------------------------------------------------------ for data association (no state change)
    def predicted_observation(self, marker_id, Q=None):
        """``(ẑ, S)`` of a mapped marker: the expected ``(r, φ)`` and its innovation covariance.

        ``S = H Σ Hᵀ + Q`` (eq. 14-15) with ``Q`` from the noise model at ``ẑ`` unless given. Data
        association compares observations with this before deciding which landmark they belong to;
        the state is not changed.
        """
        i = self.index(marker_id)
        cols = [0, 1, 2, i, i + 1]
        z_hat, H_nu = measurement.observe(self._mu[:3], self._mu[i:i + 2])
        if Q is None:
            Q = self.noise(z_hat[0], z_hat[1])
        S = H_nu @ self._cov[np.ix_(cols, cols)] @ H_nu.T + Q
        return z_hat, 0.5 * (S + S.T)

    def remove_landmark(self, marker_id) -> None:
        """Delete a landmark from the state (its rows and columns of ``X`` and ``Σ``), O(n²).

        Marginalising a Gaussian is just dropping its rows and columns; data association uses it to
        discard provisional landmarks that were never confirmed (Probabilistic Robotics, 10.3.3).
        """
        i = self.index(marker_id)
        n = self._n
        keep = np.r_[0:i, i + 2:n]
        self._mu[:n - 2] = self._mu[keep]
        self._cov[:n - 2, :n - 2] = self._cov[np.ix_(keep, keep)]
        self._mu[n - 2:n] = 0.0
        self._cov[n - 2:n, :] = 0.0
        self._cov[:, n - 2:n] = 0.0
        removed = self._slots.pop(int(marker_id))
        for mid, slot in self._slots.items():
            if slot > removed:
                self._slots[mid] = slot - 1
        self._n = n - 2

    # ------------------------------------------------------------ prediction, eq. 5-8
    def predict(self, ds_l, ds_r) -> None:
        """Move the robot by wheel displacements ``ds_l``, ``ds_r`` (metres).

        ``Σ_ξξ ← G_ξ Σ_ξξ G_ξᵀ + G_u Σ_u G_uᵀ`` and ``Σ_ξm ← G_ξ Σ_ξm``; the map block is untouched.
        """
        new_pose, G_xi, G_u = motion.odometry_step(self._mu[:3], ds_l, ds_r, self.wheelbase)
        sigma_u = motion.control_covariance(ds_l, ds_r, self.k)
        n, P = self._n, self._cov
        self._mu[:3] = new_pose
        robot = G_xi @ P[:3, :3] @ G_xi.T + G_u @ sigma_u @ G_u.T
        P[:3, :3] = 0.5 * (robot + robot.T)
        if n > POSE_DIM:
            cross = G_xi @ P[:3, 3:n]
            P[:3, 3:n] = cross
            P[3:n, :3] = cross.T

    # ------------------------------------------------------------ update / augmentation
    def update(self, marker_id, r, phi, Q=None) -> UpdateResult:
        """Use one observation ``(r, φ)`` of marker ``marker_id``.

        A known id gives an EKF update (eq. 14-15); a new id is added to the map (eq. 17-20).
        ``Q`` overrides the noise model for this observation. Every argument is checked before the
        state changes, so a rejected call leaves the filter as it was.
        """
        marker_id = check_marker_id(marker_id)
        r = finite_scalar(r, "r")
        if r <= 0:
            raise ValueError(f"r must be > 0, got {r}")
        phi = finite_scalar(phi, "phi")
        Q = self.noise(r, phi) if Q is None else check_measurement_cov(Q)
        z = np.array([r, wrap_angle(phi)])
        if marker_id in self._slots:
            return self._correct(marker_id, z, Q)
        self._augment(marker_id, z, Q)
        return UpdateResult(marker_id=marker_id, new_landmark=True, accepted=True, z=z)

    def _correct(self, marker_id: int, z: np.ndarray, Q: np.ndarray) -> UpdateResult:
        n, mu, P = self._n, self._mu, self._cov
        i = self.index(marker_id)
        cols = [0, 1, 2, i, i + 1]                      # the five columns H_t = H_ν F_i touches (eq. 14)
        z_hat, H_nu = measurement.observe(mu[:3], mu[i:i + 2])
        nu = z - z_hat
        nu[1] = wrap_angle(nu[1])

        PHt = P[:n, cols] @ H_nu.T                       # Σ Hᵀ, n x 2, from five columns only
        S = H_nu @ PHt[cols] + Q
        S = 0.5 * (S + S.T)
        # S = L Lᵀ, the 2x2 Cholesky factor in closed form (np.linalg's per-call overhead dominates at 2x2)
        l00 = math.sqrt(S[0, 0]) if S[0, 0] > 0 else 0.0
        l10 = S[1, 0] / l00 if l00 > 0 else 0.0
        d11 = S[1, 1] - l10 * l10
        if not (l00 > 0 and d11 > 0 and math.isfinite(d11)):
            raise ValueError(f"innovation covariance S of marker {marker_id} is not positive definite: "
                             f"{S.tolist()}; check Q and the noise floors")
        l11 = math.sqrt(d11)
        w0 = nu[0] / l00                                 # w = L⁻¹ ν by forward substitution
        w1 = (nu[1] - l10 * w0) / l11
        nis = float(w0 * w0 + w1 * w1)                   # νᵀ S⁻¹ ν
        if self.gate is not None and nis > self.gate:
            return UpdateResult(marker_id, False, False, z, z_hat, nu, S, nis)

        # K = Σ Hᵀ S⁻¹ = W L⁻¹ with W = Σ Hᵀ L⁻ᵀ; then K S Kᵀ = W Wᵀ
        W = np.empty((n, 2))
        W[:, 0] = PHt[:, 0] / l00                        # rows of W: L⁻¹ applied to rows of Σ Hᵀ
        W[:, 1] = (PHt[:, 1] - l10 * W[:, 0]) / l11
        K = np.empty((n, 2))
        K[:, 1] = W[:, 1] / l11                          # K = W L⁻¹: back substitution
        K[:, 0] = (W[:, 0] - l10 * K[:, 1]) / l00
        mu[:n] += K @ nu
        mu[2] = wrap_angle(mu[2])
        if self.joseph:
            self._joseph(P[:n, :n], self._joseph_scratch(n), K, H_nu, cols, Q)
        else:
            self._subtract_rank2(P, W, n)                # Σ ← Σ - K S Kᵀ = Σ - W Wᵀ
        return UpdateResult(marker_id, False, True, z, z_hat, nu, S, nis)

    def _subtract_rank2(self, P, W, n) -> None:
        """``P[:n, :n] -= W Wᵀ`` in one cache-friendly pass that keeps ``P`` exactly symmetric.

        A single ``W @ W.T`` would write an n x n temporary and read it back (and a rank-2 matrix
        product is a poor case for BLAS). Instead, blocks of rows small enough to stay in cache: for
        rows ``s:e`` only the columns from ``s`` on are computed and subtracted, and the part below the
        diagonal block is mirrored from the part above it — so the result is symmetric bit for bit.
        """
        rows = self._block_rows
        Wt = np.ascontiguousarray(W.T)
        buf = self._row_buffer
        for s in range(0, n, rows):
            e = min(n, s + rows)
            block = P[s:e, s:n]
            prod = buf[: e - s, : n - s]
            np.matmul(W[s:e], Wt[:, s:n], out=prod)
            block -= prod
            P[e:n, s:e] = block[:, e - s:].T

    def _joseph_scratch(self, n) -> np.ndarray:
        if self._scratch is None or self._scratch.shape[0] < n:
            self._scratch = np.empty((self._cov.shape[0], self._cov.shape[0]))
        return self._scratch[:n, :n]

    @staticmethod
    def _joseph(P, tmp, K, H_nu, cols, Q) -> None:
        """``P ← (I-KH)P(I-KH)ᵀ + KQKᵀ`` with ``H`` nonzero in ``cols`` only — O(n²), never n x n x n."""
        HP = H_nu @ P[cols, :]                           # 2 x n  = H P
        np.matmul(K, HP, out=tmp)
        P -= tmp                                         # A = (I - KH) P
        AHt = P[:, cols] @ H_nu.T                        # n x 2  = A Hᵀ
        np.matmul(AHt - K @ Q, K.T, out=tmp)             # A Hᵀ Kᵀ - K Q Kᵀ
        P -= tmp
        # restore exact symmetry lost to rounding: average with the transpose in place
        tmp[...] = P.T
        P += tmp
        P *= 0.5

    def _augment(self, marker_id: int, z: np.ndarray, Q: np.ndarray) -> None:
        """eq. 17-20: append ``m = g(ξ, z)`` with ``Σ_m = G_p Σ_ξ G_pᵀ + G_z Q G_zᵀ`` and ``Σ_mx = G_p Σ_ξ,·``."""
        n = self._n
        m, G_p, G_z = measurement.inverse_observe(self._mu[:3], z[0], z[1])
        if n + 2 > self._mu.size:
            self._grow()
        mu, P = self._mu, self._cov
        cross = G_p @ P[:3, :n]                          # 2 x n: the new landmark's correlation with everything
        mu[n:n + 2] = m
        P[n:n + 2, :n] = cross
        P[:n, n:n + 2] = cross.T
        block = G_p @ P[:3, :3] @ G_p.T + G_z @ Q @ G_z.T
        P[n:n + 2, n:n + 2] = 0.5 * (block + block.T)
        self._slots[marker_id] = (n - POSE_DIM) // LANDMARK_DIM
        self._n = n + 2

    def _grow(self) -> None:
        """Double the landmark capacity (amortised O(1) per landmark, no per-landmark vstack)."""
        old = self._mu.size
        new = POSE_DIM + 2 * (old - POSE_DIM)
        mu, P = np.zeros(new), np.zeros((new, new))
        n = self._n
        mu[:n] = self._mu[:n]
        P[:n, :n] = self._cov[:n, :n]
        self._mu, self._cov, self._scratch = mu, P, None
        self._set_row_buffer(new)
