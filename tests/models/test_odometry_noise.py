"""ForwardHeading and GateRecovery: covariance against sampling, grid independence, correlated wheels, bad input."""

import numpy as np
import pytest

from ekfslam_edu.models.odometry_noise import ForwardHeading, GateRecovery, step_terms

B = 0.235
MODEL = ForwardHeading(0.07, 0.02, 0.1, 0.12, wheelbase=B)


def test_cov_matches_sampling():
    rng = np.random.default_rng(3)
    for ds_l, ds_r in ((0.05, 0.06), (-0.02, 0.02), (0.0, 0.0), (0.1, -0.03)):
        e = MODEL.sample(rng, ds_l, ds_r, size=(200_000,))
        C = MODEL.cov(ds_l, ds_r)
        emp = e.T @ e / e.shape[0]
        # each entry of a sample covariance of 2e5 draws is within 5 of its standard errors
        se = np.sqrt((C * C + np.outer(np.diag(C), np.diag(C))) / e.shape[0])
        assert np.all(np.abs(emp - C) <= 5 * se + 1e-15), (ds_l, ds_r, emp, C)


def test_variance_adds_up_however_the_motion_is_cut():
    one = MODEL.cov(0.08, 0.10)
    halves = 2 * MODEL.cov(0.04, 0.05)
    tenths = 10 * MODEL.cov(0.008, 0.010)
    np.testing.assert_allclose(halves, one, rtol=1e-12)
    np.testing.assert_allclose(tenths, one, rtol=1e-12)


def test_forward_error_correlates_the_wheels():
    fwd = ForwardHeading(0.1, 0.0, 0.01, 0.01, wheelbase=B).cov(0.1, 0.1)
    rho = fwd[0, 1] / np.sqrt(fwd[0, 0] * fwd[1, 1])
    assert rho > 0.99
    head = ForwardHeading(0.0, 0.1, 0.0, 0.0, wheelbase=B).cov(0.1, 0.1)
    assert head[0, 1] / np.sqrt(head[0, 0] * head[1, 1]) == pytest.approx(-1.0)


def test_in_place_turns_use_their_own_term():
    s, th, th_ip = step_terms([-0.02, 0.02], [0.02, 0.03], B)
    assert th_ip[0] > 0 and th[0] == 0          # wheels opposite: in place
    assert th_ip[1] == 0 and th[1] > 0          # both forward: driving
    vs, vt = MODEL.variances(-0.02, 0.02)
    assert vs == 0 and vt == pytest.approx(0.12 ** 2 * 0.04 / B)


def test_mapping_round_trip_and_bad_input():
    assert ForwardHeading.from_mapping(MODEL.to_mapping(), wheelbase=B) == MODEL
    with pytest.raises(ValueError, match="'heading_per_rad'"):
        ForwardHeading.from_mapping({**MODEL.to_mapping(), "heading_per_rad": -1}, wheelbase=B, where="noise.json")
    with pytest.raises(ValueError, match="missing key 'forward_per_m'"):
        ForwardHeading.from_mapping({}, wheelbase=B)
    with pytest.raises(ValueError, match="wheelbase"):
        ForwardHeading(0.1, 0.1, 0.1, 0.1, wheelbase=0.0)
    unbound = ForwardHeading.from_mapping(MODEL.to_mapping())
    with pytest.raises(ValueError, match="no wheelbase bound"):
        unbound.cov(0.1, 0.1)
    assert unbound.bound(B) == MODEL
    with pytest.raises(ValueError, match="ds_l"):
        MODEL.cov(float("nan"), 0.0)


def test_gate_recovery():
    rule = GateRecovery(3, 0.2, 0.17)
    assert not rule.fires(2, 2) and rule.fires(3, 2)
    assert not rule.fires(10, 1)                 # one landmark refused again and again: a misread, not lost
    np.testing.assert_allclose(np.diag(rule.widening()), [0.04, 0.04, 0.17 ** 2])
    assert not GateRecovery(0, 0.2, 0.17).fires(100, 5)
    with pytest.raises(ValueError, match="rejections"):
        GateRecovery(-1, 0.2, 0.1)
    with pytest.raises(ValueError, match="landmarks"):
        GateRecovery(3, 0.2, 0.1, landmarks=1.5)
