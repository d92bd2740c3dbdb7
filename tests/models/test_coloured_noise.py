"""ColouredRangeBearing: the split of Q, the transition, sampling's correlation, bad input; and its fit."""

import numpy as np
import pytest

from ekfslam_edu.evaluation.measurement_correlation import correlations, fit_coloured, lag_products
from ekfslam_edu.models.coloured_noise import ColouredRangeBearing

MODEL = ColouredRangeBearing(0.8, 10.0, 0.5, 25.0)
Q = np.diag([0.1 ** 2, 0.02 ** 2])


def test_split_and_transition():
    Qw, Sb = MODEL.split(Q)
    np.testing.assert_allclose(Qw + Sb, Q)
    np.testing.assert_allclose(np.diag(Sb), [0.8 * 0.01, 0.5 * 0.0004])
    np.testing.assert_allclose(MODEL.transition(10.0), [np.exp(-1.0), np.exp(-0.4)])
    assert np.all(MODEL.transition(0.0) == 1.0)
    white = ColouredRangeBearing(0.0, 1.0, 0.0, 1.0)
    np.testing.assert_array_equal(white.split(Q)[0], Q)


def simulated(model, seed, landmarks=30, sightings=400):
    """Sightings of each landmark at random times (mean spacing 0.4 s) with errors drawn from ``model``."""
    rng = np.random.default_rng(seed)
    t, s, er, ep = [], [], [], []
    for lm in range(landmarks):
        tt = np.cumsum(rng.exponential(0.4, sightings))
        e = model.sample(rng, tt, Q)
        t.append(tt), s.append(np.full(sightings, lm)), er.append(e[:, 0]), ep.append(e[:, 1])
    return lag_products(np.concatenate(t), np.concatenate(s),
                        {"range": np.concatenate(er), "bearing": np.concatenate(ep)})


def test_sampled_errors_have_the_model_correlation():
    rho, n = correlations([simulated(MODEL, 1, landmarks=120)])["range"]
    # the 2-4 s bin: f e^{-lag/τ} at the bin's centre; about 120 x 160 s / 10 s independent stretches give a
    # standard error near 0.02 on ρ, so 0.06 is three of them
    expected = MODEL.correlation(np.sqrt(2.0 * 4.0))[0]
    assert rho[4] == pytest.approx(expected, abs=0.06)


# Slow (full test command only): the bounds below are the fit's spread over seeds at 60 landmarks sighted for 400 s
# each; a shorter record cannot show them, since τ_φ = 25 s is already long against 400 s.
@pytest.mark.slow
def test_fit_recovers_known_parameters():
    # 60 landmarks sighted for 400 s each; over seeds 20-27 the fits spread by about ±0.05 in the shares,
    # ±15 % in τ_r and up to +40 % in τ_φ (25 s is long against 400 s), so the bounds below are those spreads
    fit = fit_coloured([simulated(MODEL, 2, landmarks=60, sightings=1000)])
    assert fit.range_share == pytest.approx(0.8, abs=0.07)
    assert fit.range_tau_s == pytest.approx(10.0, rel=0.25)
    assert fit.bearing_share == pytest.approx(0.5, abs=0.07)
    assert fit.bearing_tau_s == pytest.approx(25.0, rel=0.5)


def test_fit_of_white_errors_correlates_nothing():
    white = fit_coloured([simulated(ColouredRangeBearing(0.0, 1.0, 0.0, 1.0), 4, landmarks=20)])
    # white errors: whatever (f, τ) the fit picks, it correlates sightings a quarter second apart by < 0.05
    assert max(white.correlation(0.25)) < 0.05


def test_bad_input():
    with pytest.raises(ValueError, match="'range_share'"):
        ColouredRangeBearing(1.0, 10.0, 0.5, 25.0)
    with pytest.raises(ValueError, match="'bearing_tau_s'"):
        ColouredRangeBearing(0.5, 10.0, 0.5, 0.0)
    with pytest.raises(ValueError, match="missing key 'coloured_bearing_tau_s'"):
        ColouredRangeBearing.from_mapping({"coloured_range_share": 0.5, "coloured_range_tau_s": 1.0,
                                           "coloured_bearing_share": 0.1}, "noise.json")
    assert ColouredRangeBearing.from_mapping(MODEL.to_mapping()) == MODEL
    with pytest.raises(ValueError, match="dt"):
        MODEL.transition(-1.0)
