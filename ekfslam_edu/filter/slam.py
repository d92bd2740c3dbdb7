"""EKF-SLAM with known data association — the efficient filter (Probabilistic Robotics ch. 10).

State ``X = [x, y, θ, m_x1, m_y1, …, m_xN, m_yN]ᵀ``; landmarks are appended in the order first seen.
The mean and covariance live in preallocated buffers that grow geometrically, and each step touches
only what the math says changes:

- ``predict`` (eq. 5-8): the robot block and the robot-map cross-covariance — O(n).
- ``update`` (eq. 14-15): ``ΣHᵀ`` from the five touched columns, then one rank-2 O(n²) pass over Σ.
- augmentation (eq. 17-20; ``Σ_m`` is eq. 18, ``Σ_mx`` unnumbered): a new 2-row/column block, O(n).

The 2x2 Cholesky factor, the triangular solves and the symmetric rank-2 pass live in
:mod:`ekfslam_edu.filter.numerics`. :mod:`ekfslam_edu.filter.textbook` is the same filter written with the literal
full matrices; the tests require both to agree to 1e-9.

Arguments are checked once, here, at the public methods; every step computes the new state first,
checks that it is finite, and only then commits it — a rejected call leaves the filter bit-identical.
A configured filter (:func:`ekfslam_edu.filter.build.make_filter`) also has a linearisation
(:mod:`~ekfslam_edu.filter.linearisation`: standard, FEJ, right-invariant), typed noise models
(:mod:`ekfslam_edu.models.noise`) and optionally a bias block right after the pose
(:mod:`~ekfslam_edu.filter.bias`): ``X = [ξ, b, m_1, …]``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.filter import bias as biases
from ekfslam_edu.filter import numerics
from ekfslam_edu.filter.bias import BiasBlock
from ekfslam_edu.filter.linearisation import Standard
from ekfslam_edu.filter.results import ObservationRefused, UpdateResult
from ekfslam_edu.filter.prediction import Prediction
from ekfslam_edu.filter.state import LANDMARK_DIM, POSE_DIM
from ekfslam_edu.models import chi2, measurement
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.noise import RangeBearing, WheelSlip
from ekfslam_edu.util import validate as _validate
from ekfslam_edu.util.validate import covariance, finite_array, finite_scalar, nonnegative_scalar, positive_scalar

__all__ = ["EKFSLAM", "UpdateResult", "ObservationRefused", "chi2_gate_2dof", "POSE_DIM", "LANDMARK_DIM"]

check_marker_id = _validate.marker_id
check_measurement_cov = _validate.measurement_cov


def chi2_gate_2dof(probability: float) -> float:
    """Threshold on the NIS that a correct 2-D innovation stays below with ``probability``.

    The χ²(2) quantile, :func:`ekfslam_edu.models.chi2.chi2_ppf` (for 2 degrees of freedom it has the
    closed form ``-2 ln(1 - p)``; the tests check it equals ``scipy.stats.chi2.ppf(p, 2)``).
    """
    return chi2.chi2_ppf(probability, 2)


def _model_field(model: str, name: str, doc: str) -> property:
    """A noise constant as a property: read from the model ``model``; set by replacing the model (checked)."""
    return property(lambda self: getattr(getattr(self, model), name),
                    lambda self, v: setattr(self, model, replace(getattr(self, model), **{name: v})), doc=doc)


class EKFSLAM(Prediction):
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
        Odometry error growth: ``Σ_u = diag((kΔs_l)², (kΔs_r)²)`` (:class:`~ekfslam_edu.models.noise.WheelSlip`).
    k_r, k_phi, sigma_r_min, sigma_phi_min : float
        Measurement noise model, eq. 10 with floors (:class:`~ekfslam_edu.models.noise.RangeBearing`).
    gate_probability : float, optional
        If given (e.g. 0.999), re-observations whose NIS exceeds the 2-dof χ² quantile are rejected.
    joseph : bool
        Use the Joseph form ``(I-KH)Σ(I-KH)ᵀ + KQKᵀ`` (O(n²), a few passes) instead of ``Σ - KSKᵀ``.
    capacity : int
        Landmarks to preallocate for; storage doubles whenever it fills.
    min_landmark_range : float
        A *new* landmark seen closer than this (metres, default :attr:`MIN_LANDMARK_RANGE`) is
        rejected: at a tiny range the bearing is meaningless and the landmark's Jacobians blow up
        every later update. Re-observations are not limited.

    :meth:`from_models` builds the same filter from noise models, a linearisation and a bias block.
    """

    #: Default closest range (m) at which a new landmark is accepted (a camera cannot resolve closer).
    MIN_LANDMARK_RANGE = 0.05
    #: Largest |φ| (rad) accepted: beyond it the float spacing of φ exceeds 1e-10 rad and the angle is noise.
    MAX_ABS_BEARING = 1e6

    def __init__(self, pose: ArrayLike = (0.0, 0.0, 0.0), pose_cov: ArrayLike | None = None, *, wheelbase: float, k: float, k_r: float,
                 k_phi: float, sigma_r_min: float = 0.0, sigma_phi_min: float = 0.0,
                 gate_probability: float | None = None, joseph: bool = False, capacity: int = 16,
                 min_landmark_range: float = MIN_LANDMARK_RANGE):
        odometry = WheelSlip(nonnegative_scalar(k, "k"))
        sensor = RangeBearing(*(nonnegative_scalar(v, name) for v, name in (
            (k_r, "k_r"), (k_phi, "k_phi"), (sigma_r_min, "sigma_r_min"), (sigma_phi_min, "sigma_phi_min"))))
        self._setup(pose, pose_cov, wheelbase, odometry, sensor, Standard, None, gate_probability, joseph,
                    capacity, min_landmark_range)

    @classmethod
    def from_models(cls, pose: ArrayLike, pose_cov: ArrayLike | None = None, *, wheelbase: float, odometry: Any,
                    sensor: RangeBearing,
                    linearisation: type[Standard] = Standard, bias: BiasBlock | None = None,
                    gate_probability: float | None = None, joseph: bool = False, capacity: int = 16,
                    min_landmark_range: float = MIN_LANDMARK_RANGE) -> EKFSLAM:
        """The filter with an odometry noise model (``cov(ds_l, ds_r, dt)``), a range-bearing model, a
        linearisation class (:mod:`~ekfslam_edu.filter.linearisation`) and an optional :class:`BiasBlock`."""
        if not isinstance(sensor, RangeBearing):
            raise TypeError(f"sensor must be a RangeBearing noise model, got {type(sensor).__name__}")
        if not (isinstance(linearisation, type) and issubclass(linearisation, Standard)):
            raise TypeError(f"linearisation must be a class of filter.linearisation, got {linearisation!r}")
        if bias is not None and not isinstance(bias, BiasBlock):
            raise TypeError(f"bias must be a BiasBlock or None, got {type(bias).__name__}")
        self = cls.__new__(cls)
        self._setup(pose, pose_cov, wheelbase, odometry, sensor, linearisation, bias, gate_probability, joseph,
                    capacity, min_landmark_range)
        return self

    def _setup(self, pose, pose_cov, wheelbase, odometry, sensor, linearisation, bias, gate_probability,
               joseph, capacity, min_landmark_range) -> None:
        pose = finite_array(pose, "pose", (3,))
        pose[2] = wrap_angle(float(pose[2]))
        pose_cov = np.zeros((3, 3)) if pose_cov is None else covariance(pose_cov, "pose_cov", 3)
        self.wheelbase = positive_scalar(wheelbase, "wheelbase")
        self.odometry, self.sensor, self.bias_block = odometry, sensor, bias
        self.min_landmark_range = positive_scalar(min_landmark_range, "min_landmark_range")
        if gate_probability is None:
            self.gate = None
        else:
            p = finite_scalar(gate_probability, "gate_probability")
            if not 0.0 < p < 1.0:
                raise ValueError(f"gate_probability must lie in (0, 1), got {p}")
            self.gate = chi2_gate_2dof(p)
        self.joseph = _validate.boolean(joseph, "joseph")
        if isinstance(capacity, bool) or not isinstance(capacity, numbers.Integral) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}")
        self._allocate(pose, pose_cov, bias, int(capacity))
        self._point_rows: dict[int, np.ndarray] = {}    # n → rows of x, y of the robot and every landmark
        self.linearisation = linearisation(self._mu[:3].copy())

    # ------------------------------------------------------------ the noise constants (views of the models)
    k = _model_field("odometry", "k", "The odometry model's ``k`` (``σ = k|Δs|`` per wheel).")
    k_r = _model_field("sensor", "k_r", "eq. 10's range coefficient.")
    k_phi = _model_field("sensor", "k_phi", "eq. 10's bearing coefficient.")
    sigma_r_min = _model_field("sensor", "sigma_r_min", "The range noise floor (m).")
    sigma_phi_min = _model_field("sensor", "sigma_phi_min", "The bearing noise floor (rad).")

    def noise(self, r: float, phi: float) -> np.ndarray:
        """The filter's measurement noise ``Q`` for an observation ``(r, φ)`` (eq. 10 with floors, φ wrapped)."""
        return self.sensor.cov(r, phi)

    # ------------------------------------------------------------ the observation model (with the biases)
    def _observation(self, marker_id: int, i: int, z_hat, H_nu):
        """``(ẑ, H, cols)`` of the landmark at row ``i``: ``H`` (eq. 13-14, at the linearisation's point, with
        the bias block's columns if any) acts on the state columns ``cols``."""
        H_nu = self.linearisation.observation_jacobian(marker_id, H_nu)
        if self.bias_block is None:
            return z_hat, H_nu, [0, 1, 2, i, i + 1]
        z_b, D, H_b = biases.bias_jacobian(z_hat, self._mu[biases.SENSOR_ROWS])
        return z_b, np.hstack((D @ H_nu, H_b)), [0, 1, 2, i, i + 1, 3, 4, 5, 6]

    # ------------------------------------------------------------ for data association (no state change)
    def predicted_observation(self, marker_id: int, Q: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(ẑ, S)`` of a mapped marker: the expected ``(r, φ)`` and its innovation covariance.

        ``S = H Σ Hᵀ + Q`` (eq. 14-15) with ``Q`` from the noise model at ``ẑ`` unless given. Data
        association compares observations with this before deciding which landmark they belong to;
        the state is not changed.
        """
        i = self.index(marker_id)
        Q = None if Q is None else check_measurement_cov(Q)
        z_hat, H_nu = measurement.observe(self._mu[:3], self._mu[i:i + 2])
        z_hat, H_nu, cols = self._observation(int(marker_id), i, z_hat, H_nu)
        if Q is None:
            Q = self.sensor.cov_unchecked(float(z_hat[0]), float(z_hat[1]))
        S = H_nu @ self._cov[np.ix_(cols, cols)] @ H_nu.T + Q
        return z_hat, 0.5 * (S + S.T)

    # ------------------------------------------------------------ update / augmentation
    def refusal(self, r: float, phi: float, new: bool = True) -> tuple[str, str] | None:
        """``None`` if an observation ``(r, φ)`` is usable, else ``(reason, message)`` — what :meth:`update`
        raises as :class:`ObservationRefused` (``new``: it would found a landmark)."""
        if not (math.isfinite(r) and math.isfinite(phi)):
            return "not finite", f"r={r!r}, phi={phi!r}: range and bearing must be finite"
        if r <= 0:
            return "range not positive", f"r must be > 0, got {r}"
        if abs(phi) > self.MAX_ABS_BEARING:
            return "bearing unusable", (f"phi={phi!r} is not a usable bearing: |phi| must be "
                                        f"<= {self.MAX_ABS_BEARING:g} rad")
        if new and r < self.min_landmark_range:
            return "too close for a new landmark", (f"r={r!r} m is below min_landmark_range="
                                                   f"{self.min_landmark_range!r} m: too close to initialise a landmark")
        return None

    def update(self, marker_id: int, r: float, phi: float, Q: ArrayLike | None = None) -> UpdateResult:
        """Use one observation ``(r, φ)`` of marker ``marker_id``.

        A known id gives an EKF update (eq. 14-15); a new id is added to the map (eq. 17-20).
        ``Q`` overrides the noise model (eq. 10, evaluated at the wrapped ``φ``) for this observation.
        Every argument is checked, and the new state computed and checked, before the state changes,
        so a rejected call leaves the filter as it was.
        """
        marker_id = check_marker_id(marker_id)
        r, phi = finite_scalar(r, "r"), finite_scalar(phi, "phi")
        refused = self.refusal(r, phi, new=marker_id not in self._slots)
        if refused is not None:
            raise ObservationRefused(*refused)
        z = np.array([r, wrap_angle(phi)])
        Q = self.sensor.cov_unchecked(r, float(z[1])) if Q is None else check_measurement_cov(Q)
        if not math.isfinite(Q[0, 0] + Q[1, 1]):        # float products: inf, no raise
            raise ObservationRefused("noise overflows", f"the noise model's Q at r={r!r} overflows: "
                                     f"k_r={self.k_r!r}, k_phi={self.k_phi!r} or r are too large")
        if marker_id in self._slots:
            return self._correct(marker_id, z, Q)
        self._augment(marker_id, z, Q)
        return UpdateResult(marker_id=marker_id, new_landmark=True, accepted=True, z=z)

    def _correct(self, marker_id: int, z: np.ndarray, Q: np.ndarray) -> UpdateResult:
        """eq. 14-15 with ``H_t = H_ν F_i``, using only the five columns of Σ that ``F_i`` picks."""
        n, mu, P = self._n, self._mu, self._cov
        i = self._index(marker_id)
        z_hat, H_nu = measurement.observe_unchecked(mu[:3], mu[i:i + 2])   # ẑ and H_ν (eq. 11-13)
        z_hat, H_nu, cols = self._observation(marker_id, i, z_hat, H_nu)  # the columns H_t = H_ν F_i touches (eq. 14)
        nu = z - z_hat
        nu[1] = wrap_angle(float(nu[1]))
        with np.errstate(over="ignore", invalid="ignore"):
            PHt = P[:n].take(cols, axis=1) @ H_nu.T              # Σ H_tᵀ (n x 2)
            S = H_nu @ PHt.take(cols, axis=0) + Q                # S = H_t Σ H_tᵀ + Q
            S = 0.5 * (S + S.T)
            L = numerics.cholesky_2x2(S, f"innovation covariance S of marker {marker_id}")   # S = L Lᵀ
            w = numerics.whiten(L, nu)
            nis = float(w @ w)                                   # νᵀ S⁻¹ ν = wᵀ w
            accepted = self.gate is None or nis <= self.gate     # the optional Mahalanobis gate
            if accepted:
                W = numerics.whiten(L, PHt)                      # W = Σ H_tᵀ L⁻ᵀ, so K S Kᵀ = W Wᵀ
                K = numerics.unwhiten_gain(L, W)                 # K = Σ H_tᵀ S⁻¹          (eq. 15)
                self._commit_correction(mu[:n] + K @ nu, K, W, H_nu, cols, Q, marker_id)
        return UpdateResult(marker_id=marker_id, new_landmark=False, accepted=accepted, z=z,
                            z_hat=z_hat, innovation=nu, S=S, nis=nis)

    def _commit_correction(self, new_mu, K, W, H_nu, cols, Q, marker_id) -> None:
        """``μ ← μ + K ν`` and ``Σ ← Σ − K S Kᵀ = Σ − W Wᵀ`` (or the Joseph form), after checking they are finite;
        then the linearisation's own step (the invariant retraction). Consider mode keeps the biases."""
        n, P, h = self._n, self._cov, self._head
        # W Wᵀ = K S Kᵀ ≤ Σ, so finite W and K mean Σ − W Wᵀ cannot overflow
        if not numerics.all_finite(new_mu, K):
            raise ValueError(f"the update with marker {marker_id} gives a non-finite state: "
                             "the observation or Q is too extreme")
        consider = self.bias_block is not None and self.bias_block.consider
        if consider:                                  # Schmidt: zero gain for the biases ...
            new_mu[3:h] = self._mu[3:h]
            keep_P = P[3:h, 3:h].copy()
        rows = self._point_rows.get(n)
        if rows is None:
            rows = self._point_rows[n] = np.r_[0, 1, h:n]
        saved = self.linearisation.before_correction(self._mu, new_mu, rows)
        new_mu[2] = wrap_angle(float(new_mu[2]))
        if self.joseph:
            out = self._joseph_scratch(n)
            numerics.joseph_update(P[:n, :n], K, H_nu, cols, Q, out)
            if not numerics.all_finite(out):
                raise ValueError(f"the Joseph-form update with marker {marker_id} gives a non-finite Σ")
            P[:n, :n] = out
        else:
            numerics.symmetric_downdate(P, W, n)
        self._mu[:n] = new_mu
        if saved is not None:
            self.linearisation.after_correction(saved, self._mu, P, n, rows)
        if consider:
            P[3:h, 3:h] = keep_P                      # ... so P_bb stays; P_ab − W_a W_bᵀ is already right

    def _augment(self, marker_id: int, z: np.ndarray, Q: np.ndarray) -> None:
        """eq. 17-20: append ``m = g(ξ, z)`` (eq. 17) with ``Σ_m = G_p Σ_ξ G_pᵀ + G_z Q G_zᵀ`` (eq. 18; ``G_p``,
        ``G_z``: eq. 19-20) and ``Σ_mx = G_p Σ_ξ,·`` (unnumbered in the article); with a bias block on the
        de-biased ``z_c``, ``Q_c`` plus the bias terms (:mod:`~ekfslam_edu.filter.bias`)."""
        n = self._n
        if self.bias_block is not None:
            b = self._mu[biases.SENSOR_ROWS].copy()
            z, dzc_db = biases.debias(z, b)
            Dinv = np.diag([1.0 / (1.0 + b[1]), 1.0 / (1.0 + b[3])])
            Q = Dinv @ Q @ Dinv
        with np.errstate(over="ignore", invalid="ignore"):
            m, G_p, G_z = measurement.inverse_observe_unchecked(self._mu[:3], float(z[0]), float(z[1]))   # eq. 17, 19-20
            G_p = self.linearisation.landmark_jacobian(m, G_p)
            cross = G_p @ self._cov[:3, :n]                  # Σ_mx (2 x n): correlation with everything
            block = G_p @ self._cov[:3, :3] @ G_p.T + G_z @ Q @ G_z.T        # Σ_m (eq. 18)
            block = 0.5 * (block + block.T)
            if self.bias_block is not None:
                cross, block = biases.landmark_bias_terms(self._cov, n, G_p, G_z @ dzc_db, cross, block)
        if not numerics.all_finite(m, cross, block):
            raise ValueError(f"new marker {marker_id} (r={z[0]!r}, phi={z[1]!r}) gives a non-finite "
                             "landmark or covariance: the observation or Q is too extreme")
        if n + 2 > min(self._mu.size, self._cov.shape[0]):   # the store or Σ's rows are full
            self._grow()
        mu, P = self._mu, self._cov
        mu[n:n + 2] = m
        P[n:n + 2, :n] = cross
        P[:n, n:n + 2] = cross.T
        P[n:n + 2, n:n + 2] = block
        self._slots[marker_id] = (n - self._head) // LANDMARK_DIM
        self._n = n + 2
        self.linearisation.added(marker_id, m)

    def _removed(self, marker_id: int) -> None:
        self.linearisation.removed(marker_id)
