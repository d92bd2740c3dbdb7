"""The factor graph of the filter's data (GTSAM): the same model gives the filter's answer where the filter is
exact, a better one on the room run, and bad input fails with a clear error."""

import math

import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam", reason="gtsam has no wheel for this Python: the smoothing chapter is skipped")

from ekfslam_edu.filter.slam import EKFSLAM  # noqa: E402
from ekfslam_edu.models import measurement, motion  # noqa: E402
from ekfslam_edu.runs.events import FRAME, POSE, PREDICT, room_events  # noqa: E402
from ekfslam_edu.runs.loop import drive  # noqa: E402
from ekfslam_edu.smoothing import custom, estimators, graph, solve  # noqa: E402

NOISE = {"k": 0.05, "k_r": 0.02, "k_phi": 0.0, "sigma_r_min": 0.01, "sigma_phi_min": 0.02}
B = 0.3
MARKERS = {3: (1.0, 0.8), 7: (2.0, -0.5), 11: (0.5, -1.0), 20: (2.5, 1.2)}
START_COV = np.diag([1e-4, 2e-4, 1e-4])


def noise_free_events(steps=60, every=3):
    """A curving drive seen without noise: every filter update has a zero innovation, so the EKF linearises at
    the true states throughout and is exact there, as is the batch solution (whose residuals are all zero)."""
    rng = np.random.default_rng(4)
    pose, t, events = np.array([0.1, -0.2, 0.3]), 0.0, []
    for i in range(steps + 1):
        if i > 0:
            ds_l, ds_r = 0.05 + 0.01 * rng.random(), 0.06 + 0.015 * math.sin(i / 7)
            pose = motion.odometry_step(pose, ds_l, ds_r, B)[0]
            t += 0.1
            events.append((PREDICT, ds_l, ds_r))
        if i % every == 0:
            obs = [(m, *measurement.observe(pose, np.array(p))[0]) for m, p in MARKERS.items()]
            events.append((FRAME, obs, [o[0] for o in obs], t))
        events.append((POSE, t))
    return events


def test_noise_free_batch_marginals_equal_the_filters_final_mean_and_covariance():
    events = noise_free_events()
    slam = EKFSLAM(pose=(0.1, -0.2, 0.3), pose_cov=START_COV, wheelbase=B, **NOISE)
    drive(slam, events)
    data = graph.graph_data(events, (0.1, -0.2, 0.3), B, NOISE, start_cov=START_COV)
    assert data.landmark_ids == slam.landmark_ids
    out = solve.batch(data)
    assert np.allclose(out.key_poses[-1], slam.pose, atol=1e-9)
    assert np.allclose(out.map_mean, slam.mean[3:], atol=1e-9)
    # the joint covariance of the last pose and the map, in the filter's state order and world frame
    assert out.last_joint.shape == slam.cov.shape
    assert np.allclose(out.last_joint, slam.cov, rtol=1e-6, atol=1e-10), np.abs(out.last_joint - slam.cov).max()
    assert np.allclose(out.pose_covs[-1], slam.pose_cov, rtol=1e-6, atol=1e-10)


def test_a_wrong_odometry_noise_breaks_the_equality():
    """The equality above is not automatic: the graph's odometry noise must be the filter's."""
    events = noise_free_events()
    slam = EKFSLAM(pose=(0.1, -0.2, 0.3), pose_cov=START_COV, wheelbase=B, **NOISE)
    drive(slam, events)
    out = solve.batch(graph.graph_data(events, (0.1, -0.2, 0.3), B, dict(NOISE, k=0.06), start_cov=START_COV))
    assert not np.allclose(out.last_joint, slam.cov, rtol=1e-3, atol=1e-8)


def test_isam2_and_a_long_fixed_lag_agree_with_batch_and_lag_zero_is_a_filter():
    events = noise_free_events(steps=30)
    rng = np.random.default_rng(9)        # noisy observations: the three differ from a filter but not in the end
    noisy = [(e[0], [(o[0], o[1] + 0.01 * rng.standard_normal(), o[2] + 0.01 * rng.standard_normal()) for o in e[1]],
              e[2], e[3]) if e[0] == FRAME else e for e in events]
    data = graph.graph_data(noisy, (0.1, -0.2, 0.3), B, NOISE, start_cov=START_COV)
    ref = solve.batch(data)
    inc = solve.isam2(data)
    assert np.allclose(inc.key_poses, ref.key_poses, atol=1e-6)
    assert np.allclose(inc.map_cov, ref.map_cov, rtol=1e-4, atol=1e-10)
    long = solve.fixed_lag(data, lag=100.0)
    assert np.allclose(long.key_poses[-1], ref.key_poses[-1], atol=1e-6)
    assert np.allclose(solve.fixed_lag(data, lag=100.0, incremental=True).key_poses, long.key_poses, atol=1e-5)
    zero = solve.fixed_lag(data, lag=0.0)                 # each pose kept as it was filtered: not the smoothed one
    assert not np.allclose(zero.key_poses[:-1], ref.key_poses[:-1], atol=1e-4)
    assert np.allclose(zero.key_poses[-1], ref.key_poses[-1], atol=1e-3)
    # at lag 0 iSAM2 takes one Gauss-Newton step per update where the batch smoother iterates to convergence
    assert np.allclose(solve.fixed_lag(data, lag=0.0, incremental=True).key_poses, zero.key_poses, atol=1e-3)


@pytest.fixture(scope="module")
def room(bundled_room, bundled_room_result):
    return bundled_room, bundled_room_result


def _landmark_rmse(lms, truth):
    return math.sqrt(np.mean([np.sum((lms[m] - np.asarray(truth[m])) ** 2) for m in lms if m in truth]))


def _pose_rmse(poses, truth):
    return math.sqrt(np.mean(np.sum((poses[:, :2] - truth[:, :2]) ** 2, axis=1)))


def test_on_the_room_run_the_batch_map_is_at_least_as_accurate_as_the_filters(room):
    run, ekf = room
    out = estimators.smooth(ekf, room_events(run), "batch")
    assert sorted(out.landmark_ids) == sorted(ekf.slam.landmark_ids)
    assert _landmark_rmse(out.landmarks, run.markers) <= _landmark_rmse(ekf.slam.landmarks, run.markers)
    assert _pose_rmse(out.poses, ekf.truth) < _pose_rmse(ekf.poses, ekf.truth)
    result = estimators.as_run_result(ekf, out)
    assert result.poses is out.poses and result.slam is out and all(u.nis is None for _, u in result.updates)


def test_bad_input_is_named():
    events = noise_free_events(steps=6)
    with pytest.raises(ValueError, match="noise: missing key"):
        graph.graph_data(events, (0, 0, 0), B, {"k": 0.1})
    with pytest.raises(ValueError, match="start"):
        graph.graph_data(events, (0, 0), B, NOISE)
    with pytest.raises(ValueError, match="wheelbase"):
        graph.graph_data(events, (0, 0, 0), -1.0, NOISE)
    with pytest.raises(ValueError, match="no usable observation"):
        graph.graph_data([e for e in events if e[0] != FRAME], (0, 0, 0), B, NOISE)
    with pytest.raises(ValueError, match="unknown event kind"):
        graph.graph_data([("jump", 1.0)], (0, 0, 0), B, NOISE)
    data = graph.graph_data(events, (0, 0, 0), B, NOISE)
    with pytest.raises(ValueError, match="lag"):
        solve.fixed_lag(data, lag=-1.0)
    with pytest.raises(ValueError, match="initial_poses"):
        solve.batch(data, initial_poses=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="method"):
        estimators.smooth(None, events, "ukf")


def test_a_hand_written_odometry_factor_gives_gtsams_answer_and_a_wrong_jacobian_another():
    events = noise_free_events(steps=30)
    rng = np.random.default_rng(9)
    noisy = [(e[0], [(o[0], o[1] + 0.01 * rng.standard_normal(), o[2] + 0.01 * rng.standard_normal()) for o in e[1]],
              e[2], e[3]) if e[0] == FRAME else e for e in events]
    data = graph.graph_data(noisy, (0.1, -0.2, 0.3), B, NOISE, start_cov=START_COV)
    ref = solve.batch(data)
    mine = custom.batch_with_odometry(data, custom.odometry_error)
    # its noise is rotated by x_i's heading at the start, GTSAM's between factor's moves with x_i: 0.1 mm apart
    assert np.abs(mine.key_poses - ref.key_poses).max() < 1e-4

    def transposed(xi, xj, rel):
        e, H_i, H_j = custom.odometry_error(xi, xj, rel)
        return e, H_i.T, H_j
    wrong = custom.batch_with_odometry(data, transposed)
    assert np.abs(wrong.key_poses - ref.key_poses).max() > 1e-3
    with pytest.raises(ValueError, match="xi"):
        custom.odometry_error((0, 0), (0, 0, 0), (0, 0, 0))


def test_the_odometry_between_keyframes_and_the_samples_match_the_step_by_step_equations():
    """``graph_data`` composes eq. 1 on floats and ``samples`` composes every sample at once: both against the
    literal step-by-step products (``motion.odometry_step_unchecked``, ``compose``, ``J Σ Jᵀ + R Σ_rel Rᵀ``)."""
    events = noise_free_events(steps=40, every=4)
    data = graph.graph_data(events, (0.1, -0.2, 0.3), B, NOISE, start_cov=START_COV)
    odometry = data.odometry_model
    rel, cov, expected = np.zeros(3), np.zeros((3, 3)), []
    for ev in events:                                  # the keyframes' relative poses, one step at a time
        if ev[0] == PREDICT:
            rel, G_xi, G_u = motion.odometry_step_unchecked(rel, ev[1], ev[2], B)
            cov = G_xi @ cov @ G_xi.T + G_u @ odometry.cov_unchecked(ev[1], ev[2], None) @ G_u.T
        elif ev[0] == FRAME and not np.allclose(rel, 0.0):
            expected.append((rel, cov))
            rel, cov = np.zeros(3), np.zeros((3, 3))
    assert len(data.odometry) == len(expected) == data.n_keyframes - 1
    for (r, c), (r_ref, c_ref) in zip(data.odometry, expected, strict=True):
        assert np.allclose(r, r_ref, rtol=0, atol=1e-14) and np.allclose(c, c_ref, rtol=1e-12, atol=1e-18)
        assert np.array_equal(c, c.T)
    rng = np.random.default_rng(2)
    key_poses = rng.normal(0.0, 1.0, (data.n_keyframes, 3))
    key_poses[:, 2] = np.pi - 0.1 * rng.random(data.n_keyframes)      # headings the sample's turn takes past π
    A = rng.normal(0.0, 0.1, (data.n_keyframes, 3, 3))
    key_covs = A @ A.transpose(0, 2, 1)
    poses, covs = solve.samples(data, key_poses, key_covs)
    for n in range(data.sample_t.size):
        i, r = data.sample_key[n], data.sample_rel[n]
        p = key_poses[i]
        c, s = math.cos(p[2]), math.sin(p[2])
        J = np.array([[1.0, 0.0, -s * r[0] - c * r[1]], [0.0, 1.0, c * r[0] - s * r[1]], [0.0, 0.0, 1.0]])
        R = graph.rotation_block(float(p[2]))
        assert np.allclose(poses[n], graph.compose(p, r), rtol=0, atol=1e-14)
        assert np.allclose(covs[n], J @ key_covs[i] @ J.T + R @ data.sample_rel_cov[n] @ R.T, rtol=1e-12, atol=1e-16)
