"""The filter's spec: parsed once with errors naming the file and key, round-tripped, and the one builder."""

import numpy as np
import pytest

import ekfslam_edu
from ekfslam_edu import EKFSLAM
from ekfslam_edu.filter import build, linearisation as lin
from ekfslam_edu.filter.bias import BiasBlock
from ekfslam_edu.filter.spec import NOISE_KEYS, FilterSpec
from ekfslam_edu.models.noise import RangeBearing, WheelSlip
from tests.filter.test_slam import PARAMS, drive

NOISE = {k: PARAMS[k] for k in NOISE_KEYS}


@pytest.mark.parametrize("change, message", [
    ({"k": -0.1}, "'k' must be a finite number >= 0"),
    ({"k_r": "0.1"}, "'k_r' must be a finite number >= 0"),
    ({"sigma_phi_min": None}, "'sigma_phi_min' must be a finite number >= 0"),
    ({"filter": "ukf"}, "'filter' must be one of"),
    ({"bias": "online"}, "'bias' must be one of"),
    ({"bias": "estimate"}, "'bias' needs 'bias_prior_std'"),
    ({"bias": "estimate", "bias_prior_std": [0.1, 0.1]}, "'bias_prior_std' must be a list of 4 or 6"),
    ({"bias": "estimate", "bias_prior_std": [0.1] * 4, "bias_prior_mean": [0.0] * 6}, "'bias_prior_mean' needs 4"),
    ({"gate_probability": 1.0}, "'gate_probability' must be null or in"),
])
def test_a_bad_value_is_refused_naming_the_file_and_the_key(change, message):
    with pytest.raises(ValueError, match=f"^data/x/noise.json: {message}"):
        FilterSpec.from_mapping(dict(NOISE, **change), "data/x/noise.json")


def test_a_missing_key_is_named():
    with pytest.raises(ValueError, match="robot.json: missing key 'k_r'"):
        FilterSpec.from_mapping({k: v for k, v in NOISE.items() if k != "k_r"}, "robot.json")


@pytest.mark.parametrize("extra", [{}, {"filter": "fej", "gate_probability": 0.99},
                                   {"filter": "invariant", "bias": "consider", "bias_prior_std": [0.01, 0, 0, 0]},
                                   {"bias": "estimate", "bias_prior_std": [0.01] * 6, "bias_prior_mean": [0.001] * 6}])
def test_the_spec_round_trips_and_is_frozen(extra):
    spec = FilterSpec.from_mapping(dict(NOISE, calibration_key=1.0, **extra))     # other keys are not the filter's
    assert FilterSpec.from_mapping(spec.to_mapping()) == spec
    assert spec.replaced({}) == spec
    with pytest.raises(AttributeError):
        spec.odometry = WheelSlip(1.0)
    assert spec.replaced({"k": 0.5}).odometry == WheelSlip(0.5) and spec.odometry == WheelSlip(PARAMS["k"])


def test_replaced_refuses_a_key_that_is_not_the_specs():
    with pytest.raises(ValueError, match="filter_kwargs: 'joseph' is not a key"):
        FilterSpec.from_mapping(NOISE).replaced({"joseph": True}, "filter_kwargs")


def test_the_spec_holds_typed_values():
    spec = FilterSpec.from_mapping(dict(NOISE, filter="invariant", bias="estimate", bias_prior_std=[0.01, 0, 0, 0]))
    assert spec.odometry == WheelSlip(PARAMS["k"]) and isinstance(spec.sensor, RangeBearing)
    assert spec.linearisation is lin.RightInvariant
    assert spec.bias == BiasBlock((0.01, 0.0, 0.0, 0.0)) and spec.bias.dim == 4 and not spec.bias.consider
    with pytest.raises(TypeError, match="linearisation"):
        FilterSpec(WheelSlip(0.1), spec.sensor, linearisation="fej")


@pytest.mark.parametrize("name", sorted(lin.BY_NAME))
def test_make_filter_of_a_spec_equals_the_models_constructor_numerically(name):
    """make_filter(spec) is EKFSLAM.from_models with the spec's parts, and the standard spec is the
    learner's keyword filter — the same bits on a short run."""
    spec = FilterSpec.from_mapping(dict(NOISE, filter=name, gate_probability=0.999))
    built = build.make_filter(spec, (0.1, 0.0, 0.2), PARAMS["wheelbase"])
    direct = EKFSLAM.from_models((0.1, 0.0, 0.2), wheelbase=PARAMS["wheelbase"], odometry=WheelSlip(PARAMS["k"]),
                                 sensor=RangeBearing.from_mapping(PARAMS), linearisation=lin.BY_NAME[name],
                                 gate_probability=0.999)
    filters = [built, direct]
    if name == "ekf":
        filters.append(EKFSLAM((0.1, 0.0, 0.2), **PARAMS, gate_probability=0.999))
    drive(filters, seed=21, steps=150, n_landmarks=6)
    for f in filters[1:]:
        assert np.array_equal(built.mean, f.mean) and np.array_equal(built.cov, f.cov)


def test_make_filter_takes_a_spec_and_its_gate_unless_overridden():
    spec = FilterSpec.from_mapping(dict(NOISE, gate_probability=0.99))
    assert build.make_filter(spec, (0, 0, 0), 0.3).gate is not None
    assert build.make_filter(spec, (0, 0, 0), 0.3, gate_probability=None).gate is None
    with pytest.raises(TypeError, match="spec must be a FilterSpec"):
        build.make_filter(["k"], (0, 0, 0), 0.3)


def test_predict_passes_the_step_duration_to_the_odometry_model():
    seen = []

    class Recording(WheelSlip):
        def cov_unchecked(self, ds_l, ds_r, dt=None):
            seen.append(dt)
            return super().cov_unchecked(ds_l, ds_r, dt)

    f = EKFSLAM.from_models((0, 0, 0), wheelbase=0.3, odometry=Recording(0.1), sensor=RangeBearing(0.1, 0.1))
    f.predict(0.01, 0.02, dt=0.02)
    f.predict(0.01, 0.02)
    assert seen == [0.02, None]


def test_observation_refused_is_exported_at_the_top_level():
    from ekfslam_edu.filter.results import ObservationRefused
    assert ekfslam_edu.ObservationRefused is ObservationRefused
