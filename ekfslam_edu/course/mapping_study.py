"""Notebook 05's experiment: what the cross-covariance of a new landmark is for (eq. 18).

:class:`NoCrossCovarianceEKFSLAM` is the filter with one "harmless" simplification — a new landmark starts
uncorrelated with the robot and the map (``Σ_mx = 0``) — and :func:`mapping_experiment` runs it against the
correct filter on a seeded simulated room to show the overconfident map this produces.
"""

from __future__ import annotations

import math

import numpy as np

from ekfslam_edu.evaluation import metrics
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.models import motion
from ekfslam_edu.models.geometry import wrap_angle


class NoCrossCovarianceEKFSLAM(EKFSLAM):
    """EKF-SLAM that (wrongly) starts every new landmark uncorrelated: ``Σ_mx = 0`` on augmentation.

    Everything else — including ``Σ_m = G_p Σ_ξ G_pᵀ + G_z Q G_zᵀ`` — is the correct filter.
    """

    def update(self, marker_id, r, phi, Q=None):
        result = super().update(marker_id, r, phi, Q)
        if result.new_landmark:
            i = self.index(marker_id)
            self._cov[i:i + 2, :i] = 0.0
            self._cov[:i, i:i + 2] = 0.0
        return result


def room_landmarks(n: int = 10, radius: float = 2.0, seed: int = 0) -> dict[int, np.ndarray]:
    """``n`` markers scattered around a circle of ``radius`` (seeded)."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(-0.2, 0.2, n)
    rad = radius + rng.uniform(-0.6, 0.6, n)
    return {100 + i: np.array([rad[i] * np.cos(ang[i]), rad[i] * np.sin(ang[i])]) for i in range(n)}


def _mapping_world(seed: int, steps: int, landmarks: dict, k: float, wheelbase: float, max_range: float,
                   fov: float, sigma_r: float, sigma_phi: float, observe_every: int):
    """The seeded world of :func:`simulate_mapping`, apart from any filter: the commanded wheel displacements,
    the true poses ``(steps+1, 3)`` and each step's noisy observations ``[(id, r, φ), …]``.

    The noise never depends on the filter, so the two filters of :func:`mapping_experiment` share one world.
    The arithmetic is eq. 1 and eq. 11 on plain floats, those of ``motion.odometry_step`` and
    ``measurement.observe`` (without their Jacobians), in the order the random draws are taken.
    """
    rng = np.random.default_rng(seed)
    normal = rng.standard_normal
    ds_cmd = 0.05                      # commanded: a circle of radius ~1.6 m through the room, 0.05 m per step
    dth = 2 * np.pi / 200
    cmd_r, cmd_l = ds_cmd + dth * wheelbase / 2, ds_cmd - dth * wheelbase / 2
    marks = [(mid, float(m[0]), float(m[1])) for mid, m in landmarks.items()]
    x, y, theta = 0.0, -2.0, 0.0
    truth = [(x, y, theta)]
    observations = []
    for step in range(steps):
        ds_r = cmd_r * (1 + k * normal())
        ds_l = cmd_l * (1 + k * normal())
        x, y, theta = motion.odometry_step_scalars(x, y, theta, ds_l, ds_r, wheelbase)[:3]
        seen = []
        if step % observe_every == 0:
            for mid, mx, my in marks:
                dx, dy = mx - x, my - y
                r_true = math.sqrt(dx * dx + dy * dy)                  # eq. 11 of the truth (no noise)
                phi_true = wrap_angle(math.atan2(dy, dx) - theta)
                if 0.2 < r_true < max_range and abs(phi_true) < fov:
                    r = r_true + sigma_r * normal()
                    phi = wrap_angle(phi_true + sigma_phi * normal())
                    seen.append((mid, r, phi))
        truth.append((x, y, theta))
        observations.append(seen)
    return (cmd_l, cmd_r), np.array(truth), observations


def _run_mapping_filter(filter_cls, world, landmarks: dict, k: float, wheelbase: float, sigma_r: float,
                        sigma_phi: float):
    """``filter_cls`` fed the commanded odometry and the observations of ``world`` (:func:`_mapping_world`)."""
    (cmd_l, cmd_r), truth, observations = world
    slam = filter_cls(pose=(0.0, -2.0 + 0.0, 0.0), wheelbase=wheelbase, k=k, k_r=0.0, k_phi=0.0,
                      sigma_r_min=sigma_r, sigma_phi_min=sigma_phi)
    est, pose_covs = [slam.pose], []
    for seen in observations:
        slam.predict(cmd_l, cmd_r)
        for mid, r, phi in seen:
            slam.update(mid, r, phi)
        est.append(slam.pose)
        pose_covs.append(slam.pose_cov)
    pose_covs = np.array(pose_covs) + 1e-15 * np.eye(3)
    pnees = [0.0, *metrics.nees(metrics.pose_error(np.array(est[1:]), truth[1:]), pose_covs)]
    lm_err, lm_nees = {}, {}
    for mid, m_hat in slam.landmarks.items():
        e = m_hat - landmarks[mid]
        lm_err[mid] = e
        lm_nees[mid] = metrics.nees(e, slam.landmark_cov(mid))
    return {"truth": truth, "estimate": np.array(est), "pose_nees": np.array(pnees),
            "landmark_errors": lm_err, "landmark_nees": lm_nees, "filter": slam, "landmarks": landmarks}


def simulate_mapping(filter_cls=EKFSLAM, seed: int = 0, steps: int = 300, *, landmarks=None, k: float = 0.08,
                     wheelbase: float = 0.3, max_range: float = 1.8, fov: float = np.pi / 3,
                     sigma_r: float = 0.03, sigma_phi: float = 0.02, observe_every: int = 3):
    """Drive a seeded circle among ``landmarks``, feeding noisy odometry and range-bearing to ``filter_cls``.

    The true wheel displacements are noisy versions of the commanded ones (``N(Δs, (kΔs)²)``, the
    filter's own model); observations use ``Q = diag(σ_r², σ_φ²)`` with the same values in the
    filter (a consistent setting: only the filter's algebra differs between runs).

    Returns
    -------
    dict with ``truth`` (steps+1, 3), ``estimate`` (steps+1, 3), ``pose_nees`` (steps+1,),
    ``landmark_errors`` {id: (2,)} and ``landmark_nees`` {id: float} at the end, and the filter.
    """
    landmarks = room_landmarks() if landmarks is None else landmarks
    world = _mapping_world(seed, steps, landmarks, k, wheelbase, max_range, fov, sigma_r, sigma_phi, observe_every)
    return _run_mapping_filter(filter_cls, world, landmarks, k, wheelbase, sigma_r, sigma_phi)


def mapping_experiment(runs: int = 20, seed: int = 0, *, steps: int = 300, landmarks=None, k: float = 0.08,
                       wheelbase: float = 0.3, max_range: float = 1.8, fov: float = np.pi / 3,
                       sigma_r: float = 0.03, sigma_phi: float = 0.02, observe_every: int = 3):
    """Monte Carlo of :func:`simulate_mapping` for the correct and the no-cross-covariance filter.

    Returns ``{name: {"landmark_nees": (runs, n_lm), "pose_nees": (runs, steps+1)}}`` for
    ``"correct"`` and ``"no cross-covariance"``; both filters see identical noise in each run (one
    simulated world per run, fed to both).
    """
    landmarks = room_landmarks() if landmarks is None else landmarks
    filters = (("correct", EKFSLAM), ("no cross-covariance", NoCrossCovarianceEKFSLAM))
    lm = {name: [] for name, _ in filters}
    pose = {name: [] for name, _ in filters}
    for i in range(runs):
        world = _mapping_world(seed + i, steps, landmarks, k, wheelbase, max_range, fov, sigma_r, sigma_phi,
                               observe_every)
        for name, cls in filters:
            res = _run_mapping_filter(cls, world, landmarks, k, wheelbase, sigma_r, sigma_phi)
            lm[name].append([res["landmark_nees"][j] for j in sorted(res["landmark_nees"])])
            pose[name].append(res["pose_nees"])
    return {name: {"landmark_nees": np.array(lm[name]), "pose_nees": np.array(pose[name])} for name, _ in filters}
