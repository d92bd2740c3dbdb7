"""Where the filter linearises: the standard EKF, first-estimate Jacobians (FEJ) or the right-invariant EKF.

One :class:`~ekfslam_edu.filter.slam.EKFSLAM` runs every variant; its *linearisation* is a strategy object
(one per filter, built from the class the spec names) that the filter asks for each Jacobian and tells of
each step. The arrays are handed over explicitly; the strategy owns only its own bookkeeping.

- :class:`Standard`: every Jacobian at the newest estimate (eq. 3, 13, 19 as written).
- :class:`FirstEstimates` (Huang, Mourikis & Roumeliotis, IJRR 2010): ``G_ξ``'s heading column
  ``J (p̂_{k+1|k} − p̂_{k|k−1})`` from the *propagated* positions, ``H_ν`` (eq. 13) at ``p̂_{k|k−1}`` and each
  landmark's first estimate (kept by marker id), ``G_p`` (eq. 19) with heading column ``J (m̂ − p̂_{k|k−1})``.
  Then ``H N = 0`` and ``G_t N_k = N_{k+1}`` for the unobservable directions ``N = [I J p; 0 1; I J m_i]``.
- :class:`RightInvariant` (Barrau & Bonnabel 2015), kept in the course's coordinates: the state is an
  element of SE_{1+N}(2); eq. 6 *is* its prediction and eq. 15 its gain; the mean moves by the retraction
  ``exp(ξ) χ̂`` (:func:`~ekfslam_edu.models.geometry.se2_retract_points`) and ``Σ ← M Σ Mᵀ`` re-anchors the
  covariance, ``M = T(X̂⁺) T(X̂⁻)⁻¹``, ``T = I + t e_θᵀ``, ``t = [J p̂; 0; b: 0; J m̂_1; …]`` (:func:`anchor`).

:data:`BY_NAME` maps a configuration's ``"filter"`` value to the class (its ``name``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.models import measurement
from ekfslam_edu.models.geometry import se2_retract_points


class Standard:
    """The standard EKF: every Jacobian where the model gives it."""

    name: ClassVar[str] = "ekf"

    def __init__(self, pose: np.ndarray):
        pass

    def predicted(self, x: float, y: float) -> None:
        """The prediction is done; ``(x, y)`` is the position of ``ξ̂_{k+1|k}``."""

    def motion_jacobian(self, new_pose: np.ndarray, G_xi: np.ndarray) -> np.ndarray:
        """``G_ξ`` (eq. 3) for the step that ends at ``new_pose``: the model's, with :meth:`motion_column`."""
        G = np.array(G_xi, dtype=float)
        G[0, 2], G[1, 2] = self.motion_column(float(new_pose[0]), float(new_pose[1]), float(G[0, 2]), float(G[1, 2]))
        return G

    def motion_column(self, x: float, y: float, g0: float, g1: float) -> tuple[float, float]:
        """``G_ξ``'s heading column ``(G_ξ[0, 2], G_ξ[1, 2])`` (the rest of eq. 3 is the identity) for the step
        that ends at ``(x, y)``, given the model's ``(g0, g1) = (−Δs sin, Δs cos)``."""
        return g0, g1

    def observation_jacobian(self, marker_id: int, H_nu: np.ndarray) -> np.ndarray:
        """``H_ν`` (eq. 13) of a re-observed marker."""
        return H_nu

    def landmark_jacobian(self, m: np.ndarray, G_p: np.ndarray) -> np.ndarray:
        """``G_p`` (eq. 19) a new landmark at ``m`` is initialised with."""
        return G_p

    def added(self, marker_id: int, m: np.ndarray) -> None:
        """Landmark ``marker_id`` joined the map at ``m``."""

    def removed(self, marker_id: int) -> None:
        """Landmark ``marker_id`` left the map."""

    def before_correction(self, mu: np.ndarray, new_mu: np.ndarray, rows: np.ndarray) -> Any:
        """Called with the state before and the linear ``μ + K ν`` after an update; what it returns goes to
        :meth:`after_correction` (``None``: nothing to do)."""
        return None

    def after_correction(self, saved: Any, mu: np.ndarray, P: np.ndarray, n: int, rows: np.ndarray) -> None:
        """Adjust the committed mean ``mu`` and covariance ``P[:n, :n]`` in place."""


class FirstEstimates(Standard):
    """First-estimate Jacobians; landmarks' first estimates are kept by marker id (no search per update)."""

    name: ClassVar[str] = "fej"

    def __init__(self, pose: np.ndarray):
        self._px, self._py = float(pose[0]), float(pose[1])   # p̂_{k|k−1}
        self._first: dict[int, np.ndarray] = {}              # marker id → m̂ at initialisation

    @property
    def first_estimates(self) -> dict[int, np.ndarray]:
        """``{marker_id: m̂}`` where each landmark's Jacobians are evaluated (its initial estimate)."""
        return {mid: m.copy() for mid, m in self._first.items()}

    @property
    def propagated_position(self) -> np.ndarray:
        """``p̂_{k|k−1}``: the robot position after the last prediction, before its updates."""
        return np.array([self._px, self._py])

    def predicted(self, x: float, y: float) -> None:
        self._px, self._py = x, y

    def motion_column(self, x: float, y: float, g0: float, g1: float) -> tuple[float, float]:
        return -(y - self._py), x - self._px

    def jacobian_at_first_estimates(self, marker_id: int) -> np.ndarray:
        """``H_ν`` (eq. 13) of ``marker_id`` at ``p̂_{k|k−1}`` and its first estimate: what the update uses."""
        pose = np.array([self._px, self._py, 0.0])
        return measurement.observe_unchecked(pose, self._first[int(marker_id)])[1]

    def observation_jacobian(self, marker_id: int, H_nu: np.ndarray) -> np.ndarray:
        return self.jacobian_at_first_estimates(marker_id)

    def landmark_jacobian(self, m: np.ndarray, G_p: np.ndarray) -> np.ndarray:
        G = G_p.copy()
        G[0, 2] = -(m[1] - self._py)
        G[1, 2] = m[0] - self._px
        return G

    def added(self, marker_id: int, m: np.ndarray) -> None:
        self._first[int(marker_id)] = np.array(m, dtype=float)

    def removed(self, marker_id: int) -> None:
        del self._first[int(marker_id)]


class RightInvariant(Standard):
    """The right-invariant update: the retraction of the mean and ``Σ ← M Σ Mᵀ`` on the point rows."""

    name: ClassVar[str] = "invariant"

    def before_correction(self, mu: np.ndarray, new_mu: np.ndarray, rows: np.ndarray) -> tuple:
        qx, qy = mu[rows[0::2]], mu[rows[1::2]]                       # X̂⁻'s points
        return qx, qy, new_mu[rows[0::2]] - qx, new_mu[rows[1::2]] - qy, float(new_mu[2] - mu[2])

    def after_correction(self, saved: tuple, mu: np.ndarray, P: np.ndarray, n: int, rows: np.ndarray) -> None:
        qx, qy, dx, dy, a = saved
        new_x, new_y = se2_retract_points(qx, qy, dx, dy, a)
        mu[rows[0::2]], mu[rows[1::2]] = new_x, new_y
        u = np.zeros(n)                                        # M = I + u e_θᵀ, u = J (q⁺ − q⁻)
        u[rows[0::2]], u[rows[1::2]] = qy - new_y, new_x - qx
        v = P[2, :n] + (0.5 * P[2, 2]) * u                     # M Σ Mᵀ = Σ + u vᵀ + v uᵀ, exactly symmetric
        uv = u[:, None] * v                                    # v uᵀ is its transpose, product for product
        P[:n, :n] += uv + uv.T


def anchor(X: ArrayLike, skip: int = 0) -> np.ndarray:
    """``t`` of ``T(X) = I + t e_θᵀ``: ``J p`` at the position rows, 0 at θ and at the ``skip`` bias rows
    after the pose (they do not rotate), ``J m_i`` at the landmarks."""
    X = np.asarray(X, dtype=float)
    t = np.zeros(X.size)
    t[0], t[1] = -X[1], X[0]
    t[3 + skip::2], t[4 + skip::2] = -X[4 + skip::2], X[3 + skip::2]
    return t


def retract(X: ArrayLike, delta: ArrayLike, skip: int = 0) -> np.ndarray:
    """``exp(ξ) χ̂`` for the additive correction ``delta`` of the state ``X`` (``ξ = T(X)⁻¹ δ``): the invariant
    mean update; ``θ ← θ + δ_θ`` (not wrapped here), the ``skip`` bias rows add."""
    X, delta = np.asarray(X, dtype=float), np.asarray(delta, dtype=float)
    rows = np.r_[0, 1, 3 + skip:X.size]
    out = X + delta
    out[rows[0::2]], out[rows[1::2]] = se2_retract_points(X[rows[0::2]], X[rows[1::2]], delta[rows[0::2]],
                                                          delta[rows[1::2]], float(delta[2]))
    return out


#: a configuration's ``"filter"`` value → the linearisation
BY_NAME: dict[str, type[Standard]] = {c.name: c for c in (Standard, FirstEstimates, RightInvariant)}
