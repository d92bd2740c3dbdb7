"""The filter's configuration, parsed and validated once: a frozen, typed :class:`FilterSpec`.

A spec holds the odometry noise model (:class:`~ekfslam_edu.models.noise.WheelSlip`, ``Σ_u`` of eq. 2), the
range-bearing model (:class:`~ekfslam_edu.models.noise.RangeBearing`, eq. 10 with floors), the
linearisation (:mod:`~ekfslam_edu.filter.linearisation`), the bias block (:class:`~ekfslam_edu.filter.bias.BiasBlock`
or ``None``) and the filter's own χ² gate. :meth:`FilterSpec.from_mapping` reads it from a ``robot.json``'s
``noise``, a ``noise.json``'s ``recommended`` or command-line values — every error names the file (``where``)
and the key — and :meth:`FilterSpec.to_mapping` writes it back (``from_mapping(to_mapping())`` is the same
spec). Keys outside :data:`SPEC_KEYS` (a calibration, …) are not the filter's and are ignored.
:func:`ekfslam_edu.filter.build.make_filter` turns a spec into a filter.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ekfslam_edu.filter import linearisation as lin
from ekfslam_edu.filter.bias import BiasBlock
from ekfslam_edu.models.coloured_noise import COLOURED_KEYS, ColouredRangeBearing
from ekfslam_edu.models.noise import ODOMETRY_KEYS, SENSOR_KEYS, RangeBearing, WheelSlip
from ekfslam_edu.models.odometry_noise import FORWARD_HEADING_KEYS, ForwardHeading, GateRecovery

#: the noise models' keys, the one list (``k``; ``k_r, k_phi, sigma_r_min, sigma_phi_min``)
NOISE_KEYS = ODOMETRY_KEYS + SENSOR_KEYS
#: the keys that choose the filter (beside the noise and the gate)
FILTER_KEYS = ("filter", "bias", "bias_prior_std", "bias_prior_mean")
#: the gate-recovery rule's keys (:class:`~ekfslam_edu.models.odometry_noise.GateRecovery`; the last is optional)
RECOVERY_KEYS = ("recovery_rejections", "recovery_sigma_xy", "recovery_sigma_theta", "recovery_landmarks")
#: the structured models' keys: forward/heading odometry (instead of ``k``), coloured noise, recovery
STRUCTURED_KEYS = FORWARD_HEADING_KEYS + COLOURED_KEYS + RECOVERY_KEYS
SPEC_KEYS = NOISE_KEYS + ("gate_probability",) + FILTER_KEYS + STRUCTURED_KEYS
BIAS_MODES = (None, "estimate", "consider")


def gate_or_none(v: Any, where: str, key: str = "gate_probability") -> float | None:
    """``None`` or a probability in (0, 1), or ``ValueError`` naming ``where`` and ``key``."""
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1:
        raise ValueError(f"{where}: {key!r} must be null or in (0, 1), got {v!r}")
    return float(v)


def _recovery(d, where: str) -> GateRecovery | None:
    """The gate-recovery rule of a configuration (``None`` without its keys), errors naming ``where`` and the key."""
    if not any(k in d for k in RECOVERY_KEYS):
        return None
    missing = [k for k in RECOVERY_KEYS[:3] if k not in d]
    if missing:
        raise ValueError(f"{where}: missing key {missing[0]!r}")
    try:
        return GateRecovery(d["recovery_rejections"], d["recovery_sigma_xy"], d["recovery_sigma_theta"],
                            d.get("recovery_landmarks", 2))
    except ValueError as exc:
        raise ValueError(f"{where}: recovery_{str(exc).removeprefix('GateRecovery: ').strip(chr(39))}") from None


@dataclass(frozen=True)
class FilterSpec:
    """Everything that configures a filter, typed (see the module docstring)."""

    odometry: WheelSlip | ForwardHeading
    sensor: RangeBearing
    linearisation: type[lin.Standard] = lin.Standard
    bias: BiasBlock | None = None
    gate_probability: float | None = None
    coloured: ColouredRangeBearing | None = None
    recovery: GateRecovery | None = None

    def __post_init__(self):
        if not isinstance(self.sensor, RangeBearing):
            raise TypeError(f"FilterSpec: sensor must be a RangeBearing, got {type(self.sensor).__name__}")
        if not hasattr(self.odometry, "cov_unchecked"):
            raise TypeError(f"FilterSpec: odometry must be an odometry noise model, got {type(self.odometry).__name__}")
        if self.linearisation not in lin.BY_NAME.values():
            raise TypeError(f"FilterSpec: linearisation must be one of {list(lin.BY_NAME)}, got {self.linearisation!r}")
        if self.bias is not None and not isinstance(self.bias, BiasBlock):
            raise TypeError(f"FilterSpec: bias must be a BiasBlock or None, got {type(self.bias).__name__}")
        object.__setattr__(self, "gate_probability", gate_or_none(self.gate_probability, "FilterSpec"))
        if self.coloured is not None and not isinstance(self.coloured, ColouredRangeBearing):
            raise TypeError(f"FilterSpec: coloured must be a ColouredRangeBearing or None, got {type(self.coloured).__name__}")
        if self.recovery is not None and not isinstance(self.recovery, GateRecovery):
            raise TypeError(f"FilterSpec: recovery must be a GateRecovery or None, got {type(self.recovery).__name__}")

    @classmethod
    def from_mapping(cls, d: Mapping, where: str = "noise") -> FilterSpec:
        """The spec of a configuration mapping; ``ValueError`` naming ``where`` and the key on any bad value."""
        if not hasattr(d, "get"):
            raise ValueError(f"{where}: must be an object with keys {list(NOISE_KEYS)}, got {type(d).__name__}")
        name = d.get("filter", lin.Standard.name)
        if name not in lin.BY_NAME:
            raise ValueError(f"{where}: 'filter' must be one of {sorted(lin.BY_NAME)}, got {name!r}")
        mode = d.get("bias")
        if mode not in BIAS_MODES:
            raise ValueError(f"{where}: 'bias' must be one of {list(BIAS_MODES)}, got {mode!r}")
        bias = None
        if mode is not None:
            if d.get("bias_prior_std") is None:
                raise ValueError(f"{where}: 'bias' needs 'bias_prior_std' (std-devs of range offset, range scale, "
                                 "bearing offset, bearing scale[, left and right wheel scale])")
            try:
                bias = BiasBlock(d["bias_prior_std"], d.get("bias_prior_mean"), consider=mode == "consider")
            except ValueError as exc:
                raise ValueError(f"{where}: {str(exc).removeprefix('bias: ')}") from None
        # forward/heading odometry when its keys are there (``k`` is then not the filter's), else WheelSlip
        odometry = (ForwardHeading.from_mapping(d, None, where) if any(k in d for k in FORWARD_HEADING_KEYS)
                    else WheelSlip.from_mapping(d, where))
        coloured = ColouredRangeBearing.from_mapping(d, where) if any(k in d for k in COLOURED_KEYS) else None
        return cls(odometry=odometry, sensor=RangeBearing.from_mapping(d, where),
                   linearisation=lin.BY_NAME[name], bias=bias,
                   gate_probability=gate_or_none(d.get("gate_probability"), where),
                   coloured=coloured, recovery=_recovery(d, where))

    def to_mapping(self) -> dict:
        """The configuration keys of this spec (what :meth:`from_mapping` reads)."""
        out = {**self.odometry.to_mapping(), **self.sensor.to_mapping(), "gate_probability": self.gate_probability,
               "filter": self.linearisation.name}
        if self.bias is not None:
            out.update(bias="consider" if self.bias.consider else "estimate", bias_prior_std=list(self.bias.prior_std),
                       bias_prior_mean=list(self.bias.prior_mean))
        if self.coloured is not None:
            out.update(self.coloured.to_mapping())
        if self.recovery is not None:
            r = self.recovery
            out.update(recovery_rejections=r.rejections, recovery_sigma_xy=r.sigma_xy,
                       recovery_sigma_theta=r.sigma_theta, recovery_landmarks=r.landmarks)
        return out

    def replaced(self, changes: Mapping, where: str = "filter options") -> FilterSpec:
        """This spec with the :data:`SPEC_KEYS` in ``changes`` (a mapping) changed, parsed again."""
        unknown = [k for k in changes if k not in SPEC_KEYS]
        if unknown:
            raise ValueError(f"{where}: {unknown[0]!r} is not a key of the filter's spec {list(SPEC_KEYS)}")
        return FilterSpec.from_mapping({**self.to_mapping(), **changes}, where)
