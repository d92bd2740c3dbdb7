"""The pure-model world of the consistency test: the truth drawn from exactly the filter's own models.

- **Motion** (eq. 1): the encoders report ``u = [Δs_l, Δs_r]`` (the *measured* controls the filter gets);
  the wheels really moved ``u + w``, ``w ~ N(0, Σ_u(u))``, ``Σ_u = diag((kΔs_l)², (kΔs_r)²)`` (eq. 2), and
  the true pose follows eq. 1 — what :meth:`EKFSLAM.predict` assumes, linearised at the reported ``u``.
- **Landmarks**: ``n_landmarks`` points on a ring around a circular path (seeded), the same for every run.
- **Observations** (eq. 10, 11-12): every landmark within ``[min_range, max_range]`` and ``±fov/2`` is seen
  once per step as ``z = h(ξ, m) + v``, ``v ~ N(0, Q)`` with eq. 10's ``Q`` (with floors) at the true
  ``(r, φ)``; the filter evaluates ``Q`` at the measured ``z`` (a relative ``O(k_φ)`` difference). The
  *world* always has noise floors; the filter's ``Q`` may not (then it is overconfident straight ahead).
- **Start**: the truth starts at ``N(pose0, P0)``, the filter at ``pose0`` with ``P0`` (a small prior, so
  the pose covariance is full rank from the first step and the NEES is defined).

:func:`simulate_world` draws ``n_runs`` realisations at once; :mod:`ekfslam_edu.evaluation.monte_carlo`
runs the filter on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ekfslam_edu.filter.spec import NOISE_KEYS
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.models.measurement import observe_batch
from ekfslam_edu.models.motion import odometry_step_batch
from ekfslam_edu.models.noise import RangeBearing, WheelSlip


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines the simulated world (the filter defaults to the same noise constants).

    The robot drives ``n_steps`` steps of ``step_length`` metres on a circle of ``radius`` metres
    (``loops`` is therefore ``n_steps·step_length / (2π·radius)``), turning left.
    """

    n_steps: int = 300
    n_landmarks: int = 12
    wheelbase: float = 0.2           # b (m)
    step_length: float = 0.05        # Δs per step (m)
    radius: float = 2.0              # radius of the circular path (m)
    k: float = 0.005                 # odometry error growth: σ(Δs_wheel) = k |Δs_wheel|
    k_r: float = 0.02                # eq. 10 range term
    k_phi: float = 0.05              # eq. 10 bearing term
    sigma_r_min: float = 0.02        # floors (m, rad)
    sigma_phi_min: float = math.radians(1.0)
    max_range: float = 2.0           # camera range (m)
    min_range: float = 0.3
    fov: float = math.radians(120.0)  # full field of view
    ring_inner: float = 0.4          # landmarks lie ±[ring_inner, ring_outer] m off the path
    ring_outer: float = 1.2
    pose0_std: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)   # m, m, rad

    def __post_init__(self):
        for name in ("n_steps", "n_landmarks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("wheelbase", "step_length", "radius", "max_range", "fov"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        for name in (*NOISE_KEYS, "min_range", "ring_inner", "ring_outer"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v!r}")
        if self.sigma_r_min <= 0 or self.sigma_phi_min <= 0:
            raise ValueError("the world's noise floors sigma_r_min and sigma_phi_min must be > 0 "
                             "(a real sensor is never perfect; set the *filter's* floors to 0 instead)")
        if len(self.pose0_std) != 3 or min(self.pose0_std) <= 0:
            raise ValueError(f"pose0_std must be three positive standard deviations, got {self.pose0_std!r}")

    @property
    def loops(self) -> float:
        return self.n_steps * self.step_length / (2.0 * math.pi * self.radius)

    def filter_params(self) -> dict:
        """The :class:`EKFSLAM` keyword arguments that match this world exactly."""
        return dict(wheelbase=self.wheelbase, **{name: getattr(self, name) for name in NOISE_KEYS})

    @property
    def odometry(self) -> WheelSlip:
        """The world's odometry noise model (the filter's by default)."""
        return WheelSlip(self.k)

    @property
    def sensor(self) -> RangeBearing:
        """The world's range-bearing noise model, eq. 10 with floors."""
        return RangeBearing(self.k_r, self.k_phi, self.sigma_r_min, self.sigma_phi_min)


#: A harder, longer world in which EKF-SLAM's heading overconfidence (Bailey et al. 2006; Huang et al.
#: 2008) shows: six times the odometry noise (k = 0.03, heading σ reaching ~6°), only six landmarks
#: (about half an observation per step) and four loops. The same world with small noise stays consistent.
HARD_CONFIG = dict(n_steps=1000, n_landmarks=6, k=0.03)


# ---------------------------------------------------------------------------------- the world
@dataclass
class World:
    """``n_runs`` noisy realisations of one seeded world; every array's first axis is the run.

    ``controls[t] = (Δs_l, Δs_r)`` are the encoder readings of step ``t+1`` (the same in every run:
    the commanded path); ``true_controls[j, t]`` what run ``j``'s wheels really did;
    ``true_poses[j, t]`` is run ``j``'s pose after ``t`` steps (``t = 0`` is the
    start); ``seen[j, t, i]`` says landmark ``i`` was observed after step ``t+1`` as ``z[j, t, i]``.
    """

    config: WorldConfig
    seed: int
    landmarks: np.ndarray            # (N, 2)
    controls: np.ndarray             # (T, 2) measured [Δs_l, Δs_r]
    pose0: np.ndarray                # (3,) the filter's initial mean
    P0: np.ndarray                   # (3, 3) the filter's initial covariance
    true_controls: np.ndarray        # (R, T, 2) what the wheels really did: controls + N(0, Σ_u)
    true_poses: np.ndarray           # (R, T+1, 3)
    seen: np.ndarray                 # (R, T, N) bool
    z: np.ndarray                    # (R, T, N, 2) (r, φ); NaN where not seen

    @property
    def n_runs(self) -> int:
        return self.true_poses.shape[0]

    @property
    def n_steps(self) -> int:
        return self.controls.shape[0]


def _landmark_ring(rng, cfg: WorldConfig) -> np.ndarray:
    n = cfg.n_landmarks
    angles = 2.0 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)              # alternately outside / inside
    radii = cfg.radius + side * rng.uniform(cfg.ring_inner, cfg.ring_outer, n)
    radii = np.maximum(radii, 0.1)
    center = np.array([0.0, cfg.radius])                            # the path starts at 0 heading +x
    return center + np.column_stack([radii * np.sin(angles), -radii * np.cos(angles)])


def simulate_world(seed: int = 0, n_steps: int | None = None, n_landmarks: int | None = None,
                   n_runs: int = 1, config: WorldConfig | None = None, **overrides) -> World:
    """Draw ``n_runs`` noisy realisations of a seeded world (vectorised over runs).

    ``config`` (default :class:`WorldConfig()`) may be overridden field by field, e.g.
    ``simulate_world(0, n_steps=1500, n_landmarks=6, k=0.1)``. The same seed gives the same world.
    """
    cfg = config or WorldConfig()
    if n_steps is not None:
        overrides["n_steps"] = n_steps
    if n_landmarks is not None:
        overrides["n_landmarks"] = n_landmarks
    cfg = replace(cfg, **overrides) if overrides else cfg
    if isinstance(n_runs, bool) or not isinstance(n_runs, (int, np.integer)) or n_runs < 1:
        raise ValueError(f"n_runs must be a positive integer, got {n_runs!r}")
    rng = np.random.default_rng(seed)
    landmarks = _landmark_ring(rng, cfg)
    T, R = cfg.n_steps, int(n_runs)

    # commanded = measured controls: constant, a left circle of radius cfg.radius
    dtheta = cfg.step_length / cfg.radius
    ds_r = cfg.step_length + 0.5 * dtheta * cfg.wheelbase
    ds_l = cfg.step_length - 0.5 * dtheta * cfg.wheelbase
    controls = np.tile([ds_l, ds_r], (T, 1))

    pose0 = np.zeros(3)
    std0 = np.asarray(cfg.pose0_std, dtype=float)
    P0 = np.diag(std0 ** 2)

    # truth: start ~ N(pose0, P0); true wheel displacements = measured + N(0, Σ_u(measured))
    true_controls = controls + cfg.odometry.sample(rng, controls[:, 0], controls[:, 1], size=(R,))
    true_poses = np.empty((R, T + 1, 3))
    true_poses[:, 0] = pose0 + rng.standard_normal((R, 3)) * std0
    true_poses[:, 0, 2] = wrap_angle(true_poses[:, 0, 2])
    for t in range(T):
        true_poses[:, t + 1] = odometry_step_batch(true_poses[:, t], true_controls[:, t, 0],
                                                   true_controls[:, t, 1], cfg.wheelbase)

    # observations from the true poses after each step
    r, phi = observe_batch(true_poses[:, 1:], landmarks)            # (R, T, N)
    seen = (r >= cfg.min_range) & (r <= cfg.max_range) & (np.abs(phi) <= 0.5 * cfg.fov)
    v = cfg.sensor.sample(rng, r, phi)                              # (R, T, N, 2): eq. 10's errors
    z = np.stack([r + v[..., 0], wrap_angle(phi + v[..., 1])], axis=-1)
    seen &= z[..., 0] > 0                                           # a range must stay positive
    z[~seen] = np.nan
    return World(cfg, int(seed), landmarks, controls, pose0, P0, true_controls, true_poses, seen, z)
