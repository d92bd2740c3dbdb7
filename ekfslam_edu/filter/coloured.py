"""EKF-SLAM whose landmarks carry their own measurement error, and a rule to recover a lost pose.

:class:`ColouredEKFSLAM` is :class:`~ekfslam_edu.filter.slam.EKFSLAM` with a
:class:`~ekfslam_edu.models.coloured_noise.ColouredRangeBearing` model: every landmark ``m_i`` gets two more
state rows, its error ``b_i = [b_r, b_φ]`` (a Gauss–Markov process in time), right after it in the order
added. With ``Q`` eq. 10's noise (with floors) at the sighting:

- new landmark (eq. 17-20): ``m_i`` from the raw ``z`` with the whole ``Q``; ``b_i`` from its prior
  ``N(0, Σ_b)`` with ``cov(m̂_i − m_i, b̂_i − b_i) = −G_z Σ_b`` (the landmark was placed with the error in it);
- re-observation: ``ẑ = h(ξ, m_i) + b_i``, ``H = [H_ν F_i, I]`` on the columns of ``ξ``, ``m_i``, ``b_i``,
  with the white part ``Q_white`` of ``Q`` (eq. 14-15);
- time: before each use, ``b_i ← Φ b_i`` and its rows and columns of ``Σ`` by ``Φ``, ``Σ_bb += Σ_b − Φ Σ_b Φ``
  for the time since its last use — exact, since nothing else moves ``b_i`` (``predict`` needs ``dt``).

The error rows are an explicit block of the state with their own index (:meth:`~ekfslam_edu.filter.state.
StateStore.error_index`, beside the landmarks' :meth:`~ekfslam_edu.filter.state.StateStore.index`), so
``landmark_ids``, ``landmarks`` and ``n_landmarks`` are the landmarks as they are; ``mean``, ``cov`` and
``state_dim`` are the whole state. They are not points: the right-invariant retraction leaves them alone.
``recovery`` (:class:`~ekfslam_edu.models.odometry_noise.GateRecovery`) widens the pose after refusals in a row.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.results import UpdateResult
from ekfslam_edu.models import measurement
from ekfslam_edu.models.coloured_noise import ColouredRangeBearing
from ekfslam_edu.models.odometry_noise import GateRecovery


class ColouredEKFSLAM(EKFSLAM):
    """:class:`EKFSLAM` with per-landmark coloured measurement errors and gate recovery (module docstring)."""

    @classmethod
    def from_models(cls, pose: ArrayLike, pose_cov: ArrayLike | None = None, *,
                    coloured: ColouredRangeBearing | None = None, recovery: GateRecovery | None = None,
                    **kwargs: Any) -> ColouredEKFSLAM:
        """``EKFSLAM.from_models`` plus ``coloured`` (a ColouredRangeBearing or ``None``: white noise) and
        ``recovery`` (a GateRecovery or ``None``)."""
        self = super().from_models(pose, pose_cov, **kwargs)
        self.coloured, self.recovery = coloured, recovery
        self.time = 0.0                     # seconds since the start (the sum of predict's dt)
        self._used: dict[int, float] = {}   # landmark → the time its error was last brought forward
        self._prior: dict[int, np.ndarray] = {}   # landmark → Σ_b
        self._refused, self._refused_ids, self.recoveries = 0, set(), 0
        return self

    # ------------------------------------------------------------ the error block's view
    def measurement_error(self, marker_id: int) -> np.ndarray:
        """The current estimate of landmark ``marker_id``'s error ``[b_r, b_φ]`` (``KeyError`` if it has none)."""
        self.index(marker_id)
        if not self._has_error(int(marker_id)):
            raise KeyError(f"marker {marker_id} has no error state (white noise)")
        j = self._error_index(int(marker_id))
        return self._mu[j:j + 2].copy()

    # ------------------------------------------------------------ time and the errors' dynamics
    def predict(self, ds_l: float, ds_r: float, dt: float | None = None) -> None:
        super().predict(ds_l, ds_r, dt)
        if dt is not None:
            self.time += float(dt)

    def _stepped(self, dt: list | None) -> None:
        if dt is not None:
            for d in dt:                  # one addition per step, as predict makes them
                self.time += d

    def _bring_forward(self, marker_id: int) -> None:
        dt = self.time - self._used[marker_id]
        if dt <= 0:
            return
        j, n, P = self._error_index(marker_id), self._n, self._cov
        phi = self.coloured.transition(dt)
        P[j:j + 2, :n] *= phi[:, None]
        P[:n, j:j + 2] *= phi[None, :]
        prior = self._prior[marker_id]
        P[j, j] += prior[0, 0] * (1.0 - phi[0] * phi[0])
        P[j + 1, j + 1] += prior[1, 1] * (1.0 - phi[1] * phi[1])
        self._mu[j:j + 2] *= phi
        self._used[marker_id] = self.time

    def _has_error(self, marker_id: int) -> bool:
        return self.coloured is not None and int(marker_id) in self._error_slots

    # ------------------------------------------------------------ observation model, association, update
    def noise(self, r: float, phi: float) -> np.ndarray:
        """The noise of a re-observation: eq. 10's ``Q`` (with floors) less the landmark error's share."""
        Q = super().noise(r, phi)
        return Q if self.coloured is None else self.coloured.split(Q)[0]

    def _observation(self, marker_id: int, i: int, z_hat, H_nu):
        z_hat, H, cols = super()._observation(marker_id, i, z_hat, H_nu)
        if not self._has_error(marker_id):
            return z_hat, H, cols
        j = self._error_index(marker_id)
        H2 = np.zeros((2, H.shape[1] + 2))
        H2[:, :-2] = H
        H2[0, -2] = H2[1, -1] = 1.0
        return z_hat + self._mu[j:j + 2], H2, list(cols) + [j, j + 1]

    def observation_rows(self, marker_id: int) -> tuple[np.ndarray, np.ndarray]:
        """``(ẑ, H)`` of ``marker_id`` with its error brought forward to now: ``H`` the full ``2 x n`` rows
        (what joint compatibility stacks, :class:`~ekfslam_edu.association.compatibility.MapPrediction`)."""
        i = self.index(marker_id)
        if self._has_error(int(marker_id)):
            self._bring_forward(int(marker_id))
        z_hat, H_nu = measurement.observe(self._mu[:3], self._mu[i:i + 2])
        z_hat, H, cols = self._observation(int(marker_id), i, z_hat, H_nu)
        rows = np.zeros((2, self._n))
        rows[:, cols] = H
        return z_hat, rows

    def predicted_observation(self, marker_id: int, Q: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        if self._has_error(int(marker_id)):
            self._bring_forward(int(marker_id))
        return super().predicted_observation(marker_id, self.noise(*self._predicted_z(marker_id)) if Q is None else Q)

    def _predicted_z(self, marker_id: int):
        i = self.index(marker_id)
        z_hat, _ = measurement.observe(self._mu[:3], self._mu[i:i + 2])
        if self._has_error(int(marker_id)):
            z_hat = z_hat + self._mu[self._error_index(int(marker_id)):][:2]
        return float(z_hat[0]), float(z_hat[1])

    def update(self, marker_id: int, r: float, phi: float, Q: ArrayLike | None = None) -> UpdateResult:
        """:meth:`EKFSLAM.update` with the landmark's error: a new landmark gets its error rows, a re-observation
        uses the error brought forward in time and the white part of ``Q``; then the recovery rule."""
        try:
            Q_all = None if self.coloured is None or Q is not None else EKFSLAM.noise(self, r, phi)
        except (TypeError, ValueError):
            Q_all = None                          # a bad observation: EKFSLAM.update refuses it with the reason
        if Q_all is None:
            res = super().update(marker_id, r, phi, Q)
        elif int(marker_id) not in self._slots:
            res = super().update(marker_id, r, phi, Q_all)
            if res.new_landmark and int(marker_id) in self._slots:
                self._add_error(int(marker_id), res.z, Q_all)
        else:
            self._bring_forward(int(marker_id))
            res = super().update(marker_id, r, phi, self.coloured.split(Q_all)[0])
        if self.recovery is not None and not res.new_landmark:
            if res.accepted:
                self._refused, self._refused_ids = 0, set()
            else:
                self._refused += 1
                self._refused_ids.add(int(marker_id))
            if self.recovery.fires(self._refused, len(self._refused_ids)):
                self._cov[:3, :3] += self.recovery.widening()
                self._refused, self._refused_ids = 0, set()
                self.recoveries += 1
        return res

    def _add_error(self, marker_id: int, z, Q) -> None:
        n = self._n
        _, _, G_z = measurement.inverse_observe_unchecked(self._mu[:3], float(z[0]), float(z[1]))
        i = self._index(marker_id)
        if n + 2 > min(self._mu.size, self._cov.shape[0]):
            self._grow()
        mu, P = self._mu, self._cov
        S_b = self.coloured.split(Q)[1]
        mu[n:n + 2] = 0.0
        P[n:n + 2, :n] = 0.0
        P[:n, n:n + 2] = 0.0
        P[n:n + 2, n:n + 2] = S_b
        c = -G_z @ S_b
        P[i:i + 2, n:n + 2] = c
        P[n:n + 2, i:i + 2] = c.T
        self._append_error_block(marker_id)
        self._used[marker_id], self._prior[marker_id] = self.time, S_b
        self._set_point_rows()

    def _set_point_rows(self) -> None:
        """The rows the invariant retraction rotates: the robot's position and the landmarks, not the errors."""
        rows = [0, 1] + [k for m in self.landmark_ids for k in (self._index(m), self._index(m) + 1)]
        self._point_rows = {self._n: np.array(rows, dtype=int)}

    def remove_landmark(self, marker_id: int) -> None:
        """:meth:`EKFSLAM.remove_landmark`: the landmark and its error block leave the state."""
        super().remove_landmark(marker_id)
        self._used.pop(int(marker_id), None)
        self._prior.pop(int(marker_id), None)
        self._set_point_rows()
