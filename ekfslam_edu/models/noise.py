"""Typed noise models (in the spirit of GTSAM's ``noiseModel``): each has ``.cov(...)`` and ``.sample(rng, ...)``.

- :class:`WheelSlip` — the article's odometry noise: each wheel's displacement error has standard
  deviation ``k |Δs|`` (``Σ_u = diag((k Δs_l)², (k Δs_r)²)``, propagated by eq. 2 through ``G_u′``,
  eq. 4; ordered ``u = [Δs_l, Δs_r]``; the article prints no ``Σ_u`` matrix).
- :class:`RangeBearing` — the article's measurement noise, eq. 10 with floors:
  ``σ_r = max(k_r r, σ_r,min)``, ``σ_φ = max(k_φ |φ|, σ_φ,min)`` (φ wrapped), ``Q = diag(σ_r², σ_φ²)``.

An odometry model's ``cov(ds_l, ds_r, dt=None)`` may use the step's duration ``dt`` (seconds; ``None``:
unknown); :class:`WheelSlip` does not. ``from_mapping(d, where)`` parses a configuration's keys
(:data:`ODOMETRY_KEYS`, :data:`SENSOR_KEYS`), naming ``where`` and the key in every error, and
``to_mapping()`` gives them back. The ``*_unchecked`` methods are the filter's kernels (arguments checked
once by the caller); the others check theirs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.util.validate import finite_scalar

ODOMETRY_KEYS = ("k",)
SENSOR_KEYS = ("k_r", "k_phi", "sigma_r_min", "sigma_phi_min")


def nonnegative(d: Mapping, key: str, where: str) -> float:
    """``d[key]`` as a finite float ≥ 0, or ``ValueError`` naming ``where`` and ``key``."""
    if key not in d:
        raise ValueError(f"{where}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{where}: {key!r} must be a finite number >= 0, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class WheelSlip:
    """Odometry noise ``σ_l,r = k |Δs_l,r|``, independent wheels (``Σ_u`` of eq. 2; ``k`` dimensionless).

    A robot standing still is certain of standing still; ``dt`` is accepted and not used.
    """

    k: float

    def __post_init__(self):
        object.__setattr__(self, "k", nonnegative({"k": self.k}, "k", "WheelSlip"))

    @classmethod
    def from_mapping(cls, d: Mapping, where: str = "noise") -> WheelSlip:
        return cls(nonnegative(d, "k", where))

    def to_mapping(self) -> dict:
        return {"k": self.k}

    def cov(self, ds_l: float, ds_r: float, dt: float | None = None) -> np.ndarray:
        """``Σ_u = diag((k Δs_l)², (k Δs_r)²)`` (2 x 2, ordered ``[Δs_l, Δs_r]``)."""
        return self.cov_unchecked(finite_scalar(ds_l, "ds_l"), finite_scalar(ds_r, "ds_r"), dt)

    def cov_unchecked(self, ds_l: float, ds_r: float, dt: float | None = None) -> np.ndarray:
        """:meth:`cov` unchecked (products, not ``**``: an overflow gives inf, not an exception)."""
        sl, sr = self.k * ds_l, self.k * ds_r
        return np.array([[sl * sl, 0.0], [0.0, sr * sr]])

    def cov_steps(self, ds_l: np.ndarray, ds_r: np.ndarray, dt: np.ndarray | None = None) -> np.ndarray:
        """:meth:`cov_unchecked` of many steps at once, ``(K, 2, 2)``: the same products, so the same bits."""
        sl, sr = self.k * ds_l, self.k * ds_r
        out = np.zeros((np.size(sl), 2, 2))
        out[:, 0, 0], out[:, 1, 1] = sl * sl, sr * sr
        return out

    def sample(self, rng: np.random.Generator, ds_l: ArrayLike, ds_r: ArrayLike, dt: ArrayLike | None = None,
               size: tuple = ()) -> np.ndarray:
        """Draws of the wheel-displacement error ``[e_l, e_r] ~ N(0, Σ_u)``, shape ``size + broadcast(ds) + (2,)``.

        ``rng.standard_normal(shape) · k |Δs|``: one draw per wheel and sample, in that order.
        """
        std = self.k * np.abs(np.stack(np.broadcast_arrays(np.asarray(ds_l, float), np.asarray(ds_r, float)), -1))
        return rng.standard_normal(tuple(size) + std.shape) * std


@dataclass(frozen=True)
class RangeBearing:
    """Measurement noise, eq. 10 with floors: ``σ_r = max(k_r r, σ_r,min)``, ``σ_φ = max(k_φ |φ|, σ_φ,min)``.

    With both floors 0 this is eq. 10 exactly — and ``σ_φ = 0`` straight ahead (φ = 0), the
    overconfidence the floors prevent.
    """

    k_r: float
    k_phi: float
    sigma_r_min: float = 0.0
    sigma_phi_min: float = 0.0

    def __post_init__(self):
        d = {key: getattr(self, key) for key in SENSOR_KEYS}
        for key in SENSOR_KEYS:
            object.__setattr__(self, key, nonnegative(d, key, "RangeBearing"))

    @classmethod
    def from_mapping(cls, d: Mapping, where: str = "noise") -> RangeBearing:
        return cls(*(nonnegative(d, key, where) for key in SENSOR_KEYS))

    def to_mapping(self) -> dict:
        return {key: getattr(self, key) for key in SENSOR_KEYS}

    def std(self, r: ArrayLike, phi: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(σ_r, σ_φ)`` of eq. 10 with floors, on scalars or arrays (φ wrapped to (-π, π] first)."""
        return (np.maximum(self.k_r * np.asarray(r, dtype=float), self.sigma_r_min),
                np.maximum(self.k_phi * np.abs(wrap_angle(phi)), self.sigma_phi_min))

    def cov(self, r: float, phi: float) -> np.ndarray:
        """``Q = diag(σ_r², σ_φ²)`` at ``(r, φ)`` (eq. 10 with floors); ``r > 0``."""
        r = finite_scalar(r, "r")
        if r <= 0:
            raise ValueError(f"r must be > 0, got {r}")
        return self.cov_unchecked(r, wrap_angle(finite_scalar(phi, "phi")))

    def cov_unchecked(self, r: float, phi: float) -> np.ndarray:
        """:meth:`cov` unchecked, ``phi`` already wrapped. Products, not ``**``: an overflow gives inf."""
        sigma_r = max(self.k_r * r, self.sigma_r_min)
        sigma_phi = max(self.k_phi * abs(phi), self.sigma_phi_min)
        return np.array([[sigma_r * sigma_r, 0.0], [0.0, sigma_phi * sigma_phi]])

    def sample(self, rng: np.random.Generator, r: ArrayLike, phi: ArrayLike) -> np.ndarray:
        """Draws of the errors ``[e_r, e_φ] ~ N(0, Q)`` at the true ``(r, φ)``, shape ``broadcast(r, φ) + (2,)``:
        ``rng.standard_normal(shape + (2,))`` times :meth:`std` (range, bearing interleaved per observation)."""
        s_r, s_phi = self.std(r, phi)
        v = rng.standard_normal(np.broadcast_shapes(np.shape(s_r), np.shape(s_phi)) + (2,))
        return np.stack([s_r * v[..., 0], s_phi * v[..., 1]], axis=-1)
