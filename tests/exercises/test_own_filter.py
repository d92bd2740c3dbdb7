"""Chapter 06's own filter: the learner's pieces of 01-05 that pass their checks, the package's for the others."""

import numpy as np

from ekfslam_edu.course import capstone
from ekfslam_edu.exercises import ch06_full_slam, ch14_capstone
from ekfslam_edu.models import measurement, motion


def test_with_no_pieces_every_piece_is_the_package_s_and_the_filter_matches_the_package():
    cls, whose = ch06_full_slam.own_filter({})
    assert set(whose) == {name for name, _, _ in ch06_full_slam.OWN_PIECES}
    assert all(who.startswith("the package's — not defined") for who in whose.values()), whose
    sb = ch14_capstone.side_by_side(cls, capstone.seeded_events())
    assert sb.largest_gap <= 1 and len(sb.package.landmark_ids) >= 12


def test_a_passing_piece_is_used_a_stub_and_a_failing_piece_are_not_and_each_says_why():
    def my_odometry_step(pose, ds_l, ds_r, b):            # a wrapper: the learner's own function object
        return motion.odometry_step(pose, ds_l, ds_r, b)

    def my_update(mean, cov, index, z, Q):
        raise NotImplementedError("your code here")

    def my_measurement_noise(r, phi, k_r, k_phi, sigma_r_min, sigma_phi_min):    # eq. 10 without the floors
        return measurement.measurement_noise(r, phi, k_r, k_phi, 0.0, 0.0)

    cls, whose = ch06_full_slam.own_filter({"my_odometry_step": my_odometry_step, "my_update": my_update,
                                             "my_measurement_noise": my_measurement_noise})
    assert whose["my_odometry_step"] == "yours"
    assert "still a stub" in whose["my_update"]
    assert whose["my_measurement_noise"].startswith("the package's — it fails that check:"), whose
    assert cls.pieces["my_odometry_step"] is my_odometry_step
    assert cls.pieces["my_update"] is not my_update and cls.pieces["my_measurement_noise"] is not my_measurement_noise
    sb = ch14_capstone.side_by_side(cls, capstone.seeded_events())
    assert sb.largest_gap <= 1
    assert np.isfinite(sb.mine.cov).all()
