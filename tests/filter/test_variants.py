"""The invariant and FEJ variants: against a literal right-invariant EKF, by finite differences, and
by the property each exists for (the unobservable global rotation stays unobservable)."""

import math

import numpy as np
import pytest

from ekfslam_edu import EKFSLAM
from ekfslam_edu.filter import build
from ekfslam_edu.filter import linearisation as lin
from ekfslam_edu.filter.spec import FilterSpec
from ekfslam_edu.models import jacobians, measurement, motion
from ekfslam_edu.models.geometry import wrap_angle
from tests.filter.test_slam import PARAMS, drive

J = np.array([[0.0, -1.0], [1.0, 0.0]])


def variant(linearisation, **options):
    """The filter with PARAMS' noise and ``linearisation`` (a class of filter.linearisation), at the origin."""
    spec = FilterSpec.from_mapping(dict(PARAMS, filter=linearisation.name))
    return build.make_filter(spec, (0.0, 0.0, 0.0), PARAMS["wheelbase"], **options)


def rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def group_exp(xi, X):
    """``exp(ξ) χ`` on SE_{1+N}(2), written literally: rotate every point by ξ_θ, add ``V(ξ_θ) ξ_q``."""
    a = xi[2]
    V = np.eye(2) if abs(a) < 1e-12 else (math.sin(a) * np.eye(2) + (1 - math.cos(a)) * J) / a
    out = np.empty_like(X)
    out[2] = X[2] + a
    for k in [0, *range(3, X.size, 2)]:
        out[k:k + 2] = rot(a) @ X[k:k + 2] + V @ xi[k:k + 2]
    return out


def T_of(X):
    T = np.eye(X.size)
    T[:, 2] += lin.anchor(X)
    return T


class LiteralInvariantEKF:
    """The right-invariant EKF with full matrices in its own error ``ξ`` (``exp(ξ) = χ χ̂⁻¹``), O(n³).

    Prediction: ``P_ξ ← P_ξ + A Σ_u Aᵀ`` with ``A = Ad_χ̂′ [δΔθ; R(−Δθ) ∂d/∂u]`` (the error dynamics
    are the identity); update with ``H_ξ = ∂h(exp(ξ)χ̂)/∂ξ``; mean ``χ̂ ← exp(K ν) χ̂``.
    """

    def __init__(self, wheelbase, k, k_r, k_phi, sigma_r_min, sigma_phi_min):
        self.b, self.k, self.noise = wheelbase, k, (k_r, k_phi, sigma_r_min, sigma_phi_min)
        self.X, self.P, self.ids = np.zeros(3), np.zeros((3, 3)), []

    def predict(self, ds_l, ds_r):
        new, _, G_u = motion.odometry_step(self.X[:3], ds_l, ds_r, self.b)
        n = self.X.size
        A = np.zeros((n, 2))
        # ζ = log(Û⁻¹ U(u + δu)): heading δΔθ, translation R(−Δθ) ∂d/∂u δu, with R(θ) ∂d/∂u = G_u[:2]
        zeta_t = rot(-(new[2] - self.X[2])) @ rot(-self.X[2]) @ G_u[:2]
        zeta_th = G_u[2]
        R_new = rot(new[2])
        A[:2] = R_new @ zeta_t - np.outer(J @ new[:2], zeta_th)          # Ad_χ̂′: R ζ_x − ζ_θ J x
        A[2] = zeta_th
        for k in range(3, n, 2):
            A[k:k + 2] = -np.outer(J @ self.X[k:k + 2], zeta_th)         # landmarks: − ζ_θ J m
        self.X[:3] = new
        self.P = self.P + A @ motion.control_covariance(ds_l, ds_r, self.k) @ A.T

    def update(self, mid, r, phi):
        Q = measurement.measurement_noise(r, phi, *self.noise)
        if mid not in self.ids:
            m, _, G_z = measurement.inverse_observe(self.X[:3], r, phi)
            n = self.X.size
            G = np.zeros((2, n))
            G[:, :2] = np.eye(2)                                          # ξ_m = ξ_p + G_z δz
            self.P = np.block([[self.P, self.P @ G.T], [G @ self.P, G @ self.P @ G.T + G_z @ Q @ G_z.T]])
            self.X = np.concatenate((self.X, m))
            self.ids.append(mid)
            return
        i = 3 + 2 * self.ids.index(mid)
        z_hat, H_nu = measurement.observe(self.X[:3], self.X[i:i + 2])
        H = np.zeros((2, self.X.size))
        H[:, [0, 1, 2, i, i + 1]] = H_nu
        H = H @ T_of(self.X)
        nu = np.array([r, phi]) - z_hat
        nu[1] = wrap_angle(nu[1])
        S = H @ self.P @ H.T + Q
        K = self.P @ H.T @ np.linalg.inv(S)
        self.X = group_exp(K @ nu, self.X)
        self.X[2] = wrap_angle(self.X[2])
        self.P = (np.eye(self.X.size) - K @ H) @ self.P

    @property
    def cov(self):                                    # in the course's coordinates: δ = T ξ
        T = T_of(self.X)
        return T @ self.P @ T.T


def test_invariant_filter_equals_the_literal_right_invariant_ekf():
    fast, lit = variant(lin.RightInvariant), LiteralInvariantEKF(**PARAMS)
    drive([fast, lit], seed=4, steps=300, n_landmarks=15)
    np.testing.assert_allclose(fast.mean, lit.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.cov, lit.cov, rtol=0, atol=1e-9)


def test_invariant_differs_from_the_standard_filter_only_in_the_update():
    ekf, inv = EKFSLAM(**PARAMS), variant(lin.RightInvariant)
    for f in (ekf, inv):
        f.update(1, 2.0, 0.3)                         # augmentation: eq. 17-20 in both
        for _ in range(50):
            f.predict(0.05, 0.07)
    assert np.array_equal(ekf.mean, inv.mean) and np.array_equal(ekf.cov, inv.cov)
    a, b = ekf.update(1, 2.1, 0.2), inv.update(1, 2.1, 0.2)
    np.testing.assert_array_equal(a.S, b.S)
    assert not np.allclose(ekf.cov, inv.cov, atol=1e-9)


def test_anchor_is_the_derivative_of_the_group_exponential():
    X = np.random.default_rng(5).normal(size=9)
    jacobians.assert_jacobian(lambda xi: group_exp(xi, X), T_of(X), np.zeros(9), "T = ∂exp(ξ)χ/∂ξ")
    jacobians.assert_jacobian(lambda d: lin.retract(X, d), np.eye(9), np.zeros(9), "∂retract/∂δ")


def test_retract_is_the_group_exponential_of_the_invariant_error():
    rng = np.random.default_rng(6)
    X, delta = rng.normal(size=7), 0.5 * rng.normal(size=7)
    xi = np.linalg.solve(T_of(X), delta)
    np.testing.assert_allclose(lin.retract(X, delta), group_exp(xi, X), atol=1e-12)


def test_invariant_observation_jacobian_has_no_heading_column():
    X = np.array([0.3, -0.2, 0.7, 2.0, 1.0])
    h = lambda xi: measurement.observe_batch(group_exp(xi, X)[:3], group_exp(xi, X)[None, 3:5])[0:2]
    f = lambda xi: np.concatenate([np.ravel(v) for v in h(xi)])
    H_std = measurement.observe(X[:3], X[3:])[1]
    jacobians.assert_jacobian(f, H_std @ T_of(X), np.zeros(5), "H T", angle_outputs=[1])
    assert np.max(np.abs((H_std @ T_of(X))[:, 2])) < 1e-15


def nullspace(pos, lms):
    N = np.zeros((3 + 2 * len(lms), 3))
    N[:2, :2] = np.eye(2)
    N[:2, 2] = J @ pos
    N[2, 2] = 1.0
    for j, m in enumerate(lms):
        N[3 + 2 * j:5 + 2 * j, :2] = np.eye(2)
        N[3 + 2 * j:5 + 2 * j, 2] = J @ m
    return N


def test_fej_keeps_the_global_rotation_and_translation_unobservable():
    f = variant(lin.FirstEstimates)
    drive([f], seed=8, steps=100, n_landmarks=6)
    fej = f.linearisation
    first = [fej.first_estimates[i] for i in f.landmark_ids]
    p0 = fej.propagated_position
    N0 = nullspace(p0, first)
    for mid in f.landmark_ids:                         # H N = 0 for every landmark
        i = f.index(mid)
        H = np.zeros((2, f.state_dim))
        H[:, [0, 1, 2, i, i + 1]] = fej.jacobian_at_first_estimates(mid)
        np.testing.assert_allclose(H @ N0, 0.0, atol=1e-12)
    new, G, _ = motion.odometry_step(f.pose, 0.04, 0.06, PARAMS["wheelbase"])
    G = fej.motion_jacobian(new, G)
    G_t = np.eye(f.state_dim)
    G_t[:3, :3] = G
    np.testing.assert_allclose(G_t @ N0, nullspace(new[:2], first), atol=1e-12)   # G_t N_k = N_{k+1}
    assert np.max(np.abs(nullspace(f.pose[:2], first) - N0)) > 1e-4   # FEJ's points are not the newest ones


def test_fej_jacobians_are_the_model_jacobians_at_the_first_estimates():
    f = variant(lin.FirstEstimates)
    drive([f], seed=9, steps=30, n_landmarks=4)
    mid = f.landmark_ids[0]
    fej = f.linearisation
    x0 = np.concatenate((fej.propagated_position, [0.0], fej.first_estimates[mid]))
    g = lambda x: measurement.observe_unchecked(x[:3], x[3:])[0]
    jacobians.assert_jacobian(g, fej.jacobian_at_first_estimates(mid), x0, "FEJ H_ν", angle_outputs=[1])


@pytest.mark.slow      # 3000 steps of 4 observations: the long run is what lets round-off pile up
@pytest.mark.parametrize("name", ["invariant", "fej"])
def test_variant_covariance_stays_symmetric_psd_over_a_long_run(name):
    f = variant(lin.BY_NAME[name])
    drive([f], seed=10, steps=3000, n_landmarks=30, obs_per_step=4)
    P = f.cov
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > -1e-12


@pytest.mark.parametrize("name", ["invariant", "fej"])
def test_variant_keeps_the_public_face(name):
    f = variant(lin.BY_NAME[name])
    drive([f], seed=11, steps=40, n_landmarks=5)
    mid = f.landmark_ids[0]
    z_hat, S = f.predicted_observation(mid)
    res = f.update(mid, float(z_hat[0]), float(z_hat[1]))
    np.testing.assert_allclose(res.S, S, atol=1e-12)
    f.remove_landmark(mid)
    assert mid not in f.landmark_ids and f.state_dim == 3 + 2 * f.n_landmarks
    f.update(mid, 1.0, 0.1)                           # re-added as a new landmark
    assert f.landmark_ids[-1] == mid


def test_make_filter_picks_the_linearisation_by_the_spec():
    cfg = {k: PARAMS[k] for k in build.NOISE_KEYS}
    for name, cls in (("ekf", lin.Standard), ("invariant", lin.RightInvariant), ("fej", lin.FirstEstimates)):
        f = build.make_filter(FilterSpec.from_mapping(dict(cfg, filter=name)), (0, 0, 0), 0.3)
        assert type(f) is EKFSLAM and type(f.linearisation) is cls
    with pytest.raises(ValueError, match="robot.json: 'filter' must be one of"):
        FilterSpec.from_mapping(dict(cfg, filter="ukf"), "robot.json")


def test_the_standard_spec_is_the_learners_filter_bit_for_bit():
    spec = FilterSpec.from_mapping({k: PARAMS[k] for k in build.NOISE_KEYS})
    built, learner = build.make_filter(spec, (0, 0, 0), PARAMS["wheelbase"]), EKFSLAM(**PARAMS)
    drive([built, learner], seed=3, steps=200, n_landmarks=8)
    assert np.array_equal(built.mean, learner.mean) and np.array_equal(built.cov, learner.cov)
