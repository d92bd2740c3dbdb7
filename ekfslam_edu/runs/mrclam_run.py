"""An MR.CLAM robot (Leung et al., IJRR 2011) through the one loop: set-up, calibration, and the run.

- The filter starts at the **Vicon pose at the start of the span** (the first time where both odometry
  and Vicon exist) with zero covariance, so its map frame is the Vicon frame up to the drift the filter
  makes later. Dead reckoning starts there too.
- It consumes the robot's events **with the noise file's systematic errors taken out** (:func:`calibrate`:
  command latency and speed scale, range and bearing bias — fitted with the noise by ``fit-noise``,
  :mod:`ekfslam_edu.evaluation.mrclam_fit`), with the noise of ``data/mrclam6/noise.json`` by default and
  its χ² gate. Dead reckoning runs on the same corrected commands (so the SLAM / dead-reckoning ratio
  credits the filter, not the calibration). A robot is calibrated once.
- The configuration is parsed and validated once, into a frozen :class:`MrclamConfig` (:func:`load_config`: the
  filter's :class:`~ekfslam_edu.filter.spec.FilterSpec`, the :class:`Calibration`, the article's wheel ``k``);
  :func:`load_noise` is the same as a plain dict, for the notebooks that edit it key by key.
- The summary (:mod:`ekfslam_edu.runs.report`) compares with Vicon as estimated and aligned, leaving out
  samples inside Vicon gaps longer than ``mrclam.TRUTH_GAP``, and adds ``dataset``, ``robot``,
  ``rejected_fraction``, ``dead_reckoning_rmse_aligned_m``, ``duration_s``, ``start_time_s``, ``dropped``,
  ``odometry_gaps`` and ``noise``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ekfslam_edu.association.interface import Association
from ekfslam_edu.association.rules import KnownAssociation
from ekfslam_edu.datasets import mrclam
from ekfslam_edu.evaluation import metrics
from ekfslam_edu.filter.build import make_filter
from ekfslam_edu.filter.spec import FILTER_KEYS, NOISE_KEYS, STRUCTURED_KEYS, FilterSpec
from ekfslam_edu.models.motion import dead_reckoning
from ekfslam_edu.models.noise import WheelSlip
from ekfslam_edu.runs.events import mrclam_events
from ekfslam_edu.runs.loop import drive
from ekfslam_edu.runs.replay import score_association, sensor_limit
from ekfslam_edu.runs.result import RunResult

__all__ = ["NOISE_KEYS", "CALIBRATION_DEFAULTS", "UNTUNED_NOISE", "UNTUNED", "Calibration", "MrclamConfig",
           "load_config", "load_noise", "calibrate", "run_mrclam"]

DEFAULT_NOISE_FILE = mrclam.DEFAULT_DATASET / "noise.json"
# the systematic errors fitted with the noise (MrclamRobot.calibrated); a file without them changes nothing
CALIBRATION_DEFAULTS = {"latency_s": 0.0, "speed_scale": 1.0, "turn_scale": 1.0, "range_offset": 0.0, "range_scale": 0.0,
                        "bearing_offset": 0.0, "bearing_scale": 0.0}
# the untuned reference: k = 0.5, constant σ_r = 0.15 m and σ_φ = 0.05 rad, no gate
UNTUNED_NOISE = {"k": 0.5, "k_r": 0.0, "k_phi": 0.0, "sigma_r_min": 0.15, "sigma_phi_min": 0.05,
                 "gate_probability": None}


@dataclass(frozen=True)
class Calibration:
    """The systematic errors :meth:`MrclamRobot.calibrated <ekfslam_edu.datasets.mrclam.MrclamRobot.calibrated>`
    takes out (fitted with the noise by ``fit-noise``): command latency (s), speed and turn scales, range
    offset (m) and scale, bearing offset (rad) and scale. The defaults change nothing."""

    latency_s: float = 0.0
    speed_scale: float = 1.0
    turn_scale: float = 1.0
    range_offset: float = 0.0
    range_scale: float = 0.0
    bearing_offset: float = 0.0
    bearing_scale: float = 0.0

    def __post_init__(self):
        for key in CALIBRATION_DEFAULTS:
            object.__setattr__(self, key, _finite(getattr(self, key), key, "Calibration"))

    @classmethod
    def from_mapping(cls, d: Mapping, where: str = "noise") -> Calibration:
        """The calibration keys of ``d`` (missing ones: their defaults), errors naming ``where`` and the key."""
        return cls(**{key: _finite(d.get(key, default), key, where) for key, default in CALIBRATION_DEFAULTS.items()})

    def to_mapping(self) -> dict[str, float]:
        return {key: getattr(self, key) for key in CALIBRATION_DEFAULTS}


def _finite(v: Any, key: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: {key!r} must be a finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class MrclamConfig:
    """An MR.CLAM run's configuration, parsed and validated once (:func:`load_config`, :meth:`from_mapping`):

    - ``spec``: the filter's :class:`~ekfslam_edu.filter.spec.FilterSpec` (noise models, gate, linearisation,
      bias block, coloured noise, gate recovery), what :func:`~ekfslam_edu.filter.build.make_filter` builds;
    - ``calibration``: the systematic errors :func:`calibrate` takes out of the robot's data;
    - ``wheel_slip``: the article's wheel model ``k`` fitted beside it — the spec's odometry model when that is
      the wheel model, else what the learner's keyword filter (``EKFSLAM(k=…)``) and the wheel-model
      comparisons use instead of the structured forward/heading model.
    """

    spec: FilterSpec
    calibration: Calibration = Calibration()
    wheel_slip: WheelSlip | None = None

    def __post_init__(self):
        if not isinstance(self.spec, FilterSpec):
            raise TypeError(f"MrclamConfig: spec must be a FilterSpec, got {type(self.spec).__name__}")
        if not isinstance(self.calibration, Calibration):
            raise TypeError(f"MrclamConfig: calibration must be a Calibration, got {type(self.calibration).__name__}")
        wheel = self.spec.odometry if self.wheel_slip is None else self.wheel_slip
        if not isinstance(wheel, WheelSlip):
            raise TypeError(f"MrclamConfig: wheel_slip must be a WheelSlip (the spec's odometry is "
                            f"{type(self.spec.odometry).__name__}), got {type(wheel).__name__}")
        object.__setattr__(self, "wheel_slip", wheel)

    @classmethod
    def from_mapping(cls, d: Mapping, where: str = "noise") -> MrclamConfig:
        """The configuration of a mapping (a ``noise.json``'s ``recommended``, :data:`UNTUNED_NOISE`, a notebook's
        dict): the filter's keys (:meth:`FilterSpec.from_mapping`), ``k`` and the calibration keys."""
        spec = FilterSpec.from_mapping(d, where)
        wheel = spec.odometry if isinstance(spec.odometry, WheelSlip) else WheelSlip.from_mapping(d, where)
        return cls(spec, Calibration.from_mapping(d, where), wheel)

    def to_mapping(self) -> dict:
        """The keys :meth:`from_mapping` reads (``from_mapping(to_mapping())`` is the same configuration): the
        noise keys and gate, the structured models' keys, the calibration, the variant — the summary's ``noise``."""
        spec = self.spec.to_mapping()
        out = {"k": self.wheel_slip.k, **{key: spec[key] for key in (*NOISE_KEYS[1:], "gate_probability")}}
        out.update({key: spec[key] for key in STRUCTURED_KEYS if key in spec})
        out.update(self.calibration.to_mapping())
        out.update({key: spec[key] for key in FILTER_KEYS if key in spec})
        return out

    def with_gate(self, gate_probability: float | None) -> MrclamConfig:
        """This configuration with the filter's χ² gate ``gate_probability`` (``None``: no gate)."""
        return replace(self, spec=replace(self.spec, gate_probability=gate_probability))


#: :data:`UNTUNED_NOISE` as a configuration
UNTUNED = MrclamConfig.from_mapping(UNTUNED_NOISE, "the untuned reference")


def as_config(config: MrclamConfig | Mapping, where: str = "noise") -> MrclamConfig:
    """``config`` itself, or a mapping parsed once by :meth:`MrclamConfig.from_mapping`."""
    if isinstance(config, MrclamConfig):
        return config
    if isinstance(config, Mapping):
        return MrclamConfig.from_mapping(config, where)
    raise TypeError(f"{where}: an MrclamConfig or a mapping of its keys, got {type(config).__name__}")


def load_config(path: str | Path | None = None, without_ids: bool = False) -> MrclamConfig:
    """The recommended configuration (noise models, gate, variant, calibration) of a ``noise.json``
    (default ``data/mrclam6/noise.json``), parsed and validated once.

    ``without_ids``: for id-free association, the residual ``k`` (``consistency.k_residual``, fitted to the
    odometry's residuals) instead of the ``k`` fitted for consistency — the inflated ``k`` widens every
    gate, and JCBB then pairs worse (docs/honest_ekf_slam.md). It replaces the wheel model (the filter's
    odometry model too, where that is the wheel model).
    """
    path = Path(DEFAULT_NOISE_FILE if path is None else path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: file is missing") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    rec = d.get("recommended") if isinstance(d, dict) else None
    if not isinstance(rec, dict):
        raise ValueError(f"{path}: missing object 'recommended' with keys {list(NOISE_KEYS)}")
    config = MrclamConfig.from_mapping(rec, f"{path}: recommended")
    if without_ids:
        k = (d.get("consistency") or {}).get("k_residual")
        if k is not None:
            if isinstance(k, bool) or not isinstance(k, (int, float)) or not math.isfinite(k) or k <= 0:
                raise ValueError(f"{path}: consistency 'k_residual' must be a finite number > 0, got {k!r}")
            wheel = WheelSlip(float(k))
            spec = replace(config.spec, odometry=wheel) if isinstance(config.spec.odometry, WheelSlip) else config.spec
            config = MrclamConfig(spec, config.calibration, wheel)
    return config


def load_noise(path: str | Path | None = None, without_ids: bool = False) -> dict:
    """:func:`load_config` as a plain dict (:meth:`MrclamConfig.to_mapping`), for the notebooks that read and
    edit the configuration key by key; the library takes :func:`load_config`'s typed configuration."""
    return load_config(path, without_ids).to_mapping()


def calibrate(robot: mrclam.MrclamRobot, config: MrclamConfig | Mapping) -> mrclam.MrclamRobot:
    """``robot`` with the systematic errors of ``config`` (an :class:`MrclamConfig`, or a mapping: missing
    calibration keys are none) taken out (:meth:`MrclamRobot.calibrated`): what the filter consumes.

    A robot already calibrated with exactly these errors is returned as it is; with other ones,
    ``ValueError`` (the errors would be taken out twice).
    """
    calibration = config.calibration if isinstance(config, MrclamConfig) else Calibration.from_mapping(config)
    wanted = calibration.to_mapping()
    if robot.calibration is not None:
        if robot.calibration == wanted:
            return robot
        raise ValueError(f"{robot.name}: already calibrated with {robot.calibration}, not with the configuration's "
                         f"{wanted}; pass the raw robot (mrclam.load_robot)")
    return robot.calibrated(**wanted)


def _aligned_position_rmse(est, truth) -> float:
    """Position RMSE after the rigid 2-D transform that best maps ``est`` onto ``truth`` itself."""
    R, t = metrics.rigid_alignment_2d(est[:, :2], truth[:, :2])
    return metrics.position_rmse(metrics.apply_alignment_2d(R, t, est[:, :2]), truth[:, :2])


def run_mrclam(robot: mrclam.MrclamRobot, config: MrclamConfig | Mapping | None = None, stream: Any = None,
               progress: bool = False, association: Association | None = None, *,
               noise: Mapping | None = None) -> RunResult:
    """EKF-SLAM over one MR.CLAM robot; returns a :class:`~ekfslam_edu.runs.result.RunResult`.

    ``config``: an :class:`MrclamConfig` (default :func:`load_config`) or a mapping of its keys (``k, k_r, k_phi,
    sigma_r_min, sigma_phi_min``, ``gate_probability`` — ``None``: no gate —, the calibration keys, …), parsed
    once here; ``noise=`` is the same argument under its former name (the notebooks' calls). ``stream``:
    default ``calibrate(robot, config).events()`` (the whole span); pass
    ``calibrate(robot, config).events(...).subsample(n)`` for a quick run (a stream is used as given).
    ``association``: per-frame association (the measurements at one time form a frame) scored against the
    barcodes' ids; nn and jcbb gate inside the associator, so the filter has no gate.
    """
    if noise is not None:
        if config is not None:
            raise TypeError("run_mrclam: give config or noise (its former name), not both")
        config = noise
    config = load_config() if config is None else as_config(config, "noise")
    spec = config.spec
    stream = calibrate(robot, config).events() if stream is None else stream
    start = robot.truth_at(stream.t[0])
    own_gate = association is None or isinstance(association, KnownAssociation)
    slam = make_filter(spec, pose=start, wheelbase=robot.wheelbase,
                       gate_probability=spec.gate_probability if own_gate else None)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=stream.t.size, desc=f"ekf-slam {robot.name}", unit="step", mininterval=0.5)
    try:
        trace = drive(slam, mrclam_events(stream), association=association, bar=bar)
    finally:
        if bar is not None:
            bar.close()
    dr = dead_reckoning(start, stream.ds_l, stream.ds_r, robot.wheelbase)
    truth, ok = robot.truth_at(stream.t), robot.truth_valid(stream.t)
    re_obs = [u for _, u in trace.updates if not u.new_landmark]
    rejected = sum(1 for u in re_obs if not u.accepted)
    t = np.asarray(stream.t, dtype=float)
    sensor = sensor_limit(trace, robot.truth_at, robot.landmarks, slam.sensor.cov)
    head = {"dataset": robot.folder.name, "robot": robot.robot}
    tail = {"rejected_fraction": rejected / len(re_obs) if re_obs else 0.0,
            "dead_reckoning_rmse_aligned_m": _aligned_position_rmse(dr[ok], truth[ok]),
            "duration_s": float(t[-1] - t[0]),
            "start_time_s": float(t[0]),          # seconds after the first Vicon sample
            "dropped": dict(robot.dropped), "odometry_gaps": robot.odometry_gaps, "noise": config.to_mapping()}
    return RunResult(name=robot.name, source=f"MR.CLAM {robot.folder.name} robot {robot.robot}, "
                                             f"{t[-1] - t[0]:.0f} s of commanded odometry",
                     t=t, poses=trace.poses, pose_covs=trace.pose_covs, dead_reckoning=dr, truth=truth,
                     truth_ok=ok, true_landmarks=robot.landmarks, slam=slam, updates=trace.updates,
                     frame_t=np.asarray(trace.frame_t, dtype=float), refused=trace.dropped, seconds=trace.seconds,
                     association=association, association_log=score_association(trace), sensor_scores=sensor,
                     extra={"head": head, "tail": tail}, robot=robot, stream=stream, noise=config.to_mapping())
