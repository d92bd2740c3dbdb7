"""EKFSLAM: the efficient block filter against the literal textbook equations, and its guarantees."""

import numpy as np
import pytest

from ekfslam_edu import EKFSLAM, measurement, metrics, motion
from ekfslam_edu.slam import chi2_gate_2dof
from ekfslam_edu.textbook import TextbookEKFSLAM

PARAMS = dict(wheelbase=0.3, k=0.05, k_r=0.02, k_phi=0.05, sigma_r_min=0.01, sigma_phi_min=0.01)


def random_world(seed, n_landmarks=25):
    rng = np.random.default_rng(seed)
    return rng, {100 + i: rng.uniform(-4, 4, 2) for i in range(n_landmarks)}


def drive(filters, seed=0, steps=500, n_landmarks=25, obs_per_step=3, max_range=10.0):
    """Feed identical random predictions and observations to every filter in ``filters``.

    The robot wanders (turns of either sign, sometimes in place, sometimes backwards); observations
    are h(true pose, landmark) + noise, so bearings near ±π and landmarks behind the robot occur.
    Returns the list of per-filter update results.
    """
    rng, world = random_world(seed, n_landmarks)
    truth = np.zeros(3)
    ids = list(world)
    results = [[] for _ in filters]
    for _ in range(steps):
        ds_l, ds_r = rng.normal(0.04, 0.03), rng.normal(0.04, 0.03)
        truth = motion.odometry_step(truth, ds_l, ds_r, PARAMS["wheelbase"])[0]
        noisy_l, noisy_r = ds_l + rng.normal(0, 0.002), ds_r + rng.normal(0, 0.002)
        for f in filters:
            f.predict(noisy_l, noisy_r)
        for mid in rng.choice(ids, size=obs_per_step, replace=False):
            z, _ = measurement.observe(truth, world[mid])
            if z[0] > max_range:
                continue
            r, phi = z[0] + rng.normal(0, 0.01), z[1] + rng.normal(0, 0.01)
            for f, out in zip(filters, results):
                out.append(f.update(int(mid), r, phi))
    return results


def test_efficient_filter_equals_textbook_equations_500_steps_25_landmarks():
    fast, book = EKFSLAM(**PARAMS), TextbookEKFSLAM(**PARAMS)
    fast_res, book_res = drive([fast, book], seed=1, steps=500, n_landmarks=25)
    assert fast.n_landmarks == 25 and len(book.landmark_ids) == 25
    assert fast.landmark_ids == book.landmark_ids
    np.testing.assert_allclose(fast.mean, book.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.cov, book.cov, rtol=0, atol=1e-9)
    # the per-update records agree too
    for a, b in zip(fast_res, book_res):
        assert a.new_landmark == b.new_landmark
        if not a.new_landmark:
            np.testing.assert_allclose(a.innovation, b.innovation, atol=1e-9)
            np.testing.assert_allclose(a.S, b.S, atol=1e-9)
            assert a.nis == pytest.approx(b.nis, rel=1e-7, abs=1e-9)


def test_joseph_form_equals_standard_form():
    std, jos = EKFSLAM(**PARAMS), EKFSLAM(**PARAMS, joseph=True)
    drive([std, jos], seed=2, steps=300, n_landmarks=20)
    np.testing.assert_allclose(jos.mean, std.mean, atol=1e-9)
    np.testing.assert_allclose(jos.cov, std.cov, atol=1e-9)
    assert np.array_equal(jos.cov, jos.cov.T)


@pytest.mark.parametrize("joseph", [False, True])
def test_covariance_stays_symmetric_and_psd_over_a_long_run(joseph):
    f = EKFSLAM(**PARAMS, joseph=joseph)
    drive([f], seed=3, steps=3000, n_landmarks=30, obs_per_step=4)
    P = f.cov
    assert np.array_equal(P, P.T), "Σ must be exactly symmetric"
    eig = np.linalg.eigvalsh(P)
    assert eig.min() > -1e-12 * eig.max(), f"Σ lost positive semi-definiteness: {eig.min():.3g}"
    assert np.all(np.diag(P) > 0)


def test_prediction_touches_only_robot_rows_and_columns():
    f = EKFSLAM(**PARAMS)
    drive([f], seed=4, steps=40, n_landmarks=8)
    before, before_mu = f.cov, f.mean
    f.predict(0.05, 0.08)
    after = f.cov
    assert np.array_equal(after[3:, 3:], before[3:, 3:])       # map block bit-for-bit unchanged
    assert not np.allclose(after[:3, 3:], before[:3, 3:])       # cross-covariance did change
    np.testing.assert_array_equal(f.mean[3:], before_mu[3:])    # landmark means unchanged


def test_augmentation_has_the_full_cross_covariance_eq20():
    f = EKFSLAM(pose=(0.5, -0.2, 0.3), pose_cov=np.diag([0.01, 0.02, 0.003]), **PARAMS)
    f.update(7, 1.5, 0.4)
    f.predict(0.1, 0.12)
    before_mu, before_P = f.mean, f.cov
    r, phi = 2.0, -0.7
    res = f.update(9, r, phi)
    assert res.new_landmark and res.accepted and res.nis is None
    m, G_p, G_z = measurement.inverse_observe(before_mu[:3], r, phi)
    Q = f.noise(r, phi)
    i = f.index(9)
    np.testing.assert_allclose(f.mean[i:i + 2], m, atol=1e-15)
    np.testing.assert_allclose(f.cov[i:i + 2, :i], G_p @ before_P[:3, :i], atol=1e-15)          # Σ_mx
    np.testing.assert_allclose(f.cov[i:i + 2, i:i + 2], G_p @ before_P[:3, :3] @ G_p.T + G_z @ Q @ G_z.T,
                               atol=1e-15)                                                     # Σ_m
    np.testing.assert_array_equal(f.cov[:i, :i], before_P)        # old block untouched
    assert np.abs(f.cov[i:i + 2, 3:5]).max() > 0                  # correlated with the earlier landmark


def test_storage_grows_geometrically_and_gives_the_same_answer():
    small, large = EKFSLAM(**PARAMS, capacity=1), EKFSLAM(**PARAMS, capacity=64)
    drive([small, large], seed=5, steps=200, n_landmarks=40)
    assert small.n_landmarks == 40
    assert small._mu.size == 3 + 2 * 64           # 1 → 2 → 4 … → 64: doubled, not grown per landmark
    np.testing.assert_array_equal(small.mean, large.mean)
    np.testing.assert_array_equal(small.cov, large.cov)


def test_heading_and_innovation_bearing_are_wrapped():
    f = EKFSLAM(pose=(0.0, 0.0, np.pi - 0.01), pose_cov=np.diag([1e-4, 1e-4, 1e-4]), **PARAMS)
    f.update(1, 2.0, 0.0)                          # landmark straight ahead, at about (-2, 0.02)
    f.predict(-0.03, 0.03)                         # turn left across +π
    assert -np.pi < f.pose[2] <= np.pi and f.pose[2] < 0
    # predicted bearing is about +π-ish or -π-ish; feed the equivalent angle on the other side of the cut
    z_hat, _ = measurement.observe(f.pose, f.landmarks[1])
    phi = z_hat[1] + 2 * np.pi * (1 if z_hat[1] < 0 else -1) + 0.005
    res = f.update(1, z_hat[0], phi)
    assert abs(res.innovation[1] - 0.005) < 1e-9, "innovation bearing must be wrapped, not ≈ 2π"
    assert -np.pi < f.pose[2] <= np.pi
    for _ in range(200):                           # spin many turns: heading stays wrapped
        f.predict(-0.1, 0.1)
        assert -np.pi < f.pose[2] <= np.pi


def test_update_record_matches_metrics_nis():
    f = EKFSLAM(pose_cov=np.eye(3) * 1e-3, **PARAMS)
    f.update(3, 1.0, 0.2)
    f.predict(0.05, 0.05)
    res = f.update(3, 0.97, 0.22)
    assert not res.new_landmark and res.accepted
    assert res.nis == pytest.approx(metrics.nis(res.innovation, res.S), rel=1e-12)
    np.testing.assert_allclose(res.innovation, res.z - res.z_hat)
    assert res.S.shape == (2, 2) and np.array_equal(res.S, res.S.T)


def test_gate_rejects_outliers_and_leaves_state_unchanged():
    f = EKFSLAM(pose_cov=np.eye(3) * 1e-3, gate_probability=0.999, **PARAMS)
    f.update(3, 1.0, 0.2)
    f.predict(0.05, 0.05)
    mu, P = f.mean, f.cov
    bad = f.update(3, 4.0, 0.2)                    # 3 m range error
    assert not bad.accepted and bad.nis > chi2_gate_2dof(0.999)
    np.testing.assert_array_equal(f.mean, mu)
    np.testing.assert_array_equal(f.cov, P)
    z_hat, _ = measurement.observe(f.pose, f.landmarks[3])
    good = f.update(3, z_hat[0] + 0.005, z_hat[1])
    assert good.accepted and good.nis < chi2_gate_2dof(0.999)
    assert chi2_gate_2dof(0.95) == pytest.approx(metrics.chi2_ppf(0.95, 2), rel=1e-9)


def test_update_reduces_uncertainty_and_moves_toward_the_measurement():
    f = EKFSLAM(pose_cov=np.diag([0.04, 0.04, 0.01]), **PARAMS)
    f.update(5, 2.0, 0.0)
    f.predict(0.2, 0.2)
    before = f.cov
    z_hat, _ = measurement.observe(f.pose, f.landmarks[5])
    res = f.update(5, z_hat[0] - 0.05, z_hat[1])
    assert np.trace(f.cov) < np.trace(before)
    assert np.all(np.linalg.eigvalsh(before - f.cov) > -1e-12)     # Σ⁺ ⪯ Σ⁻
    z_after, _ = measurement.observe(f.pose, f.landmarks[5])
    assert abs(z_after[0] - (z_hat[0] - 0.05)) < abs(res.innovation[0])


# ------------------------------------------------------------------ bad input: named, state unchanged
def mapped_filter():
    f = EKFSLAM(pose_cov=np.eye(3) * 1e-3, **PARAMS)
    f.update(1, 1.0, 0.3)
    f.update(2, 2.0, -0.5)
    f.predict(0.05, 0.06)
    return f


BAD_CALLS = [
    ("predict", (np.nan, 0.1), {}, ValueError, "ds_l"),
    ("predict", (0.1, np.inf), {}, ValueError, "ds_r"),
    ("predict", ("a", 0.1), {}, TypeError, "ds_l"),
    ("predict", (np.array([0.1, 0.2]), 0.1), {}, ValueError, "ds_l must be a scalar"),
    ("predict", ([0.1, 0.2], 0.1), {}, TypeError, "ds_l must be a real number"),
    ("update", (1.5, 1.0, 0.1), {}, TypeError, "marker_id"),
    ("update", (True, 1.0, 0.1), {}, TypeError, "marker_id"),
    ("update", ("7", 1.0, 0.1), {}, TypeError, "marker_id"),
    ("update", (1, 0.0, 0.1), {}, ValueError, "r must be > 0"),
    ("update", (9, 0.0, 0.1), {}, ValueError, "r must be > 0"),
    ("update", (1, -1.0, 0.1), {}, ValueError, "r must be > 0"),
    ("update", (1, np.nan, 0.1), {}, ValueError, "r must be finite"),
    ("update", (9, 1.0, np.inf), {}, ValueError, "phi must be finite"),
    ("update", (1, 1.0, 0.1), {"Q": np.eye(3)}, ValueError, "Q must have shape"),
    ("update", (1, 1.0, 0.1), {"Q": [[1e-3, 1e-4], [0.0, 1e-3]]}, ValueError, "Q must be symmetric"),
    ("update", (9, 1.0, 0.1), {"Q": [[1e-3, 0.0], [0.0, 0.0]]}, ValueError, "Q must be positive definite"),
    ("update", (1, 1.0, 0.1), {"Q": [[1e-3, 0.0], [0.0, -1e-3]]}, ValueError, "Q must be positive definite"),
    ("update", (1, 1.0, 0.1), {"Q": [[np.nan, 0.0], [0.0, 1.0]]}, ValueError, "Q must be finite"),
]


@pytest.mark.parametrize("method, args, kwargs, exc, match", BAD_CALLS)
def test_bad_call_is_named_and_state_unchanged(method, args, kwargs, exc, match):
    f = mapped_filter()
    mu, P, ids = f.mean, f.cov, f.landmark_ids
    with pytest.raises(exc, match=match):
        getattr(f, method)(*args, **kwargs)
    np.testing.assert_array_equal(f.mean, mu)
    np.testing.assert_array_equal(f.cov, P)
    assert f.landmark_ids == ids


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(wheelbase=-0.3), ValueError, "wheelbase"),
    (dict(wheelbase=0.0), ValueError, "wheelbase"),
    (dict(k=-0.1), ValueError, "k must be >= 0"),
    (dict(k_r=-0.1), ValueError, "k_r"),
    (dict(k_phi=np.nan), ValueError, "k_phi"),
    (dict(sigma_r_min=-1.0), ValueError, "sigma_r_min"),
    (dict(sigma_phi_min="x"), TypeError, "sigma_phi_min"),
    (dict(pose=(0.0, 0.0)), ValueError, "pose must have shape"),
    (dict(pose=(0.0, np.nan, 0.0)), ValueError, "pose must be finite"),
    (dict(pose_cov=np.diag([1.0, -1.0, 1.0])), ValueError, "pose_cov must be positive semi-definite"),
    (dict(pose_cov=[[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), ValueError, "pose_cov must be symmetric"),
    (dict(pose_cov=np.eye(2)), ValueError, "pose_cov must have shape"),
    (dict(gate_probability=1.5), ValueError, "gate_probability"),
    (dict(capacity=0), ValueError, "capacity"),
])
def test_bad_constructor_arguments_are_named(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        EKFSLAM(**{**PARAMS, **kwargs})


def test_degenerate_innovation_covariance_is_a_clear_error():
    # eq. 10 without floors, a perfectly known robot and landmark: S = 0
    f = EKFSLAM(wheelbase=0.3, k=0.0, k_r=0.0, k_phi=0.0)
    f.update(4, 1.0, 0.0)
    mu, P = f.mean, f.cov
    with pytest.raises(ValueError, match="innovation covariance S of marker 4 is not positive definite"):
        f.update(4, 1.0, 0.0)
    np.testing.assert_array_equal(f.mean, mu)
    np.testing.assert_array_equal(f.cov, P)


def test_unknown_marker_lookups_raise_key_error_naming_it():
    f = mapped_filter()
    with pytest.raises(KeyError, match="marker 42"):
        f.index(42)
    with pytest.raises(KeyError, match="marker 42"):
        f.landmark_cov(42)


def test_views_are_copies():
    f = mapped_filter()
    f.mean[:] = 99.0
    f.cov[:] = 99.0
    f.landmarks[1][:] = 99.0
    assert not np.any(f.mean == 99.0) and not np.any(f.cov == 99.0)
