"""The structured noise fit over several MR.CLAM robots (the bundled Dataset 6)."""

import math

import pytest
from mrclam_prefix import mrclam_prefix

from ekfslam_edu.datasets import mrclam
from ekfslam_edu.evaluation.structured_fit import RECOVERY, fit_structured, leave_one_robot_out
from ekfslam_edu.models.coloured_noise import ColouredRangeBearing
from ekfslam_edu.models.odometry_noise import ForwardHeading


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="no robots"):
        fit_structured({})
    rb = mrclam.load_robot(mrclam_prefix(tmp_path / "mrclam", 1, 60.0), 1)       # a robot's first minute will do
    with pytest.raises(ValueError, match="raw robots"):
        fit_structured({1: rb.calibrated(latency_s=0.1)})
    with pytest.raises(ValueError, match="at least two"):
        leave_one_robot_out({1: rb})


@pytest.mark.slow
def test_fit_on_two_robots_gives_models_the_filter_can_use():
    robots = {n: mrclam.load_robot(None, n) for n in (2, 3)}
    fit = fit_structured(robots)
    rec = fit["recommended"]
    assert fit["calibration_robot"] == 3 and fit["robots"] == [2, 3]     # the most measurements inside Vicon
    odo = ForwardHeading.from_mapping(rec, wheelbase=mrclam.WHEELBASE)
    col = ColouredRangeBearing.from_mapping(rec)
    # the physical quantities are of the size measured in docs/mrclam_noise_fit.md, not degenerate
    assert 0.02 < odo.forward_per_m < 0.3 and 0.02 < odo.heading_per_rad < 0.3
    assert 0.5 < col.range_share < 0.99 and 1.0 < col.range_tau_s < 100.0
    assert rec["recovery_rejections"] == RECOVERY.rejections
    assert rec["recovery_sigma_theta"] == pytest.approx(math.radians(10.0))
    for key in ("k_r", "k_phi", "sigma_r_min", "sigma_phi_min", "latency_s", "speed_scale", "gate_probability"):
        assert key in rec
