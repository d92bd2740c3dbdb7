"""The one way to build a configured filter: :func:`make_filter` of a :class:`~ekfslam_edu.filter.spec.FilterSpec`.

Every run loop builds its filter here, so a variant (a linearisation, a bias block, another noise model)
is chosen by the spec, not by editing the loops. The learner's keyword constructor ``EKFSLAM(pose=…,
wheelbase=…, k=…, …)`` stays for the chapters; it is the same filter as ``make_filter`` of the standard spec.
"""

from __future__ import annotations

from typing import Any

from numpy.typing import ArrayLike

from ekfslam_edu.filter.coloured import ColouredEKFSLAM
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.spec import BIAS_MODES, FILTER_KEYS, NOISE_KEYS, FilterSpec

__all__ = ["make_filter", "FilterSpec", "NOISE_KEYS", "FILTER_KEYS", "BIAS_MODES"]

_UNSET = object()


def make_filter(spec: FilterSpec, pose: ArrayLike, wheelbase: float, pose_cov: ArrayLike | None = None,
                gate_probability: Any = _UNSET, **options: Any) -> EKFSLAM:
    """The filter ``spec`` describes, started at ``pose`` (covariance ``pose_cov``, default zero).

    ``gate_probability`` overrides the spec's gate (``None``: none — an associator that gates itself
    passes ``None``); ``options`` go to the filter as they are (``joseph=True``, ``capacity``,
    ``min_landmark_range``), so a misspelt one fails loudly. A configuration mapping is parsed once by
    :meth:`FilterSpec.from_mapping` where it is read, not here.
    """
    if not isinstance(spec, FilterSpec):
        raise TypeError(f"make_filter: spec must be a FilterSpec (FilterSpec.from_mapping parses a mapping), "
                        f"got {type(spec).__name__}")
    gate = spec.gate_probability if gate_probability is _UNSET else gate_probability
    odometry = spec.odometry.bound(wheelbase) if hasattr(spec.odometry, "bound") else spec.odometry
    if spec.coloured is not None or spec.recovery is not None:     # the structured models (filter/coloured.py)
        return ColouredEKFSLAM.from_models(pose, pose_cov, wheelbase=wheelbase, odometry=odometry, sensor=spec.sensor,
                                           linearisation=spec.linearisation, bias=spec.bias, gate_probability=gate,
                                           coloured=spec.coloured, recovery=spec.recovery, **options)
    return EKFSLAM.from_models(pose, pose_cov, wheelbase=wheelbase, odometry=odometry, sensor=spec.sensor,
                               linearisation=spec.linearisation, bias=spec.bias, gate_probability=gate, **options)
