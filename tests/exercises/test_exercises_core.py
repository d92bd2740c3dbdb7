"""The notebook checks of chapters 01, 02, 04, 05 pass the package's own functions and catch typical mistakes."""

import numpy as np
import pytest

from checking import fails
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.filter import textbook
from ekfslam_edu.exercises import ExerciseFailed
from ekfslam_edu.course import mapping_study
from ekfslam_edu.exercises import ch01_motion, ch02_prediction, ch04_update, ch05_initialization
from ekfslam_edu.models.geometry import wrap_angle



def mine(func):
    """``func`` wrapped as a learner's own function (the checks refuse the package's answers themselves)."""
    def learner(*args):
        return func(*args)
    learner.__name__ = f"my_{getattr(func, '__name__', 'function')}"
    return learner

# ------------------------------------------------------------------ chapter 01
def test_ch01_passes_package(capsys):
    ch01_motion.check_odometry_step(mine(motion.odometry_step))
    ch01_motion.check_wheel_displacements(mine(motion.wheel_displacements))
    assert capsys.readouterr().out.count("✓") == 2


def test_ch01_swapped_G_u_columns():
    def learner(pose, ds_l, ds_r, b):
        p, Gx, Gu = motion.odometry_step(pose, ds_l, ds_r, b)
        return p, Gx, Gu[:, ::-1]
    fails(ch01_motion.check_odometry_step, learner, "G_u", "columns are swapped")


def test_ch01_transposed_G_xi():
    def learner(pose, ds_l, ds_r, b):
        p, Gx, Gu = motion.odometry_step(pose, ds_l, ds_r, b)
        return p, Gx.T, Gu
    fails(ch01_motion.check_odometry_step, learner, "G_xi", "transposed")


def test_ch01_unwrapped_heading_and_wrong_chord():
    def unwrapped(pose, ds_l, ds_r, b):
        p, Gx, Gu = motion.odometry_step(pose, ds_l, ds_r, b)
        p[2] = pose[2] + (ds_r - ds_l) / b
        return p, Gx, Gu
    fails(ch01_motion.check_odometry_step, unwrapped, "modulo 2π", "wrap_angle")

    def along_theta(pose, ds_l, ds_r, b):
        x, y, th = pose
        ds, dth = (ds_r + ds_l) / 2, (ds_r - ds_l) / b
        _, Gx, Gu = motion.odometry_step(pose, ds_l, ds_r, b)
        return np.array([x + ds * np.cos(th), y + ds * np.sin(th), wrap_angle(th + dth)]), Gx, Gu
    fails(ch01_motion.check_odometry_step, along_theta, "θ + Δθ/2")


def test_ch01_bad_return_and_crash_are_reported():
    fails(ch01_motion.check_odometry_step, lambda *a: motion.odometry_step(*a)[0], "must return a tuple")
    fails(ch01_motion.check_odometry_step, lambda *a: 1 / 0, "ZeroDivisionError")
    fails(ch01_motion.check_wheel_displacements, lambda el, er, kl, kr: (kr * el, kl * er), "own factor")


# ------------------------------------------------------------------ chapter 02
def block_prediction(cov, G_xi, G_u, sigma_u):
    out = cov.copy()
    out[:3, :3] = G_xi @ cov[:3, :3] @ G_xi.T + G_u @ sigma_u @ G_u.T
    out[:3, 3:] = G_xi @ cov[:3, 3:]
    out[3:, :3] = out[:3, 3:].T
    return out


def test_ch02_passes_the_block_form_only(capsys):
    ch02_prediction.check_predict_covariance(block_prediction)
    assert capsys.readouterr().out.count("✓") == 1
    fails(ch02_prediction.check_predict_covariance, mine(ch02_prediction.full_matrix_prediction),
          "multiplies the whole")


def test_ch02_full_matrix_helper_matches_textbook_filter():
    rng = np.random.default_rng(0)
    f = textbook.TextbookEKFSLAM.from_state([0.1, 0.2, 0.3, 1.0, 1.0, 2.0, -1.0],
                                            ch02_prediction.random_state_cov(2, rng), [1, 2],
                                            wheelbase=0.3, k=0.1, k_r=0.01, k_phi=0.01)
    cov0, pose0 = f.cov.copy(), f.pose
    f.predict(0.1, 0.13)
    _, G_xi, G_u = motion.odometry_step(pose0, 0.1, 0.13, 0.3)
    expected = ch02_prediction.full_matrix_prediction(cov0, G_xi, G_u, motion.control_covariance(0.1, 0.13, 0.1))
    np.testing.assert_allclose(f.cov, expected, atol=1e-14)


def test_ch02_forgotten_cross_covariance():
    def learner(cov, G_xi, G_u, sigma_u):
        out = cov.copy()
        out[:3, :3] = G_xi @ cov[:3, :3] @ G_xi.T + G_u @ sigma_u @ G_u.T
        return out
    fails(ch02_prediction.check_predict_covariance, learner, "cross-covariance", "G_ξ Σ_ξm")


def test_ch02_one_sided_and_transposed_and_noise_free():
    def one_sided(cov, G_xi, G_u, sigma_u):
        out = block_prediction(cov, G_xi, G_u, sigma_u)
        out[3:, :3] = cov[3:, :3]
        return out
    fails(ch02_prediction.check_predict_covariance, one_sided, "not symmetric")

    def transposed(cov, G_xi, G_u, sigma_u):
        return block_prediction(cov, G_xi.T, G_u, sigma_u)
    with pytest.raises(ExerciseFailed):
        ch02_prediction.check_predict_covariance(transposed)

    def noise_free(cov, G_xi, G_u, sigma_u):
        return block_prediction(cov, G_xi, G_u, 0 * sigma_u)
    fails(ch02_prediction.check_predict_covariance, noise_free, "G_u′ Σ_u G_u′ᵀ")
    fails(ch02_prediction.check_predict_covariance, lambda c, *a: block_prediction(c, *a)[:3, :3], "robot block")
    fails(ch02_prediction.check_predict_covariance, lambda *a: None, "returned None")


# ------------------------------------------------------------------ chapter 04
def test_ch04_passes_package(capsys):
    ch04_update.check_observe(mine(measurement.observe))

    def ekf_update(mean, cov, index, z, Q):
        z_hat, H_nu = measurement.observe(mean[:3], mean[index:index + 2])
        H = H_nu @ textbook.projection_F_i(mean.size, index)
        S = H @ cov @ H.T + Q
        K = cov @ H.T @ np.linalg.inv(S)
        nu = z - z_hat
        nu[1] = wrap_angle(nu[1])
        mean = mean + K @ nu
        mean[2] = wrap_angle(mean[2])
        return mean, (np.eye(mean.size) - K @ H) @ cov

    ch04_update.check_update(ekf_update)
    assert capsys.readouterr().out.count("✓") == 2


def test_ch04_transposed_H_and_unwrapped_bearing():
    fails(ch04_update.check_observe, lambda p, m: (measurement.observe(p, m)[0], measurement.observe(p, m)[1].T),
          "H_nu", "transposed")

    def unwrapped(pose, lm):
        z, H = measurement.observe(pose, lm)
        d = lm - pose[:2]
        return np.array([z[0], np.arctan2(d[1], d[0]) - pose[2]]), H
    fails(ch04_update.check_observe, unwrapped, "modulo 2π")

    def wrong_theta(pose, lm):
        z, H = measurement.observe(pose, lm)
        H = H.copy()
        H[1, 2] = 1.0
        return z, H
    fails(ch04_update.check_observe, wrong_theta, "∂φ/∂θ = −1")


def test_ch04_unwrapped_innovation_is_caught():
    def learner(mean, cov, index, z, Q):
        z_hat, H_nu = measurement.observe(mean[:3], mean[index:index + 2])
        H = H_nu @ textbook.projection_F_i(mean.size, index)
        K = cov @ H.T @ np.linalg.inv(H @ cov @ H.T + Q)
        mean = mean + K @ (z - z_hat)            # no wrap
        mean[2] = wrap_angle(mean[2])
        return mean, (np.eye(mean.size) - K @ H) @ cov
    fails(ch04_update.check_update, learner, "not wrapped", "2π")


def test_ch04_missing_Q_is_caught():
    def learner(mean, cov, index, z, Q):
        z_hat, H_nu = measurement.observe(mean[:3], mean[index:index + 2])
        H = H_nu @ textbook.projection_F_i(mean.size, index)
        K = cov @ H.T @ np.linalg.inv(H @ cov @ H.T)
        nu = z - z_hat
        nu[1] = wrap_angle(nu[1])
        mean = mean + K @ nu
        mean[2] = wrap_angle(mean[2])
        return mean, (np.eye(mean.size) - K @ H) @ cov
    fails(ch04_update.check_update, learner, "Q is missing")


def test_ch04_update_with_dphi_dtheta_plus_one_is_named():
    """An update whose own H has ∂φ/∂θ = +1 used to get only "largest difference X at index Y"."""
    def learner(mean, cov, index, z, Q):
        z_hat, H_nu = measurement.observe(mean[:3], mean[index:index + 2])
        H = H_nu @ textbook.projection_F_i(mean.size, index)
        H[1, 2] = 1.0                            # the slip: φ̂ = atan2(δ_y, δ_x) − θ has ∂φ/∂θ = −1
        K = cov @ H.T @ np.linalg.inv(H @ cov @ H.T + Q)
        nu = z - z_hat
        nu[1] = wrap_angle(nu[1])
        mean = mean + K @ nu
        mean[2] = wrap_angle(mean[2])
        return mean, (np.eye(mean.size) - K @ H) @ cov
    msg = fails(ch04_update.check_update, learner, "the updated mean", "∂φ/∂θ = +1", "∂φ/∂θ = −1")
    assert "largest difference" not in msg, msg


# ------------------------------------------------------------------ chapter 05
def augment_correct(mean, cov, r, phi, Q):
    m, G_p, G_z = measurement.inverse_observe(mean[:3], r, phi)
    n = mean.size
    cross = G_p @ cov[:3, :]
    out = np.zeros((n + 2, n + 2))
    out[:n, :n] = cov
    out[n:, :n] = cross
    out[:n, n:] = cross.T
    out[n:, n:] = G_p @ cov[:3, :3] @ G_p.T + G_z @ Q @ G_z.T
    return np.concatenate([mean, m]), out


def test_ch05_passes_package(capsys):
    ch05_initialization.check_inverse_observe(mine(measurement.inverse_observe))
    ch05_initialization.check_augment(augment_correct)
    assert capsys.readouterr().out.count("✓") == 2


def test_ch05_inverse_observe_mistakes():
    def absolute_bearing(pose, r, phi):
        _, Gp, Gz = measurement.inverse_observe(pose, r, phi)
        return np.array([pose[0] + r * np.cos(phi), pose[1] + r * np.sin(phi)]), Gp, Gz
    fails(ch05_initialization.check_inverse_observe, absolute_bearing, "θ + φ")

    def swapped_Gz(pose, r, phi):
        m, Gp, Gz = measurement.inverse_observe(pose, r, phi)
        return m, Gp, Gz[:, ::-1]
    fails(ch05_initialization.check_inverse_observe, swapped_Gz, "G_z", "swapped")


def test_ch05_zero_cross_covariance_is_caught():
    def learner(mean, cov, r, phi, Q):
        new_mean, out = augment_correct(mean, cov, r, phi, Q)
        n = mean.size
        out[n:, :n] = 0.0
        out[:n, n:] = 0.0
        return new_mean, out
    fails(ch05_initialization.check_augment, learner, "no cross-covariance", "G_p Σ_ξ,·")


def test_ch05_robot_only_cross_and_missing_terms_are_caught():
    def robot_only(mean, cov, r, phi, Q):
        new_mean, out = augment_correct(mean, cov, r, phi, Q)
        n = mean.size
        out[n:, 3:n] = 0.0
        out[3:n, n:] = 0.0
        return new_mean, out
    fails(ch05_initialization.check_augment, robot_only, "robot columns")

    def no_pose(mean, cov, r, phi, Q):
        new_mean, out = augment_correct(mean, cov, r, phi, Q)
        _, G_p, G_z = measurement.inverse_observe(mean[:3], r, phi)
        out[-2:, -2:] = G_z @ Q @ G_z.T
        return new_mean, out
    fails(ch05_initialization.check_augment, no_pose, "G_p Σ_ξ G_pᵀ")


def test_ch05_variant_filter_zeroes_only_the_new_cross_covariance():
    def run(cls):
        f = cls(pose=(0, 0, 0), pose_cov=np.eye(3) * 0.01, wheelbase=0.3, k=0.1, k_r=0.0, k_phi=0.0,
                sigma_r_min=0.03, sigma_phi_min=0.02)
        f.update(1, 1.0, 0.2)
        f.predict(0.1, 0.12)
        f.update(2, 1.5, -0.3)
        return f
    good, bad = run(mapping_study.EKFSLAM), run(mapping_study.NoCrossCovarianceEKFSLAM)
    i = bad.index(2)
    assert np.all(bad.cov[i:i + 2, :i] == 0.0) and np.all(bad.cov[:3, 3:5] == 0.0)
    assert np.all(np.abs(good.cov[i:i + 2, :3]) > 0)
    # only the cross terms differ: the diagonal blocks and the means are those of the correct filter
    np.testing.assert_allclose(bad.mean, good.mean)
    for sl in (slice(0, 3), slice(3, 5), slice(5, 7)):
        np.testing.assert_allclose(bad.cov[sl, sl], good.cov[sl, sl])


def test_ch05_experiment_shows_an_overconfident_map():
    res = mapping_study.mapping_experiment(runs=3, steps=200)
    good = res["correct"]["landmark_nees"].mean()
    bad = res["no cross-covariance"]["landmark_nees"].mean()
    assert good < 4.0            # a consistent 2-dof NEES averages 2
    assert bad > 3 * good


def test_ch05_experiment_runs_both_filters_on_the_world_simulate_mapping_drives():
    """One world per run feeds both filters: each run is exactly simulate_mapping's for that filter and seed,
    and simulate_mapping's truth and observations are the seeded loop of eq. 1 and eq. 11 (the original,
    one filter call after each draw)."""
    from ekfslam_edu.models import measurement
    from ekfslam_edu.models.geometry import wrap_angle
    res = mapping_study.mapping_experiment(runs=2, seed=7, steps=90)
    for name, cls in (("correct", mapping_study.EKFSLAM),
                      ("no cross-covariance", mapping_study.NoCrossCovarianceEKFSLAM)):
        for i in range(2):
            one = mapping_study.simulate_mapping(cls, seed=7 + i, steps=90)
            np.testing.assert_array_equal(res[name]["pose_nees"][i], one["pose_nees"])
            np.testing.assert_array_equal(res[name]["landmark_nees"][i],
                                          [one["landmark_nees"][j] for j in sorted(one["landmark_nees"])])

    class Recorder(mapping_study.EKFSLAM):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.calls = []

        def predict(self, ds_l, ds_r, dt=None):
            self.calls.append(("predict", ds_l, ds_r))
            super().predict(ds_l, ds_r)

        def update(self, marker_id, r, phi, Q=None):
            self.calls.append(("update", marker_id, r, phi))
            return super().update(marker_id, r, phi, Q)

    got = mapping_study.simulate_mapping(Recorder, seed=3, steps=60)
    landmarks = mapping_study.room_landmarks()
    rng, true, b, k = np.random.default_rng(3), np.array([0.0, -2.0, 0.0]), 0.3, 0.08
    cmd_r, cmd_l = 0.05 + np.pi / 100 * b / 2, 0.05 - np.pi / 100 * b / 2
    truth, calls = [true], []
    for step in range(60):
        ds_r, ds_l = cmd_r * (1 + k * rng.standard_normal()), cmd_l * (1 + k * rng.standard_normal())
        true = motion.odometry_step(true, ds_l, ds_r, b)[0]
        calls.append(("predict", cmd_l, cmd_r))
        if step % 3 == 0:
            for mid, m in landmarks.items():
                z, _ = measurement.observe(true, m)
                if 0.2 < z[0] < 1.8 and abs(z[1]) < np.pi / 3:
                    calls.append(("update", mid, z[0] + 0.03 * rng.standard_normal(),
                                  wrap_angle(z[1] + 0.02 * rng.standard_normal())))
        truth.append(true)
    np.testing.assert_array_equal(got["truth"], truth)
    assert sum(c[0] == "update" for c in calls) > 10
    assert got["filter"].calls == calls


# ------------------------------------------------------------------ issue 13: specific mistakes, stubs, earlier exercises
def test_ch01_G_u_lever_arm_and_G_xi_at_theta():
    def lever_arm_doubled(pose, ds_l, ds_r, b):
        p, Gx, Gu = motion.odometry_step(pose, ds_l, ds_r, b)
        a = pose[2] + 0.5 * (ds_r - ds_l) / b
        h = 0.5 * (ds_l + ds_r) / b                    # Δs/b where eq. 4 has Δs/(2b)
        Gu = Gu.copy()
        for j in range(2):
            sign = np.sign(Gu[2, j])
            Gu[0, j] = 0.5 * np.cos(a) - sign * h * np.sin(a)
            Gu[1, j] = 0.5 * np.sin(a) + sign * h * np.cos(a)
        return p, Gx, Gu
    fails(ch01_motion.check_odometry_step, lever_arm_doubled, "G_u", "Δs/(2b), not Δs/b")

    def G_xi_at_theta(pose, ds_l, ds_r, b):
        p, Gx, Gu = motion.odometry_step(pose, ds_l, ds_r, b)
        ds = 0.5 * (ds_l + ds_r)
        Gx = Gx.copy()
        Gx[:2, 2] = [-ds * np.sin(pose[2]), ds * np.cos(pose[2])]
        return p, Gx, Gu
    fails(ch01_motion.check_odometry_step, G_xi_at_theta, "G_xi", "θ column uses θ", "θ + Δθ/2")


def test_ch04_swapped_atan2_and_bearing_row_over_sqrt_q():
    def swapped_atan2(pose, lm):
        z, H = measurement.observe(pose, lm)
        d = lm - pose[:2]
        return np.array([z[0], wrap_angle(np.arctan2(d[0], d[1]) - pose[2])]), H
    fails(ch04_update.check_observe, swapped_atan2, "z_hat", "atan2 arguments are swapped")

    def bearing_over_sqrt_q(pose, lm):
        z, H = measurement.observe(pose, lm)
        H = H.copy()
        H[1] *= z[0]                                   # (…)/q → (…)/√q
        return z, H
    fails(ch04_update.check_observe, bearing_over_sqrt_q, "H_nu", "bearing row is divided by √q")


def _update_with(observe, gain_right=False):
    def ekf_update(mean, cov, index, z, Q):
        z_hat, H_nu = observe(mean[:3], mean[index:index + 2])
        H = H_nu @ textbook.projection_F_i(mean.size, index)
        K = cov @ H.T @ np.linalg.inv(H @ cov @ H.T + Q)
        nu = z - z_hat
        nu[1] = wrap_angle(nu[1])
        mean = mean + K @ nu
        mean[2] = wrap_angle(mean[2])
        I_KH = np.eye(mean.size) - K @ H
        return mean, (cov @ I_KH if gain_right else I_KH @ cov)
    return ekf_update


def test_ch04_covariance_multiplied_from_the_wrong_side():
    fails(ch04_update.check_update, _update_with(measurement.observe, gain_right=True), "Σ (I − K H)",
          "(I − K H) Σ")


def transposed_observe(pose, lm):
    z, H = measurement.observe(pose, lm)
    return z, H.T


def stub_observe(pose, lm):
    raise NotImplementedError("your code here")


def test_ch04_update_names_the_earlier_exercise_that_is_wrong(capsys):
    fails(ch04_update.check_observe, transposed_observe, "transposed")
    msg = fails(ch04_update.check_update, _update_with(transposed_observe), "calls observe (transposed_observe)",
                "failed its own check ('observe')", "fix that one first")
    assert len(msg) < 600, msg                        # the arguments are described, not printed


def test_unsolved_exercise_reports_and_returns_false(capsys):
    assert not ch04_update.check_observe(stub_observe)
    out = capsys.readouterr().out
    assert out.startswith("not solved yet — stub_observe still raises NotImplementedError"), out
    assert "ch04_update.hint('observe')" in out
    # an update built on the unsolved observe: still not solved, and it says which function is the stub
    assert not ch04_update.check_update(_update_with(stub_observe))
    out = capsys.readouterr().out
    assert "ekf_update calls stub_observe, which is still a stub" in out, out
    assert ch04_update.check_observe(mine(measurement.observe))


def test_crash_report_is_short_and_names_the_learner_line():
    def crashes(mean, cov, index, z, Q):
        return mean @ np.ones((mean.size + 1, 2)), cov      # shapes do not match
    msg = fails(ch04_update.check_update, crashes, "raised ValueError", "array(", "line", "mean @ np.ones")
    assert len(msg) < 500 and "\n" not in msg, msg


def test_failure_renders_in_a_few_lines_for_ipython():
    with pytest.raises(ExerciseFailed) as info:
        ch04_update.check_observe(transposed_observe)
    lines = info.value._render_traceback_()
    assert len(lines) == 2 and lines[0].startswith("ExerciseFailed: H_nu"), lines
    assert "ch04_update.hint('observe')" in lines[1]


def test_ch05_G_z_without_r_and_asymmetric_cross_covariance():
    def G_z_without_r(pose, r, phi):
        m, Gp, Gz = measurement.inverse_observe(pose, r, phi)
        return m, Gp, np.column_stack([Gz[:, 0], Gz[:, 1] / r])
    fails(ch05_initialization.check_inverse_observe, G_z_without_r, "G_z", "misses the factor r")

    def rows_only(mean, cov, r, phi, Q):
        new_mean, out = augment_correct(mean, cov, r, phi, Q)
        out[:mean.size, mean.size:] = 0.0
        return new_mean, out
    fails(ch05_initialization.check_augment, rows_only, "new rows but not in the new columns", "Σ_xm = Σ_mxᵀ")

    def half_transposed(mean, cov, r, phi, Q):               # the upper side written with a different block
        new_mean, out = augment_correct(mean, cov, r, phi, Q)
        n = mean.size
        out[:n, n:] = out[:n, n:] * 1.5
        return new_mean, out
    fails(ch05_initialization.check_augment, half_transposed, "not symmetric", "differs from its mirror")


def _large_prior_init(mean, cov, r, phi, Q, prior_var, update=True, joseph=False):
    """Table 10.1's route written out independently: a large prior, then one EKF update with the same z."""
    m, _, _ = measurement.inverse_observe(mean[:3], r, phi)
    n = mean.size
    mu = np.concatenate([mean, m])
    P = np.zeros((n + 2, n + 2))
    P[:n, :n], P[n:, n:] = cov, prior_var * np.eye(2)
    if not update:
        return mu, P
    z_hat, H_nu = measurement.observe(mu[:3], mu[n:])
    H = H_nu @ textbook.projection_F_i(n + 2, n)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + Q)
    A = np.eye(n + 2) - K @ H
    return mu, (A @ P @ A.T + K @ Q @ K.T) if joseph else A @ P


def test_ch05_large_prior_init_passes_and_catches_the_prior_alone(capsys):
    assert ch05_initialization.check_large_prior_init(_large_prior_init)
    assert "✓" in capsys.readouterr().out
    fails(ch05_initialization.check_large_prior_init,
          lambda *a: _large_prior_init(*a, update=False), "prior before the update")
    fails(ch05_initialization.check_large_prior_init,
          lambda mean, cov, r, phi, Q, prior_var: augment_correct(mean, cov, r, phi, Q), "direct augmentation")


def test_ch05_large_prior_route_tends_to_direct_augmentation():
    rng = np.random.default_rng(3)
    cov = ch02_prediction.random_state_cov(2, rng) * 0.1
    mean = np.concatenate([[0.3, -0.2, 1.0], rng.uniform(-2, 2, 4)])
    Q = np.diag([0.04 ** 2, 0.02 ** 2])
    _, direct = augment_correct(mean, cov, 1.2, -0.4, Q)
    gaps = [np.abs(_large_prior_init(mean, cov, 1.2, -0.4, Q, lam, joseph=True)[1] - direct).max()
            for lam in (1e2, 1e4, 1e6)]
    assert gaps[0] > 1e-7 and gaps[1] < gaps[0] / 50 and gaps[2] < gaps[1] / 50
