"""Time-correlated (coloured) range-bearing noise: a Gauss–Markov error per landmark on top of white noise.

On MR.CLAM the errors of successive sightings of one landmark are not independent: against Vicon, the
range errors of sightings 0.5 s apart correlate at ≈ 0.95, 10 s apart at ≈ 0.4, a minute apart not at all
(docs/mrclam_noise_fit.md). A filter that treats them as white averages the same error again and again and
grows overconfident in the map and in the pose. :class:`ColouredRangeBearing` splits eq. 10's ``Q`` (with
floors) into a white part and a per-landmark error ``b = [b_r, b_φ]`` that is a first-order Gauss–Markov
process in time:

- ``Σ_b = diag(f_r Q_rr, f_φ Q_φφ)`` with ``Q`` at the landmark's first sighting; each sighting's white
  part is ``Q_white = diag((1 − f_r) Q_rr, (1 − f_φ) Q_φφ)`` at its own ``Q`` (:meth:`split`);
- between sightings ``Δt`` apart, ``b ← Φ b + w`` with ``Φ = diag(e^{−Δt/τ_r}, e^{−Δt/τ_φ})`` and
  ``cov w = Σ_b − Φ Σ_b Φ``, so the error's correlation is ``f e^{−Δt/τ}`` — what :func:`correlation` gives
  and :mod:`ekfslam_edu.evaluation.measurement_correlation` fits.

``f = 0`` is white noise (eq. 10 exactly as before).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

COLOURED_KEYS = ("coloured_range_share", "coloured_range_tau_s", "coloured_bearing_share", "coloured_bearing_tau_s")


def _check(v, key: str, where: str, lo: float, hi: float, open_lo: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or v > hi or (v <= lo if open_lo else v < lo):
        raise ValueError(f"{where}: {key!r} must be a number in {'(' if open_lo else '['}{lo:g}, {hi:g}], got {v!r}")
    return float(v)


@dataclass(frozen=True)
class ColouredRangeBearing:
    """Shares ``f_r, f_φ ∈ [0, 1)`` of eq. 10's variances that are a per-landmark Gauss–Markov error with time
    constants ``τ_r, τ_φ`` (seconds, > 0). See the module docstring."""

    range_share: float
    range_tau_s: float
    bearing_share: float
    bearing_tau_s: float

    def __post_init__(self):
        where = "ColouredRangeBearing"
        object.__setattr__(self, "range_share", _check(self.range_share, "range_share", where, 0.0, 0.99, False))
        object.__setattr__(self, "bearing_share", _check(self.bearing_share, "bearing_share", where, 0.0, 0.99, False))
        object.__setattr__(self, "range_tau_s", _check(self.range_tau_s, "range_tau_s", where, 0.0, 1e6, True))
        object.__setattr__(self, "bearing_tau_s", _check(self.bearing_tau_s, "bearing_tau_s", where, 0.0, 1e6, True))

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], where: str = "noise") -> ColouredRangeBearing:
        missing = [k for k in COLOURED_KEYS if k not in d]
        if missing:
            raise ValueError(f"{where}: missing key {missing[0]!r}")
        return cls(*(d[k] for k in COLOURED_KEYS))

    def to_mapping(self) -> dict:
        return dict(zip(COLOURED_KEYS, (self.range_share, self.range_tau_s, self.bearing_share, self.bearing_tau_s),
                        strict=True))

    @property
    def shares(self) -> np.ndarray:
        return np.array([self.range_share, self.bearing_share])

    def split(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Q_white, Σ_b)`` of a diagonal eq. 10 ``Q``: the white part and the coloured error's covariance."""
        Q = np.asarray(Q, dtype=float)
        if Q.shape != (2, 2):
            raise ValueError(f"Q must be 2 x 2, got shape {Q.shape}")
        S_b = np.diag(self.shares * np.diag(Q))
        return Q - S_b, S_b

    def transition(self, dt: float) -> np.ndarray:
        """``diag(Φ)`` after ``dt ≥ 0`` seconds: ``(e^{−dt/τ_r}, e^{−dt/τ_φ})``."""
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f"dt must be a finite number >= 0, got {dt!r}")
        return np.exp(-dt / np.array([self.range_tau_s, self.bearing_tau_s]))

    def correlation(self, lag_s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Correlation of one landmark's range and bearing errors ``lag_s`` seconds apart: ``(f_r e^{−lag/τ_r},
        f_φ e^{−lag/τ_φ})`` (arrays over ``lag_s``)."""
        lag = np.asarray(lag_s, dtype=float)
        return (self.range_share * np.exp(-lag / self.range_tau_s),
                self.bearing_share * np.exp(-lag / self.bearing_tau_s))

    def sample(self, rng: np.random.Generator, t: ArrayLike, Q: ArrayLike) -> np.ndarray:
        """Errors ``(len(t), 2)`` of one landmark sighted at increasing times ``t`` with eq. 10 covariance ``Q``
        (one 2 x 2, or one per sighting): the Gauss–Markov part (drawn first, two normals per sighting) plus
        white noise (two more)."""
        t = np.asarray(t, dtype=float)
        Q = np.broadcast_to(np.asarray(Q, dtype=float), (t.size, 2, 2))
        var = np.diagonal(Q, axis1=1, axis2=2)
        stat = self.shares * var[0]                       # the landmark's Σ_b: fixed at its first sighting
        z = rng.standard_normal((t.size, 4))
        b = np.empty((t.size, 2))
        b[0] = np.sqrt(stat) * z[0, :2]
        for k in range(1, t.size):
            phi = self.transition(float(t[k] - t[k - 1]))
            b[k] = phi * b[k - 1] + np.sqrt(stat * (1 - phi * phi)) * z[k, :2]
        white = np.sqrt((1.0 - self.shares) * var) * z[:, 2:]
        return b + white
