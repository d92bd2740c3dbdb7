"""MR.CLAM's configuration is parsed once into a frozen, typed MrclamConfig (FilterSpec + Calibration + wheel k)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ekfslam_edu.datasets import mrclam
from ekfslam_edu.filter.spec import FilterSpec
from ekfslam_edu.models.noise import WheelSlip
from ekfslam_edu.models.odometry_noise import ForwardHeading
from ekfslam_edu.runs import mrclam_run
from ekfslam_edu.runs.mrclam_run import Calibration, MrclamConfig

from tests.datasets.test_mrclam import make_dataset

WHEEL_FILE = {"k": 0.3, "k_r": 0.02, "k_phi": 0.01, "sigma_r_min": 0.05, "sigma_phi_min": 0.01,
              "gate_probability": 0.99, "latency_s": 0.2, "range_offset": -0.01}


def write(tmp_path, rec, consistency=None):
    p = tmp_path / "noise.json"
    p.write_text(json.dumps({"recommended": rec, **({"consistency": consistency} if consistency else {})}))
    return p


def test_the_shipped_file_is_typed_and_its_dict_view_round_trips():
    d = json.loads(mrclam_run.DEFAULT_NOISE_FILE.read_text())["recommended"]
    config = mrclam_run.load_config()
    assert isinstance(config.spec, FilterSpec) and isinstance(config.calibration, Calibration)
    assert isinstance(config.spec.odometry, ForwardHeading)           # the structured odometry model ...
    assert config.wheel_slip == WheelSlip(d["k"])                      # ... with the article's k fitted beside it
    assert config.calibration.latency_s == d["latency_s"] and config.spec.gate_probability == d["gate_probability"]
    assert MrclamConfig.from_mapping(config.to_mapping()) == config
    assert mrclam_run.load_noise() == config.to_mapping()
    assert {k: v for k, v in config.to_mapping().items() if k in d} == d       # every key as the file wrote it
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.spec = None


def test_without_ids_takes_the_residual_k_for_the_wheel_model(tmp_path):
    p = write(tmp_path, WHEEL_FILE, {"k_residual": 0.1})
    known, free = mrclam_run.load_config(p), mrclam_run.load_config(p, without_ids=True)
    assert known.spec.odometry == known.wheel_slip == WheelSlip(0.3)
    assert free.spec.odometry == free.wheel_slip == WheelSlip(0.1)          # the filter's model is the wheel model
    assert dataclasses.replace(free.spec, odometry=known.spec.odometry) == known.spec
    shipped = mrclam_run.load_config(without_ids=True)
    assert shipped.spec == mrclam_run.load_config().spec                   # forward/heading: the filter keeps its model
    assert shipped.wheel_slip.k < mrclam_run.load_config().wheel_slip.k


def test_bad_values_are_named_once_with_the_file_and_key(tmp_path):
    for bad, key in ((dict(WHEEL_FILE, speed_scale="1"), "speed_scale"), (dict(WHEEL_FILE, k_r=-1.0), "k_r"),
                     (dict(WHEEL_FILE, gate_probability=1.5), "gate_probability")):
        p = write(tmp_path, bad)
        with pytest.raises(ValueError, match=f"noise.json: recommended: '{key}'"):
            mrclam_run.load_config(p)
    no_k = {k: v for k, v in json.loads(mrclam_run.DEFAULT_NOISE_FILE.read_text())["recommended"].items() if k != "k"}
    with pytest.raises(ValueError, match="recommended: missing key 'k'"):
        mrclam_run.load_config(write(tmp_path, no_k))
    with pytest.raises(ValueError, match="consistency 'k_residual'"):
        mrclam_run.load_config(write(tmp_path, WHEEL_FILE, {"k_residual": 0}), without_ids=True)
    with pytest.raises(TypeError, match="spec must be a FilterSpec"):
        MrclamConfig(WHEEL_FILE)
    with pytest.raises(ValueError, match="Calibration: 'latency_s'"):
        Calibration(latency_s=float("nan"))


def test_calibrate_and_the_gate_from_the_typed_config(tmp_path):
    config = MrclamConfig.from_mapping(WHEEL_FILE)
    assert config.with_gate(None).spec.gate_probability is None and config.spec.gate_probability == 0.99
    assert config.with_gate(None).calibration == config.calibration
    raw = mrclam.load_robot(make_dataset(tmp_path / "mr"), 1)
    typed, mapped = mrclam_run.calibrate(raw, config), mrclam_run.calibrate(raw, WHEEL_FILE)
    assert typed.calibration == mapped.calibration == config.calibration.to_mapping()
    np.testing.assert_array_equal(typed.meas_r, mapped.meas_r)
    assert mrclam_run.calibrate(typed, config) is typed
    with pytest.raises(ValueError, match="already calibrated"):
        mrclam_run.calibrate(typed, mrclam_run.UNTUNED)
    with pytest.raises(TypeError, match="not both"):
        mrclam_run.run_mrclam(raw, config, noise=WHEEL_FILE)
