"""Bias states and the consider (Schmidt) filter: Jacobians by finite differences, the efficient filter
against a literal dense one, and that the biases are found (or, considered, left alone)."""

import numpy as np
import pytest

from ekfslam_edu.filter import bias as bias_mod
from ekfslam_edu.filter import build
from ekfslam_edu.filter import linearisation as lin
from ekfslam_edu.filter.bias import BiasBlock
from ekfslam_edu.filter.slam import EKFSLAM
from ekfslam_edu.models.chi2 import chi2_ppf
from ekfslam_edu.models.noise import RangeBearing, WheelSlip
from ekfslam_edu.models import jacobians, measurement, motion
from ekfslam_edu.models.geometry import wrap_angle
from tests.filter.test_slam import PARAMS, drive

PRIOR = (0.05, 0.03, 0.03, 0.02)


def with_bias(prior, linearisation=lin.Standard, consider=False):
    """The filter with PARAMS' noise models, ``linearisation`` and a bias block of std-devs ``prior``."""
    return EKFSLAM.from_models((0.0, 0.0, 0.0), wheelbase=PARAMS["wheelbase"], odometry=WheelSlip(PARAMS["k"]),
                               sensor=RangeBearing.from_mapping(PARAMS), linearisation=linearisation,
                               bias=BiasBlock(prior, consider=consider))


def biased_h(x):
    """``h_b(ξ, m, b)`` on ``x = [ξ, m, b]`` (9 entries)."""
    z = measurement.observe_unchecked(x[:3], x[3:5])[0]
    return bias_mod.bias_jacobian(z, x[5:9])[0]


def test_biased_observation_jacobian_by_finite_differences():
    x = np.array([0.2, -0.1, 0.4, 1.5, 1.2, 0.03, -0.02, 0.01, 0.05])
    z, H_nu = measurement.observe(x[:3], x[3:5])
    _, D, H_b = bias_mod.bias_jacobian(z, x[5:9])
    jacobians.assert_jacobian(biased_h, np.hstack((D @ H_nu, H_b)), x, "[D H_ν, H_b]", angle_outputs=[1])


def test_debias_inverts_the_bias_and_its_jacobian_by_finite_differences():
    b, z = np.array([0.03, -0.02, 0.01, 0.05]), np.array([2.0, 0.4])
    zc, dzc = bias_mod.debias(z, b)
    np.testing.assert_allclose(bias_mod.bias_jacobian(zc, b)[0], z, atol=1e-15)
    jacobians.assert_jacobian(lambda bb: bias_mod.debias(z, bb)[0], dzc, b, "∂z_c/∂b")


class LiteralBiasEKF:
    """EKF-SLAM with the state ``[ξ, b, m…]`` and full matrices: eq. 6-8, 14-15, 17-20 with the bias columns."""

    def __init__(self, wheelbase, k, k_r, k_phi, sigma_r_min, sigma_phi_min, std):
        self.b, self.k, self.noise = wheelbase, k, (k_r, k_phi, sigma_r_min, sigma_phi_min)
        self.nb = len(std)
        self.X = np.zeros(3 + self.nb)
        self.P = np.zeros((3 + self.nb, 3 + self.nb))
        self.P[3:, 3:] = np.diag(np.square(std))
        self.ids = []

    def predict(self, ds_l, ds_r):
        dl, dr = (ds_l * (1 + self.X[7]), ds_r * (1 + self.X[8])) if self.nb == 6 else (ds_l, ds_r)
        new, G_xi, G_u = motion.odometry_step(self.X[:3], dl, dr, self.b)
        n = self.X.size
        G, F = np.eye(n), np.zeros((n, 2))
        G[:3, :3], F[:3] = G_xi, G_u
        if self.nb == 6:
            G[:3, 7:9] = G_u @ np.diag([ds_l, ds_r])
        self.X[:3] = new
        self.P = G @ self.P @ G.T + F @ motion.control_covariance(dl, dr, self.k) @ F.T

    def update(self, mid, r, phi):
        Q = measurement.measurement_noise(r, phi, *self.noise)
        b = self.X[3:7]
        n = self.X.size
        if mid not in self.ids:
            zc, dzc = bias_mod.debias(np.array([r, wrap_angle(phi)]), b)
            m, G_p, G_z = measurement.inverse_observe(self.X[:3], *zc)
            Dinv = np.diag([1 / (1 + b[1]), 1 / (1 + b[3])])
            G = np.zeros((2, n))
            G[:, :3], G[:, 3:7] = G_p, G_z @ dzc
            Qc = G_z @ Dinv @ Q @ Dinv @ G_z.T
            self.P = np.block([[self.P, self.P @ G.T], [G @ self.P, G @ self.P @ G.T + Qc]])
            self.X = np.concatenate((self.X, m))
            self.ids.append(mid)
            return
        i = 3 + self.nb + 2 * self.ids.index(mid)
        z0, H_nu = measurement.observe(self.X[:3], self.X[i:i + 2])
        z_hat, D, H_b = bias_mod.bias_jacobian(z0, b)
        H = np.zeros((2, n))
        H[:, [0, 1, 2, i, i + 1]] = D @ H_nu
        H[:, 3:7] = H_b
        nu = np.array([r, phi]) - z_hat
        nu[1] = wrap_angle(nu[1])
        S = H @ self.P @ H.T + Q
        K = self.P @ H.T @ np.linalg.inv(S)
        self.X = self.X + K @ nu
        self.X[2] = wrap_angle(self.X[2])
        self.P = (np.eye(n) - K @ H) @ self.P


@pytest.mark.parametrize("prior", [PRIOR, PRIOR + (0.02, 0.03)])
def test_bias_filter_equals_the_literal_dense_filter(prior):
    fast, lit = with_bias(prior), LiteralBiasEKF(**PARAMS, std=prior)
    drive([fast, lit], seed=12, steps=300, n_landmarks=12)
    np.testing.assert_allclose(fast.mean, lit.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.cov, lit.P, rtol=0, atol=1e-9)


def biased_world(true_bias, seed=13, steps=1500, n_landmarks=10, wheel_scale=(0.0, 0.0)):
    """Like ``drive``'s world, with the sensor biased by ``true_bias`` and the wheels moving ``(1 + s) Δs``:
    the landmarks and the readings, ``("predict", Δs_l, Δs_r)`` and ``("update", id, r, φ, Q)`` with the
    ``Q`` the noise was drawn with (eq. 10 at the noise-free ``z``)."""
    rng = np.random.default_rng(seed)
    world = {i: rng.uniform(-4, 4, 2) for i in range(n_landmarks)}
    truth, readings = np.zeros(3), []
    for _ in range(steps):
        ds_l, ds_r = rng.normal(0.04, 0.03), rng.normal(0.04, 0.03)
        truth = motion.odometry_step(truth, ds_l * (1 + wheel_scale[0]), ds_r * (1 + wheel_scale[1]),
                                     PARAMS["wheelbase"])[0]
        readings.append(("predict", ds_l + rng.normal(0, 0.05 * abs(ds_l)), ds_r + rng.normal(0, 0.05 * abs(ds_r))))
        for mid in rng.choice(list(world), size=2, replace=False):
            z = bias_mod.bias_jacobian(measurement.observe(truth, world[mid])[0], true_bias)[0]
            Q = measurement.measurement_noise(z[0], z[1], *[PARAMS[k] for k in ("k_r", "k_phi", "sigma_r_min",
                                                                                  "sigma_phi_min")])
            z = z + rng.normal(0, np.sqrt(np.diag(Q)))
            readings.append(("update", int(mid), z[0], z[1], Q))
    return world, readings


def replay(filters, readings, true_Q=False):
    """Feed ``readings`` to every filter; ``true_Q`` hands them the ``Q`` the noise was drawn with, not their
    own eq. 10 at the noisy measurement."""
    for kind, *values in readings:
        for f in filters:
            if kind == "predict":
                f.predict(*values)
            else:
                mid, r, phi, Q = values
                f.update(mid, r, phi, Q=Q if true_Q else None)


def biased_world_drive(filters, true_bias, seed=13, steps=1500, n_landmarks=10, wheel_scale=(0.0, 0.0),
                       true_Q=False):
    """:func:`biased_world` replayed to ``filters``; returns the landmarks."""
    world, readings = biased_world(true_bias, seed, steps, n_landmarks, wheel_scale)
    replay(filters, readings, true_Q)
    return world


SEEDS, TRUE_BIAS = range(13, 21), np.array([0.06, 0.02, 0.03, 0.0])


def map_error(f, world):
    return np.sqrt(np.mean([np.sum((f.landmarks[i] - world[i]) ** 2) for i in world]))


@pytest.fixture(scope="module")
def biased_worlds():
    """Each seed's biased world, its readings and the plain filter's map error on it: drawn and driven once for
    both linearisations."""
    out = {}
    for seed in SEEDS:
        world, readings = biased_world(TRUE_BIAS, seed=seed, steps=200)
        plain = EKFSLAM(**PARAMS)
        replay([plain], readings, true_Q=True)
        out[seed] = world, readings, map_error(plain, world)
    return out


@pytest.mark.parametrize("linearisation", [lin.Standard, lin.RightInvariant])
def test_the_biases_are_estimated_online_and_the_map_improves(linearisation, biased_worlds):
    """Over 8 seeds: the biases' Monte Carlo NEES (4 dof per run) is not above its χ² band, the offsets are
    learnt and the map beats the plain filter's, in the median.

    The filters get the ``Q`` the noise was drawn with. With their own eq. 10 at the noisy measurement, a
    bearing whose noise made ``|φ|`` small gets a small variance and a large weight, so the bearing scale
    comes out low by 3-5 σ on every one of these seeds (bias NEES 10-32): eq. 10's evaluation point, not the
    bias block."""
    nees, sd_ratio, map_ratio = [], [], []
    for seed in SEEDS:
        est, (world, readings, plain_error) = with_bias(PRIOR, linearisation), biased_worlds[seed]
        replay([est], readings, true_Q=True)
        e = np.array(list(est.bias.values())) - TRUE_BIAS
        nees.append(e @ np.linalg.solve(est.bias_cov, e))
        sd_ratio.append(np.sqrt(np.diag(est.bias_cov))[[0, 2]] / np.array(PRIOR)[[0, 2]])
        map_ratio.append(map_error(est, world) / plain_error)
    assert np.mean(nees) < chi2_ppf(0.99, 4 * len(SEEDS)) / len(SEEDS)    # not overconfident
    assert np.all(np.median(sd_ratio, axis=0) < 0.3)                       # the data taught it the offsets
    assert np.median(map_ratio) < 0.7


def test_consider_keeps_the_biases_and_widens_the_innovations():
    con = with_bias(PRIOR, consider=True)
    plain = EKFSLAM(**PARAMS)
    biased_world_drive([con, plain], np.array([0.06, 0.02, 0.03, 0.0]), steps=300)
    assert list(con.bias.values()) == [0.0, 0.0, 0.0, 0.0]
    np.testing.assert_array_equal(con.bias_cov, np.diag(np.square(PRIOR)))
    mid = con.landmark_ids[0]
    S_con, S_plain = con.predicted_observation(mid)[1], plain.predicted_observation(mid)[1]
    assert np.linalg.det(S_con) > np.linalg.det(S_plain)
    assert np.linalg.eigvalsh(con.cov).min() > -1e-12


@pytest.mark.parametrize("mode", ["estimate", "consider"])
@pytest.mark.parametrize("name", ["ekf", "invariant", "fej"])
def test_make_filter_builds_bias_variants_with_the_public_face(name, mode):
    cfg = {k: PARAMS[k] for k in build.NOISE_KEYS}
    spec = build.FilterSpec.from_mapping(dict(cfg, filter=name, bias=mode, bias_prior_std=PRIOR))
    f = build.make_filter(spec, (0, 0, 0), 0.3)
    drive([f], seed=14, steps=50, n_landmarks=8)                # all 8 mapped by then, 150 updates
    assert f.n_landmarks == len(f.landmark_ids) == len(f.landmarks) == 8
    assert f.state_dim == 7 + 16 and f.bias_cov.shape == (4, 4)
    assert all(f.index(m) >= 7 for m in f.landmark_ids)         # the block's own rows 3-6 come first
    assert f.bias_block.consider == (mode == "consider")
    P = f.cov
    assert np.array_equal(P, P.T) and np.linalg.eigvalsh(P).min() > -1e-12
    with pytest.raises(ValueError, match="noise.json: 'bias' needs 'bias_prior_std'"):
        build.FilterSpec.from_mapping(dict(cfg, bias=mode), "noise.json")


def test_the_wheel_scales_are_estimated_online():
    est = with_bias(PRIOR + (0.05, 0.05), lin.RightInvariant)
    biased_world_drive([est], np.zeros(4), steps=1000, wheel_scale=(0.04, -0.03))
    b, sd = np.array(list(est.bias.values())), np.sqrt(np.diag(est.bias_cov))
    assert np.all(np.abs(b[4:] - [0.04, -0.03]) < 3 * sd[4:]) and np.all(sd[4:] < 0.01)


def test_wheel_scale_and_landmark_bias_jacobians_by_finite_differences():
    pose, ds = np.array([0.3, -0.2, 0.8]), np.array([0.012, 0.018])
    step = lambda s: motion.odometry_step(pose, ds[0] * (1 + s[0]), ds[1] * (1 + s[1]), PARAMS["wheelbase"])[0]
    G_u = motion.odometry_step(pose, *ds, PARAMS["wheelbase"])[2]
    jacobians.assert_jacobian(step, G_u * ds, np.zeros(2), "G_s = G_u′ diag(Δs)", angle_outputs=[2])
    b, z = np.array([0.02, 0.01, -0.01, 0.03]), np.array([1.7, -0.4])
    m_of_b = lambda bb: measurement.inverse_observe(pose, *bias_mod.debias(z, bb)[0])[0]
    zc, dzc = bias_mod.debias(z, b)
    G_z = measurement.inverse_observe(pose, *zc)[2]
    jacobians.assert_jacobian(m_of_b, G_z @ dzc, b, "G_b = G_z ∂z_c/∂b")
