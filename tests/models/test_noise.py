"""The typed noise models: their covariance is the article's formula, their samples have that covariance."""

import math

import numpy as np
import pytest

from ekfslam_edu.models import measurement, motion
from ekfslam_edu.models.noise import RangeBearing, WheelSlip

N = 40_000          # samples per check; the tolerances below are 5 standard errors of a sample covariance


def assert_sample_cov(samples, cov):
    """The sample covariance of ``samples`` (N, 2) against ``cov``, within 5 standard errors of each entry:
    ``sd(S_ij) = √((Σ_ii Σ_jj + Σ_ij²) / N)`` for Gaussian samples."""
    n = samples.shape[0]
    S = samples.T @ samples / n                   # the mean is known to be zero
    sd = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov ** 2) / n)
    assert np.all(np.abs(S - cov) <= 5 * sd), (S, cov, sd)


@pytest.mark.parametrize("ds", [(0.02, 0.03), (-0.01, 0.015), (0.0, 0.04)])
def test_wheel_slip_cov_is_sigma_k_times_ds_per_wheel(ds):
    k = 0.07
    model = WheelSlip(k)
    np.testing.assert_array_equal(model.cov(*ds), np.diag([(k * ds[0]) ** 2, (k * ds[1]) ** 2]))
    np.testing.assert_array_equal(model.cov(*ds, dt=0.02), model.cov(*ds))        # dt: accepted, unused
    np.testing.assert_array_equal(motion.control_covariance(*ds, k), model.cov(*ds))


def test_wheel_slip_samples_have_its_covariance():
    model, ds = WheelSlip(0.1), (0.02, -0.05)
    e = model.sample(np.random.default_rng(1), *ds, size=(N,))
    assert e.shape == (N, 2)
    assert_sample_cov(e, model.cov(*ds))


def test_wheel_slip_samples_broadcast_over_steps_and_runs():
    ds_l, ds_r = np.array([0.01, 0.0, -0.02]), np.array([0.02, 0.0, 0.01])
    e = WheelSlip(0.05).sample(np.random.default_rng(2), ds_l, ds_r, size=(4,))
    assert e.shape == (4, 3, 2)
    assert np.all(e[:, 1] == 0.0)                  # a wheel standing still is certain of standing still


@pytest.mark.parametrize("r, phi", [(1.5, 0.4), (0.3, -2.9), (2.0, 0.0), (1.0, 0.3 + 2 * math.pi)])
def test_range_bearing_cov_is_eq10_with_floors(r, phi):
    k_r, k_phi, s_r, s_phi = 0.02, 0.05, 0.01, 0.004
    model = RangeBearing(k_r, k_phi, s_r, s_phi)
    p = math.remainder(phi, 2 * math.pi)
    want = np.diag([max(k_r * r, s_r) ** 2, max(k_phi * abs(p), s_phi) ** 2])
    np.testing.assert_allclose(model.cov(r, phi), want, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(measurement.measurement_noise(r, phi, k_r, k_phi, s_r, s_phi), model.cov(r, phi))
    assert np.allclose(np.square(model.std(r, phi)), np.diag(want), rtol=1e-12, atol=0)


def test_range_bearing_without_floors_is_eq10_and_blind_straight_ahead():
    assert RangeBearing(0.02, 0.05).cov(2.0, 0.0)[1, 1] == 0.0


def test_range_bearing_samples_have_its_covariance():
    model, r, phi = RangeBearing(0.02, 0.05, 0.01, 0.004), 1.7, -0.6
    e = model.sample(np.random.default_rng(3), np.full(N, r), np.full(N, phi))
    assert e.shape == (N, 2)
    assert_sample_cov(e, model.cov(r, phi))


@pytest.mark.parametrize("make, key", [(lambda: WheelSlip(-0.1), "'k'"), (lambda: WheelSlip(float("nan")), "'k'"),
                                       (lambda: RangeBearing(0.1, True), "'k_phi'"),
                                       (lambda: RangeBearing(0.1, 0.1, sigma_r_min="1"), "'sigma_r_min'")])
def test_bad_constants_are_refused_naming_the_key(make, key):
    with pytest.raises(ValueError, match=key):
        make()


def test_from_mapping_names_the_file_and_the_key_and_round_trips():
    d = {"k": 0.06, "k_r": 0.012, "k_phi": 0.0, "sigma_r_min": 0.0002, "sigma_phi_min": 0.0036}
    assert WheelSlip.from_mapping(WheelSlip.from_mapping(d).to_mapping()) == WheelSlip.from_mapping(d)
    assert RangeBearing.from_mapping(RangeBearing.from_mapping(d).to_mapping()) == RangeBearing.from_mapping(d)
    with pytest.raises(ValueError, match="robot.json: missing key 'k_phi'"):
        RangeBearing.from_mapping({k: v for k, v in d.items() if k != "k_phi"}, "robot.json")
    with pytest.raises(ValueError, match="noise.json: 'k' must be a finite number >= 0, got -1"):
        WheelSlip.from_mapping(dict(d, k=-1), "noise.json")
