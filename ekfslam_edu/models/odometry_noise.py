"""Odometry noise with the structure measured on MR.CLAM: forward and heading errors, per unit distance and turn.

:class:`ForwardHeading` replaces independent wheels by independent *forward* and *heading* errors
(``Δs = (Δs_r + Δs_l)/2``, ``Δθ = (Δs_r − Δs_l)/b``, eq. 1):

- ``σ_s² = a² |Δs|`` (forward, per metre driven),
- ``σ_θ² = c² |Δs| + d² |Δθ| + e² |Δθ|_in place`` (heading: per metre driven, per radian turned while
  driving, per radian turned in place — a step is *in place* when ``|Δs| < INPLACE · (b/2) |Δθ|``).

Variances proportional to ``|Δs|`` and ``|Δθ|`` (not ``Δs²``) add up the same however a motion is cut
into steps, so a command gap no longer carries most of the run's variance. In wheel coordinates
(``u = [Δs_l, Δs_r]``, the order of ``Σ_u`` in eq. 2) ``Σ_u = J diag(σ_s², σ_θ²) Jᵀ`` with
``J = [[1, −b/2], [1, b/2]]``: independent forward and heading errors are correlated wheels (ρ → +1 when
the forward error dominates). :class:`GateRecovery` is the rule that widens the pose after the gate has
refused ``rejections`` re-observations in a row. The fit is :mod:`ekfslam_edu.evaluation.odometry_fit`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.util.validate import finite_scalar

#: a step is an in-place turn when ``|Δs| < INPLACE · (b/2)|Δθ|`` (one wheel backwards, at least 60 % as fast)
INPLACE = 0.25
FORWARD_HEADING_KEYS = ("forward_per_m", "heading_per_m", "heading_per_rad", "heading_per_rad_in_place")


def _nonnegative(d, key: str, where: str) -> float:
    if key not in d:
        raise ValueError(f"{where}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{where}: {key!r} must be a finite number >= 0, got {v!r}")
    return float(v)


def step_terms(ds_l: ArrayLike, ds_r: ArrayLike, wheelbase: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(|Δs|, |Δθ| driving, |Δθ| in place)`` of wheel steps (scalars or arrays): what the variances scale."""
    ds_l, ds_r = np.asarray(ds_l, dtype=float), np.asarray(ds_r, dtype=float)
    s, th = 0.5 * (ds_l + ds_r), (ds_r - ds_l) / wheelbase
    in_place = np.abs(s) < INPLACE * 0.5 * wheelbase * np.abs(th)
    return np.abs(s), np.where(in_place, 0.0, np.abs(th)), np.where(in_place, np.abs(th), 0.0)


@dataclass(frozen=True)
class ForwardHeading:
    """Independent forward and heading odometry errors per unit distance and turn (module docstring).

    ``forward_per_m`` is ``a`` [√m], ``heading_per_m`` ``c`` [rad/√m], ``heading_per_rad`` ``d`` and
    ``heading_per_rad_in_place`` ``e`` [√rad]; ``wheelbase`` ``b`` [m] turns wheels into ``(Δs, Δθ)``.
    """

    forward_per_m: float
    heading_per_m: float
    heading_per_rad: float
    heading_per_rad_in_place: float
    wheelbase: float | None = None

    def __post_init__(self):
        for key in FORWARD_HEADING_KEYS:
            object.__setattr__(self, key, _nonnegative({key: getattr(self, key)}, key, "ForwardHeading"))
        b = self.wheelbase
        if b is not None:
            if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b <= 0:
                raise ValueError(f"ForwardHeading: 'wheelbase' must be a finite number > 0, got {b!r}")
            object.__setattr__(self, "wheelbase", float(b))

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], wheelbase: float | None = None, where: str = "noise") -> ForwardHeading:
        """The model of a configuration's :data:`FORWARD_HEADING_KEYS`; ``wheelbase`` may be bound later
        (:meth:`bound`: a spec read from a file knows the noise, the filter knows the robot)."""
        return cls(*(_nonnegative(d, key, where) for key in FORWARD_HEADING_KEYS), wheelbase=wheelbase)

    def bound(self, wheelbase: float) -> ForwardHeading:
        """This model for a robot of wheelbase ``b`` (the filter's), which turns wheels into ``(Δs, Δθ)``."""
        return replace(self, wheelbase=wheelbase)

    def _b(self) -> float:
        if self.wheelbase is None:
            raise ValueError("ForwardHeading: no wheelbase bound (use .bound(wheelbase) or pass wheelbase=)")
        return self.wheelbase

    def to_mapping(self) -> dict:
        return {key: getattr(self, key) for key in FORWARD_HEADING_KEYS}

    def variances(self, ds_l: ArrayLike, ds_r: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(σ_s², σ_θ²)`` of wheel steps (scalars or arrays)."""
        s, th, th_in_place = step_terms(ds_l, ds_r, self._b())
        a, c, d, e = (getattr(self, key) for key in FORWARD_HEADING_KEYS)
        return a * a * s, c * c * s + d * d * th + e * e * th_in_place

    def cov(self, ds_l: float, ds_r: float, dt: float | None = None) -> np.ndarray:
        """``Σ_u = J diag(σ_s², σ_θ²) Jᵀ`` (2 x 2, ordered ``[Δs_l, Δs_r]``); ``dt`` is not used."""
        return self.cov_unchecked(finite_scalar(ds_l, "ds_l"), finite_scalar(ds_r, "ds_r"), dt)

    def cov_unchecked(self, ds_l: float, ds_r: float, dt: float | None = None) -> np.ndarray:
        # variances' arithmetic on plain floats (run on every prediction step)
        b = self._b()
        s, th = 0.5 * (ds_l + ds_r), (ds_r - ds_l) / b
        in_place = abs(s) < INPLACE * 0.5 * b * abs(th)
        s, th = abs(s), abs(th)
        a, c, d, e = self.forward_per_m, self.heading_per_m, self.heading_per_rad, self.heading_per_rad_in_place
        vs = a * a * s
        vt = c * c * s + d * d * (0.0 if in_place else th) + e * e * (th if in_place else 0.0)
        h = 0.25 * b * b * vt                                     # (b/2)² σ_θ²
        return np.array([[vs + h, vs - h], [vs - h, vs + h]])

    def cov_steps(self, ds_l: np.ndarray, ds_r: np.ndarray, dt: np.ndarray | None = None) -> np.ndarray:
        """:meth:`cov_unchecked` of many steps at once, ``(K, 2, 2)``, from :meth:`variances` (the same products
        in the same order, so the same bits)."""
        b = self._b()
        vs, vt = self.variances(ds_l, ds_r)
        h = 0.25 * b * b * vt
        out = np.empty((np.size(vs), 2, 2))
        out[:, 0, 0] = out[:, 1, 1] = vs + h
        out[:, 0, 1] = out[:, 1, 0] = vs - h
        return out

    def sample(self, rng: np.random.Generator, ds_l: ArrayLike, ds_r: ArrayLike, dt: ArrayLike | None = None,
               size: tuple = ()) -> np.ndarray:
        """Draws of the wheel errors ``[e_l, e_r] ~ N(0, Σ_u)``, shape ``size + broadcast(ds) + (2,)``:
        forward ``e_s`` then heading ``e_θ`` (one standard normal each, in that order), then
        ``e_l = e_s − (b/2) e_θ``, ``e_r = e_s + (b/2) e_θ``."""
        vs, vt = self.variances(*np.broadcast_arrays(np.asarray(ds_l, float), np.asarray(ds_r, float)))
        z = rng.standard_normal(tuple(size) + np.shape(vs) + (2,))
        e_s, e_t = z[..., 0] * np.sqrt(vs), z[..., 1] * np.sqrt(vt)
        half = 0.5 * self._b()
        return np.stack([e_s - half * e_t, e_s + half * e_t], axis=-1)


@dataclass(frozen=True)
class GateRecovery:
    """When the gate has refused ``rejections`` re-observations in a row, of at least ``landmarks`` different
    landmarks (none accepted between), add ``diag(σ_xy², σ_xy², σ_θ²)`` to the pose covariance, so the next
    sightings can pull a lost filter back instead of the filter carrying a permanently huge heading σ.
    One landmark refused again and again is a misread or a moved landmark, not a lost robot: it does not
    fire the rule. ``rejections = 0`` disables it."""

    rejections: int
    sigma_xy: float
    sigma_theta: float
    landmarks: int = 2

    def __post_init__(self):
        for key in ("rejections", "landmarks"):
            n = getattr(self, key)
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
                raise ValueError(f"GateRecovery: {key!r} must be an integer >= 0, got {n!r}")
            object.__setattr__(self, key, int(n))
        for key in ("sigma_xy", "sigma_theta"):
            object.__setattr__(self, key, _nonnegative({key: getattr(self, key)}, key, "GateRecovery"))

    def widening(self) -> np.ndarray:
        """The 3 x 3 covariance added to the pose block when the rule fires."""
        return np.diag([self.sigma_xy ** 2, self.sigma_xy ** 2, self.sigma_theta ** 2])

    def fires(self, refused_in_a_row: int, distinct_landmarks: int) -> bool:
        """Whether ``refused_in_a_row`` refusals of ``distinct_landmarks`` different landmarks fire the rule."""
        return self.rejections > 0 and refused_in_a_row >= self.rejections and distinct_landmarks >= self.landmarks
