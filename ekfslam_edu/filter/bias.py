"""Sensor-bias states: range, bearing (and wheel) biases, an explicit block of the state right after the pose.

The sensor reports ``r_z = (1 + s) r + o`` and ``φ_z = (1 + s_φ) φ + β`` for the true ``(r, φ)`` of
eq. 11-12, with the biases ``b = [o, s, β, s_φ]`` (range offset and scale, bearing offset and scale;
on the room robot β is the camera's mount yaw and o its offset along the view); optionally the wheels'
scale errors ``[s_l, s_r]`` (the robot moved ``(1 + s) Δs``: an odometry error correlated over the
whole run). The state is ``X = [ξ, b, m_1, …]``, the block from a Gaussian prior (:class:`BiasBlock`):

- prediction with wheel scales: eq. 1 on ``(1 + s) Δs``; eq. 6 gains ``G_s = G_u′ diag(Δs_l, Δs_r)``;
- update: ``ẑ = D h + [o, β]`` with ``D = diag(1 + s, 1 + s_φ)``; ``H = [D H_ν, H_b]``,
  ``H_b = [[1, r̂, 0, 0], [0, 0, 1, φ̂]]`` (eq. 13-14 extended) — :func:`bias_jacobian`;
- new landmark: eq. 17 on the de-biased ``z_c = D⁻¹(z − [o, β])`` with ``Q_c = D⁻¹ Q D⁻¹``; eq. 18's
  ``Σ_m`` and ``Σ_mx`` gain the bias terms through ``G_b = G_z ∂z_c/∂b`` — :func:`debias`.

``consider=True`` is the Schmidt (consider) filter: the biases' uncertainty widens every ``S`` and stays
correlated with the state, but their gain is zero — their mean and covariance never change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ekfslam_edu.models import motion

BIAS_NAMES = ("range_offset", "range_scale", "bearing_offset", "bearing_scale", "left_scale", "right_scale")
SENSOR_ROWS = slice(3, 7)                  # the sensor's four bias rows; the wheels' two follow (rows 7-8)
WHEEL_ROWS = slice(7, 9)


def _numbers(v, key: str, where: str) -> tuple[float, ...]:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or len(v) not in (4, 6) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
        raise ValueError(f"{where}: {key!r} must be a list of 4 or 6 finite numbers {BIAS_NAMES}, got {v!r}")
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class BiasBlock:
    """The bias block's prior: 4 std-devs (the sensor's) or 6 (and the wheels'), means (default 0) and
    whether the biases are only considered (Schmidt) instead of estimated."""

    prior_std: tuple[float, ...]
    prior_mean: tuple[float, ...] | None = None
    consider: bool = False

    def __post_init__(self):
        std = _numbers(self.prior_std, "bias_prior_std", "bias")
        if min(std) < 0:
            raise ValueError(f"bias: 'bias_prior_std' must be >= 0, got {std!r}")
        mean = (0.0,) * len(std) if self.prior_mean is None else _numbers(self.prior_mean, "bias_prior_mean", "bias")
        if len(mean) != len(std):
            raise ValueError(f"bias: 'bias_prior_mean' needs {len(std)} values like 'bias_prior_std', got {len(mean)}")
        if not isinstance(self.consider, bool):
            raise TypeError(f"bias: consider must be True or False, got {self.consider!r}")
        object.__setattr__(self, "prior_std", std)
        object.__setattr__(self, "prior_mean", mean)

    @property
    def dim(self) -> int:
        """Rows of the block in the state (4 or 6)."""
        return len(self.prior_std)

    @property
    def has_wheels(self) -> bool:
        return self.dim == 6


def bias_jacobian(z_hat_raw: ArrayLike, bias: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``ẑ``, ``D`` and ``H_b`` for the unbiased prediction ``z_hat_raw = h(ξ, m)`` and biases ``b``."""
    o, s, beta, s_phi = bias
    r, phi = z_hat_raw
    D = np.array([[1.0 + s, 0.0], [0.0, 1.0 + s_phi]])
    return (np.array([(1.0 + s) * r + o, (1.0 + s_phi) * phi + beta]), D,
            np.array([[1.0, r, 0.0, 0.0], [0.0, 0.0, 1.0, phi]]))


def debias(z: ArrayLike, bias: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``z_c = D⁻¹(z − [o, β])`` and ``∂z_c/∂b`` (2 x 4): the measurement the biases explain away."""
    o, s, beta, s_phi = bias
    rc, pc = (z[0] - o) / (1.0 + s), (z[1] - beta) / (1.0 + s_phi)
    return np.array([rc, pc]), np.array([[-1.0 / (1.0 + s), -rc / (1.0 + s), 0.0, 0.0],
                                         [0.0, 0.0, -1.0 / (1.0 + s_phi), -pc / (1.0 + s_phi)]])


def predict_with_wheel_scales(mu: np.ndarray, P: np.ndarray, n: int, ds_l: float, ds_r: float, dt: float | None,
                              wheelbase: float, linearisation: Any, odometry: Any) -> bool:
    """eq. 5-8 with the wheels' scale biases in place on ``mu``, ``P[:n, :n]``: eq. 1 on ``(1 + s) Δs``, eq. 6 with
    their columns (:func:`add_wheel_scales`). ``False``, and nothing changed, if the new state is not finite."""
    dl, dr = ds_l * (1.0 + mu[7]), ds_r * (1.0 + mu[8])
    with np.errstate(over="ignore", invalid="ignore"):
        new_pose, G_xi, G_u = motion.odometry_step_unchecked(mu[:3], dl, dr, wheelbase)
        G_xi = linearisation.motion_jacobian(new_pose, G_xi)
        sigma_u = odometry.cov_unchecked(dl, dr, dt)
        robot = G_xi @ P[:3, :3] @ G_xi.T + G_u @ sigma_u @ G_u.T           # eq. 6, robot block
        cross = G_xi @ P[:3, 3:n]                                            # eq. 6, robot-map block
    if not all(np.isfinite(a).all() for a in (new_pose, robot, cross)):
        return False
    A, P_ss = P[:3, WHEEL_ROWS].copy(), P[WHEEL_ROWS, WHEEL_ROWS].copy()
    mu[:3] = new_pose
    P[:3, :3] = 0.5 * (robot + robot.T)
    P[:3, 3:n] = cross
    P[3:n, :3] = cross.T
    add_wheel_scales(P, n, G_xi, G_u * np.array([ds_l, ds_r]), A, P_ss)
    return True


def add_wheel_scales(P: np.ndarray, n: int, G_xi: np.ndarray, G_s: np.ndarray, A: np.ndarray,
                     P_ss: np.ndarray) -> None:
    """After eq. 6 on the scaled displacements: add the wheel scales' columns ``G_s`` to the robot rows of ``P``
    (``A``: the robot–wheel block and ``P_ss`` the wheels' block before the step)."""
    P[:3, 3:n] += G_s @ P[WHEEL_ROWS, 3:n]
    P[3:n, :3] = P[:3, 3:n].T
    extra = G_xi @ A @ G_s.T
    robot = P[:3, :3] + extra + extra.T + G_s @ P_ss @ G_s.T
    P[:3, :3] = 0.5 * (robot + robot.T)


def landmark_bias_terms(P: np.ndarray, n: int, G_p: np.ndarray, G_b: np.ndarray, cross: np.ndarray,
                        block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Σ_mx`` and ``Σ_m`` (eq. 18) of a new landmark with the bias terms through ``G_b`` added."""
    cross = cross + G_b @ P[SENSOR_ROWS, :n]
    pb = G_p @ P[:3, SENSOR_ROWS] @ G_b.T
    block = block + pb + pb.T + G_b @ P[SENSOR_ROWS, SENSOR_ROWS] @ G_b.T
    return cross, 0.5 * (block + block.T)
