"""ColouredEKFSLAM: white noise is EKFSLAM, the error states' algebra, the decay in time, gate recovery, the spec."""

import numpy as np
import pytest

from ekfslam_edu.filter.build import make_filter
from ekfslam_edu.filter.coloured import ColouredEKFSLAM
from ekfslam_edu.filter.linearisation import RightInvariant, Standard
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.filter.spec import FilterSpec
from ekfslam_edu.models.coloured_noise import ColouredRangeBearing
from ekfslam_edu.models.measurement import observe
from ekfslam_edu.models.noise import RangeBearing, WheelSlip
from ekfslam_edu.models.odometry_noise import ForwardHeading, GateRecovery

B = 0.235
SENSOR = RangeBearing(0.02, 0.01, 0.05, 0.01)
COLOURED = ColouredRangeBearing(0.8, 10.0, 0.5, 20.0)
MARKS = {1: (2.0, 0.5), 2: (1.5, -1.0), 3: (3.0, 1.5)}


def drive(slam, steps=60, seed=0):
    """A seeded drive past three landmarks: predict with dt, then observe every landmark."""
    rng = np.random.default_rng(seed)
    pose = np.zeros(3)
    for _ in range(steps):
        slam.predict(0.02, 0.025, 0.1)
        pose = pose + np.array([0.0225 * np.cos(pose[2]), 0.0225 * np.sin(pose[2]), 0.005 / B])
        for mid, m in MARKS.items():
            z, _ = observe(pose, np.array(m))
            slam.update(mid, z[0] + 0.02 * rng.standard_normal(), z[1] + 0.01 * rng.standard_normal())
    return slam


def build(cls=ColouredEKFSLAM, lin=Standard, **kw):
    return cls.from_models((0.0, 0.0, 0.0), wheelbase=B, odometry=WheelSlip(0.1), sensor=SENSOR,
                           linearisation=lin, gate_probability=0.999, **kw)


@pytest.mark.parametrize("lin", [Standard, RightInvariant])
def test_white_noise_is_ekfslam(lin):
    a, b = drive(build(lin=lin)), drive(build(EKFSLAM, lin=lin))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)


def test_error_rows_are_a_block_of_their_own_and_their_prior():
    slam = build(coloured=COLOURED)
    slam.update(1, 2.0, 0.3)
    assert slam.landmark_ids == [1] and slam.n_landmarks == 1 and slam.state_dim == 3 + 2 + 2
    assert list(slam._slots) == [1] and slam.has_error_block(1)        # the landmarks' index holds landmarks only
    Q = SENSOR.cov(2.0, 0.3)
    j = slam.state_dim - 2
    assert slam.error_index(1) == j
    np.testing.assert_allclose(slam.cov[j:, j:], COLOURED.split(Q)[1])
    np.testing.assert_array_equal(slam.measurement_error(1), [0.0, 0.0])
    # the landmark was placed with its error in it: cov(m, b) = −G_z Σ_b, and Σ_m holds the whole Q
    plain = build(EKFSLAM)
    plain.update(1, 2.0, 0.3)
    np.testing.assert_allclose(slam.cov[:5, :5], plain.cov)


def test_innovation_covariance_by_sampling_the_state():
    """S = H Σ Hᵀ + Q_white with H = [H_ν F_i, I]: sampled states through h(ξ, m) + b give the same."""
    slam = drive(build(coloured=COLOURED), steps=20)
    z_hat, S = slam.predicted_observation(2)
    mu, P = slam.mean, slam.cov
    i, j = slam.index(2), slam.error_index(2)
    rng = np.random.default_rng(5)
    N = 20_000
    X = rng.multivariate_normal(mu, P, size=N, method="cholesky")
    pred = np.array([observe(x[:3], x[i:i + 2])[0] + x[j:j + 2] for x in X])
    emp = np.cov(pred.T) + slam.noise(*z_hat)
    HPH = S - slam.noise(*z_hat)
    se = np.sqrt((np.outer(np.diag(HPH), np.diag(HPH)) + HPH * HPH) / N)    # a sample covariance's standard error
    assert np.all(np.abs(emp - S) <= 5 * se), (emp, S)


def test_removing_a_landmark_takes_its_error_block_and_renumbers_the_rest():
    slam = drive(build(coloured=COLOURED), steps=5)
    before_mu, before_P = slam.mean, slam.cov
    rows = {mid: (slam.index(mid), slam.error_index(mid)) for mid in MARKS}
    assert sorted(r for pair in rows.values() for r in pair) == list(range(3, 3 + 4 * len(MARKS), 2))
    slam.remove_landmark(2)
    assert slam.landmark_ids == [1, 3] and not slam.has_error_block(2) and slam.state_dim == 3 + 4 * 2
    with pytest.raises(KeyError, match="no error block"):
        slam.error_index(2)
    keep = np.r_[0:3, rows[1][0]:rows[1][0] + 2, rows[1][1]:rows[1][1] + 2,
                 rows[3][0]:rows[3][0] + 2, rows[3][1]:rows[3][1] + 2]
    np.testing.assert_array_equal(slam.mean, before_mu[keep])
    np.testing.assert_array_equal(slam.cov, before_P[np.ix_(keep, keep)])
    np.testing.assert_array_equal(slam.measurement_error(3), before_mu[rows[3][1]:rows[3][1] + 2])
    with pytest.raises(KeyError):
        slam.index(2)


def test_error_decays_in_time():
    slam = build(coloured=COLOURED)
    slam.update(1, 2.0, 0.3)
    j = slam.state_dim - 2
    prior = slam.cov[j:, j:].copy()
    cross = slam.cov[3:5, j:].copy()
    slam.predict(0.0, 0.0, 10.0)
    slam.predicted_observation(1)                   # brings the error forward to now
    phi = COLOURED.transition(10.0)
    np.testing.assert_allclose(slam.cov[3:5, j:], cross * phi[None, :])
    np.testing.assert_allclose(np.diag(slam.cov[j:, j:]), np.diag(prior))   # stationary: the prior again
    assert slam.time == pytest.approx(10.0)


def lost_run(recovery):
    """30 steps of the drive, then the robot has really turned 34° more than the filter thinks: the
    sightings' outcomes afterwards and the filter's remaining heading error."""
    slam = drive(build(coloured=COLOURED, recovery=recovery), steps=30)
    lost = slam.pose + np.array([0.0, 0.0, 0.6])
    outcomes = []
    for _ in range(6):
        for mid, m in MARKS.items():
            z, _ = observe(lost, np.array(m))
            outcomes.append(slam.update(mid, z[0], z[1]).accepted)
    return slam, outcomes, abs(slam.pose[2] - lost[2])


def test_gate_recovery_brings_a_lost_filter_back():
    stuck, refused_all, err_stuck = lost_run(None)
    assert not any(refused_all) and err_stuck == pytest.approx(0.6)        # without the rule: lost for good
    rule = GateRecovery(4, 0.2, np.radians(10.0), landmarks=2)
    slam, outcomes, err = lost_run(rule)
    assert slam.recoveries >= 1 and outcomes[-3:] == [True, True, True] and err < 0.1
    one = build(coloured=COLOURED, recovery=rule)
    for _ in range(10):                              # one landmark refused again and again: not lost
        one.update(1, 2.0, 0.3)
        one.update(1, 2.0, 1.3)
    assert one.recoveries == 0


def test_spec_builds_it_and_round_trips():
    d = {"k": 1.0, "k_r": 0.02, "k_phi": 0.01, "sigma_r_min": 0.05, "sigma_phi_min": 0.01, "filter": "invariant",
         **ForwardHeading(0.1, 0.02, 0.1, 0.12).to_mapping(), **COLOURED.to_mapping(),
         "recovery_rejections": 10, "recovery_sigma_xy": 0.2, "recovery_sigma_theta": 0.17}
    spec = FilterSpec.from_mapping(d, "noise.json")
    assert isinstance(spec.odometry, ForwardHeading) and spec.coloured == COLOURED
    assert FilterSpec.from_mapping(spec.to_mapping()) == spec
    slam = make_filter(spec, pose=(0.0, 0.0, 0.0), wheelbase=B)
    assert isinstance(slam, ColouredEKFSLAM) and slam.odometry.wheelbase == B
    assert slam.recovery == GateRecovery(10, 0.2, 0.17, 3 - 1)
    with pytest.raises(ValueError, match="noise.json: missing key 'recovery_sigma_theta'"):
        FilterSpec.from_mapping({k: v for k, v in d.items() if k != "recovery_sigma_theta"}, "noise.json")
    with pytest.raises(ValueError, match="noise.json: missing key 'coloured_bearing_tau_s'"):
        FilterSpec.from_mapping({k: v for k, v in d.items() if k != "coloured_bearing_tau_s"}, "noise.json")


def test_joint_compatibility_sees_the_errors():
    from ekfslam_edu.association.compatibility import MapPrediction
    slam = drive(build(coloured=COLOURED), steps=20)
    slam.predict(0.0, 0.0, 3.0)
    pred = MapPrediction.of(slam)
    for j, mid in enumerate(pred.ids):
        z_hat, S = slam.predicted_observation(mid)
        np.testing.assert_allclose(pred.z_hat[j], z_hat)
        np.testing.assert_allclose(pred.HPH[2 * j:2 * j + 2, 2 * j:2 * j + 2] + slam.noise(*z_hat), S, rtol=1e-9)
