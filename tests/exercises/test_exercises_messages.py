"""Issue 20's feedback gaps: each usual mistake gets its own message, and the notebooks' demonstrations
(``show_mistakes``) print the checks' messages without running an answer in the notebook."""

import numpy as np
import pytest

from checking import fails
from ekfslam_edu.exercises import (ExerciseFailed, ch00_introduction, ch01_motion, ch02_prediction, ch03_aruco,
                                   ch04_update, ch05_initialization, ch06_full_slam, ch07_consistency)
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.models.geometry import wrap_angle


@pytest.mark.parametrize("module", [ch01_motion, ch02_prediction, ch03_aruco, ch04_update, ch05_initialization,
                                    ch06_full_slam, ch07_consistency])
def test_show_mistakes_prints_one_message_per_mistake(module, capsys):
    module.show_mistakes()
    out = capsys.readouterr().out
    for what in module.MISTAKES:
        assert f"{what}:\n  " in out, what
    assert "✓" not in out                          # every demonstrated mistake fails its check


def test_the_package_function_itself_is_refused_in_one_line():
    with pytest.raises(ExerciseFailed, match="package's own answer"):
        ch01_motion.check_odometry_step(motion.odometry_step)


# ------------------------------------------------------------------ the warm-up of chapter 00
def kf_step(x, P, u, z, q, r):
    x_pred, P_pred = x + u, P + q
    K = P_pred / (P_pred + r)
    return x_pred + K * (z - x_pred), (1 - K) * P_pred, K


def test_kf_1d_step_accepts_the_filter_and_names_its_slips(capsys):
    assert ch00_introduction.check_kf_1d_step(kf_step)

    def no_q(x, P, u, z, q, r):
        return kf_step(x, P, u, z, 0.0, r)
    fails(ch00_introduction.check_kf_1d_step, no_q, "forgot q")

    def inverted(x, P, u, z, q, r):
        K = r / (P + q + r)
        return x + u + K * (z - x - u), (1 - K) * (P + q), K
    fails(ch00_introduction.check_kf_1d_step, inverted, "upside down")

    def old_innovation(x, P, u, z, q, r):
        K = (P + q) / (P + q + r)
        return x + u + K * (z - x), (1 - K) * (P + q), K
    fails(ch00_introduction.check_kf_1d_step, old_innovation, "z − x⁻")


def test_kalman_1d_beats_odometry_and_sensor_on_the_rail():
    truth, u, z = ch00_introduction.rail_run(q=0.02 ** 2, r=0.05 ** 2)
    x, P, K = ch00_introduction.kalman_1d(u, z, 0.02 ** 2, 0.05 ** 2)
    rms = lambda e: np.sqrt(np.mean(e ** 2))     # noqa: E731
    assert rms(x - truth[1:]) < min(rms(np.cumsum(u) - truth[1:]), rms(z - truth[1:]))
    assert np.all(np.diff(P) >= -1e-15) and abs(P[-1] - P[-2]) < 1e-12 and 0 < K[-1] < 1   # settles from P0 = 0
    xs = [0.0]
    for uk, zk in zip(u, z, strict=True):
        xs.append(kf_step(xs[-1], 0.0 if len(xs) == 1 else P[len(xs) - 2], uk, zk, 0.02 ** 2, 0.05 ** 2)[0])
    np.testing.assert_allclose(xs[1:], x, atol=1e-12)


# ------------------------------------------------------------------ named mistakes
def test_ch01_heading_in_degrees_is_named():
    def degrees(pose, ds_l, ds_r, b):
        p, G_xi, G_u = motion.odometry_step(pose, ds_l, ds_r, b)
        p[2] = np.degrees(p[2])
        return p, G_xi, G_u
    fails(ch01_motion.check_odometry_step, degrees, "degrees")


def test_ch02_transposed_robot_block_is_named():
    def transposed(cov, G_xi, G_u, sigma_u):
        out = cov.copy()
        out[:3, :3] = G_xi.T @ cov[:3, :3] @ G_xi + G_u @ sigma_u @ G_u.T
        out[:3, 3:] = G_xi @ cov[:3, 3:]
        out[3:, :3] = out[:3, 3:].T
        return out
    fails(ch02_prediction.check_predict_covariance, transposed, "G_ξᵀ Σ_ξξ G_ξ")


def test_ch03_floor_on_the_variance_is_named():
    def on_variance(r, phi, k_r, k_phi, s_r, s_phi):
        return np.diag([max((k_r * r) ** 2, s_r), max((k_phi * abs(phi)) ** 2, s_phi)])
    fails(ch03_aruco.check_measurement_noise, on_variance, "variance")


def test_ch04_unwrapped_mean_heading_fails_with_its_message():
    fails(ch04_update.check_update, ch04_update.MISTAKES["the new heading not wrapped"][1], "new mean's heading")


def test_ch05_degrees_and_gain_on_the_right_are_named():
    def in_degrees(pose, r, phi):
        m, G_p, G_z = measurement.inverse_observe(pose, r, phi)
        a = np.radians(pose[2] + phi)
        return np.array([pose[0] + r * np.cos(a), pose[1] + r * np.sin(a)]), G_p, G_z
    fails(ch05_initialization.check_inverse_observe, in_degrees, "radians")
    fails(ch05_initialization.check_large_prior_init, ch05_initialization.MISTAKES[
        "P (I − K H) in the large-prior route"][1], "(I − K H) P")


def test_ch05_large_prior_gaps_fall_like_one_over_the_prior():
    rng = np.random.default_rng(8)
    cov = ch02_prediction.random_state_cov(2, rng) * 0.1
    mean = np.concatenate([[0.2, 0.1, 0.5], rng.uniform(-2, 2, 4)])
    gap, joseph = ch05_initialization.large_prior_gaps(mean, cov, 1.5, 0.3, np.diag([0.05 ** 2, 0.02 ** 2]),
                                                       [1.0, 10.0, 100.0])
    assert gap[0] / gap[2] == pytest.approx(100, rel=0.1) and joseph[0] / joseph[2] == pytest.approx(100, rel=0.1)


def test_ch07_np_mod_heading_is_named():
    def modded(estimate, truth, cov):
        e = np.asarray(estimate) - np.asarray(truth)
        e[2] = np.mod(e[2], 2 * np.pi)
        return float(e @ np.linalg.solve(cov, e))
    fails(ch07_consistency.check_pose_nees, modded, "np.mod")

    def wrapped(estimate, truth, cov):
        e = np.asarray(estimate) - np.asarray(truth)
        e[2] = wrap_angle(e[2])
        return float(e @ np.linalg.solve(cov, e))
    assert ch07_consistency.check_pose_nees(wrapped)


@pytest.mark.parametrize("module", [ch00_introduction, ch01_motion, ch02_prediction, ch03_aruco, ch04_update,
                                    ch05_initialization, ch06_full_slam, ch07_consistency])
def test_last_hints_are_not_a_line_of_code(module):
    for name, ladder in module.HINTS.items():
        last = ladder[-1]
        assert not any(tok in last for tok in ("return float(", "return np.", "out = ", "P = zeros", "nu = z")), name
