"""The filter's data as a factor graph (GTSAM): the same odometry, the same observations, the same noise.

:func:`graph_data` reads a run's events (:mod:`ekfslam_edu.runs.events`) into keyframes: one ``Pose2``
variable ``X(i)`` per time with observations, the odometry between two keyframes compounded by eq. 1-4
from the identity, with the covariance the filter adds over the same steps (``Σ ← G_ξ Σ G_ξᵀ + G_u′ Σ_u
G_u′ᵀ``, eq. 2, ``Σ_u`` from the filter's own typed odometry model, :mod:`ekfslam_edu.models.noise`). :func:`build_graph` turns them into GTSAM factors, following GTSAM's conventions
(``gtsam.symbol_shorthand.X`` / ``L``, ``gtsam.noiseModel``):

- ``PriorFactorPose2`` on ``X(0)``: the filter's start pose and covariance (the gauge; a zero covariance, the
  filter's default, becomes a prior of σ = :data:`FLOOR`: the start *is* the map frame);
- ``BetweenFactorPose2``: the compounded odometry, its covariance moved from the filter's world-frame
  ``(x, y, θ)`` error to GTSAM's body-frame tangent (``Σ_ε = B Σ_δ Bᵀ``, ``B = diag(R(Δθ)ᵀ, 1)``);
- ``BearingRangeFactor2D``: each observation with the filter's ``Q`` (its range-bearing model: eq. 10 with
  floors, at the measured ``(r, φ)``; GTSAM orders the error bearing first).

One step's ``G_u′ Σ_u G_u′ᵀ`` has rank 2 (two wheels, three pose coordinates), so every covariance gets
:data:`FLOOR`² on its diagonal before GTSAM inverts it. Landmarks start at the inverse observation (eq. 17).
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ekfslam_edu.filter.spec import FilterSpec
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.models.geometry import wrap_angle
from ekfslam_edu.util.validate import covariance, finite_array, positive_scalar



class _Gtsam:
    """gtsam, imported on first use, so a command that never smooths (``run`` with the EKF) does not pay
    its import (about 0.1 s). A third-party optional dependency: where it has no wheel, the estimators
    say so when asked (:func:`require_gtsam`)."""

    def __getattr__(self, name: str):
        import gtsam
        value = getattr(gtsam, name)
        setattr(self, name, value)          # kept: the next lookup is a plain attribute, not this import
        return value


gtsam = _Gtsam()
HAVE_GTSAM = importlib.util.find_spec("gtsam") is not None


def X(i: int) -> int:
    """The key of pose variable ``i`` (``gtsam.symbol_shorthand.X``)."""
    return gtsam.symbol("x", i)


def L(j: int) -> int:
    """The key of landmark variable ``j`` (``gtsam.symbol_shorthand.L``)."""
    return gtsam.symbol("l", j)


#: the event kinds of :mod:`ekfslam_edu.runs.events` (the same strings: this layer sits below ``runs``)
PREDICT, FRAME, POSE = "predict", "frame", "pose"
#: σ (metres and radians) added in quadrature to every factor's covariance, so its information exists
FLOOR = 1e-6


def require_gtsam(what: str = "smoothing") -> None:
    """``ImportError`` naming ``what`` when gtsam is not installed (no wheel for this Python)."""
    if not HAVE_GTSAM:
        raise ImportError(f"{what}: needs gtsam (pip install gtsam; no wheel for this Python?)")


@dataclass
class GraphData:
    """A run as keyframes: what :func:`build_graph` makes factors of (arrays indexed by keyframe or sample)."""

    start: np.ndarray                      # (3,) the filter's start pose
    start_cov: np.ndarray                  # (3, 3) its covariance (world frame)
    wheelbase: float
    odometry_model: object                 # the filter's odometry noise model (``cov_unchecked(ds_l, ds_r, dt)``)
    sensor: object                         # its range-bearing model (``cov(r, φ)``: eq. 10 with floors)
    key_t: list = field(default_factory=list)          # time of each keyframe (X(0) is the start)
    odometry: list = field(default_factory=list)       # [(rel (3,), cov (3, 3))]: keyframe i-1 → i, i ≥ 1
    observations: list = field(default_factory=list)   # [[(id, r, φ), …]] per keyframe
    sample_t: np.ndarray = None            # (N,) times of the recorded poses (the filter's POSE events)
    sample_key: np.ndarray = None          # (N,) the keyframe each sample follows
    sample_rel: np.ndarray = None          # (N, 3) odometry from that keyframe to the sample
    sample_rel_cov: np.ndarray = None      # (N, 3, 3) its covariance (in the keyframe's frame)

    @property
    def n_keyframes(self) -> int:
        return len(self.key_t)

    @property
    def landmark_ids(self) -> list:
        """Landmark ids in the order first observed."""
        seen = {}
        for obs in self.observations:
            for o in obs:
                seen.setdefault(int(o[0]), None)
        return list(seen)


def graph_data(events, start, wheelbase, noise, start_cov=None, observations=None) -> GraphData:
    """Keyframes of a run's ``events`` (``PREDICT`` / ``FRAME`` / ``POSE``, :mod:`ekfslam_edu.runs.events`).

    ``noise``: what holds the filter's typed models ``.odometry`` and ``.sensor`` (a ``FilterSpec``, the
    filter itself) or a noise mapping (parsed by ``FilterSpec.from_mapping``).
    ``start``, ``start_cov``: the filter's start (default covariance zero). ``observations``: ``{t: [(id, r,
    φ), …]}`` replacing each frame's own (e.g. only those the filter accepted: its gate and refusals then
    hold for the graph too); a frame without observations makes no keyframe.
    """
    start = finite_array(start, "start", (3,))
    start_cov = np.zeros((3, 3)) if start_cov is None else covariance(start_cov, "start_cov", 3)
    b = positive_scalar(wheelbase, "wheelbase")
    if not (hasattr(noise, "odometry") and hasattr(noise, "sensor")):
        if not isinstance(noise, Mapping):
            raise TypeError(f"noise: a FilterSpec, a filter or a mapping, got {type(noise).__name__}")
        noise = FilterSpec.from_mapping({k: v for k, v in noise.items() if k != "gate_probability"}, "noise")
    odometry = noise.odometry
    if getattr(odometry, "wheelbase", b) is None:            # a model read from a file: bound to this robot
        odometry = odometry.bound(b)
    data = GraphData(start=start, start_cov=start_cov, wheelbase=b, odometry_model=odometry, sensor=noise.sensor,
                     key_t=[None], observations=[[]])
    # eq. 1 on plain floats (``motion.odometry_step_unchecked``'s arithmetic without its arrays); ``cov`` is
    # rebound, never changed in place, so a sample keeps a reference and all are symmetrised at the end
    x, y, th, cov, steps, inv_b = 0.0, 0.0, 0.0, np.zeros((3, 3)), 0, 1.0 / b
    step, odo_cov = motion.odometry_step_scalars, odometry.cov_unchecked
    st, sk, sr, sc = [], [], [], []
    for ev in events:
        kind = ev[0]
        if kind == PREDICT:
            dl, dr, dt = float(ev[1]), float(ev[2]), (float(ev[3]) if len(ev) > 3 and ev[3] is not None else None)
            x, y, th, ds, c, s = step(x, y, th, dl, dr, b)
            G_xi = np.array([[1.0, 0.0, -ds * s], [0.0, 1.0, ds * c], [0.0, 0.0, 1.0]])
            a = ds / (2.0 * b)
            G_u = np.array([[0.5 * c + a * s, 0.5 * c - a * s], [0.5 * s - a * c, 0.5 * s + a * c], [-inv_b, inv_b]])
            cov = G_xi @ cov @ G_xi.T + G_u @ odo_cov(dl, dr, dt) @ G_u.T
            steps += 1
        elif kind == FRAME:
            t = float(ev[3])
            obs = ev[1] if observations is None else observations.get(t, [])
            obs = [(int(o[0]), float(o[1]), float(o[2])) for o in obs]
            if not obs:
                continue
            if steps > 0:                   # the robot moved since the last keyframe: a new one
                data.odometry.append((np.array([x, y, th]), 0.5 * (cov + cov.T)))
                data.key_t.append(t)
                data.observations.append([])
                x, y, th, cov, steps = 0.0, 0.0, 0.0, np.zeros((3, 3)), 0
            data.key_t[-1] = t
            data.observations[-1].extend(obs)
        elif kind == POSE:
            if data.key_t[0] is None:
                data.key_t[0] = float(ev[1])
            st.append(float(ev[1]))
            sk.append(len(data.key_t) - 1)
            sr.append((x, y, th))
            sc.append(cov)
        else:
            raise ValueError(f"events: unknown event kind {kind!r}")
    if not st:
        raise ValueError("events: no POSE event (an empty run)")
    if not any(data.observations):
        raise ValueError("events: no usable observation: a factor graph of odometry alone is dead reckoning")
    data.sample_t, data.sample_key = np.asarray(st), np.asarray(sk, dtype=int)
    sc = np.asarray(sc, dtype=float).reshape(-1, 3, 3)
    data.sample_rel, data.sample_rel_cov = np.asarray(sr, dtype=float).reshape(-1, 3), 0.5 * (sc + sc.transpose(0, 2, 1))
    return data


def rotation_block(theta: float) -> np.ndarray:
    """``diag(R(θ), 1)``: GTSAM's body-frame ``Pose2`` tangent → the filter's world-frame ``(x, y, θ)`` error."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


_FLOOR_COV = FLOOR * FLOOR * np.eye(3)


def pose_noise(pose, cov_world):
    """A ``gtsam.noiseModel.Gaussian`` for a ``Pose2`` at ``pose`` whose world-frame error has ``cov_world``."""
    B = rotation_block(float(pose[2])).T
    return gtsam.noiseModel.Gaussian.Covariance(B @ cov_world @ B.T + _FLOOR_COV)


def observation_noise(r: float, phi: float, sensor):
    """The filter's ``Q`` (``sensor.cov``: eq. 10 with floors) at ``(r, φ)``, as GTSAM's bearing–range noise
    (bearing first)."""
    Q = sensor.cov(r, phi)
    return gtsam.noiseModel.Diagonal.Sigmas(np.sqrt([Q[1, 1] + FLOOR * FLOOR, Q[0, 0] + FLOOR * FLOOR]))


def pose2(p) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def as_array(p) -> np.ndarray:
    """A ``gtsam.Pose2`` as ``(x, y, θ)``."""
    return np.array([p.x(), p.y(), p.theta()])


def compose(pose, rel) -> np.ndarray:
    """eq. 1's composition: ``rel`` (in ``pose``'s frame) after ``pose``, heading wrapped."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * rel[0] - s * rel[1], pose[1] + s * rel[0] + c * rel[1],
                     wrap_angle(float(pose[2] + rel[2]))])


def odometry_factor(data: GraphData, i: int):
    """The ``BetweenFactorPose2`` from keyframe ``i-1`` to ``i`` with the filter's compounded noise."""
    rel, cov = data.odometry[i - 1]
    return gtsam.BetweenFactorPose2(X(i - 1), X(i), pose2(rel), pose_noise(rel, cov))


def keyframe_factors(data: GraphData, i: int, graph=None):
    """The factors keyframe ``i`` brings (the prior or its odometry, then its observations), added to ``graph``."""
    require_gtsam()
    graph = gtsam.NonlinearFactorGraph() if graph is None else graph
    if i == 0:
        graph.add(gtsam.PriorFactorPose2(X(0), pose2(data.start), pose_noise(data.start, data.start_cov)))
    else:
        graph.add(odometry_factor(data, i))
    for mid, r, phi in data.observations[i]:
        graph.add(gtsam.BearingRangeFactor2D(X(i), L(mid), gtsam.Rot2(phi), r, observation_noise(r, phi, data.sensor)))
    return graph


def new_landmarks(data: GraphData, i: int, pose, known) -> dict:
    """``{id: (2,)}``: eq. 17 from ``pose`` for the landmarks keyframe ``i`` sees first (not in ``known``)."""
    out = {}
    for mid, r, phi in data.observations[i]:
        if mid not in known and mid not in out:
            out[mid] = measurement.inverse_observe_unchecked(pose, r, phi)[0]
    return out


def build_graph(data: GraphData, initial_poses=None):
    """``(graph, initial)``: every factor of ``data`` and initial values (dead reckoning from the start,
    or ``initial_poses`` ``(K, 3)``; each landmark at eq. 17 from the pose that first saw it)."""
    require_gtsam()
    graph, initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
    if initial_poses is not None:
        initial_poses = finite_array(initial_poses, "initial_poses", (data.n_keyframes, 3))
    pose, known = data.start, set()
    for i in range(data.n_keyframes):
        if i > 0:
            pose = initial_poses[i] if initial_poses is not None else compose(pose, data.odometry[i - 1][0])
        elif initial_poses is not None:
            pose = initial_poses[0]
        keyframe_factors(data, i, graph)
        initial.insert(X(i), pose2(pose))
        for mid, m in new_landmarks(data, i, pose, known).items():
            initial.insert(L(mid), gtsam.Point2(float(m[0]), float(m[1])))
            known.add(mid)
    return graph, initial
