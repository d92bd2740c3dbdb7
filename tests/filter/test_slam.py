"""EKFSLAM: the efficient block filter against the literal textbook equations, and its guarantees."""

import ast
import inspect

import numpy as np
import pytest
import scipy.stats

from ekfslam_edu import EKFSLAM
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.evaluation import metrics
from ekfslam_edu.filter import textbook
from ekfslam_edu.filter.slam import chi2_gate_2dof
from ekfslam_edu.filter.textbook import TextbookEKFSLAM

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
            for f, out in zip(filters, results, strict=True):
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
    for a, b in zip(fast_res, book_res, strict=True):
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


@pytest.mark.slow      # 3000 steps of 4 observations: the long run is what lets round-off pile up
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
    for p in (0.5, 0.9, 0.95, 0.999, 1 - 1e-9):     # the closed form −2 ln(1 − p) is SciPy's χ²(2) quantile
        assert chi2_gate_2dof(p) == pytest.approx(scipy.stats.chi2.ppf(p, 2), rel=1e-12)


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


# ------------------------------------------------------------------ issue 9: never commit a non-finite state
def assert_unchanged(f, mu, P, ids):
    assert f.mean.tobytes() == mu.tobytes() and f.cov.tobytes() == P.tobytes(), "state changed"
    assert f.landmark_ids == ids


@pytest.mark.parametrize("params, call, match", [
    ({}, lambda f: f.predict(1e100, 1e100), "ds_l"),                       # Σ_u and G_u overflow
    ({"k": 1e200}, lambda f: f.predict(0.05, 0.06), "k=1e"),                # (kΔs)² overflows
    ({"wheelbase": 1e-320}, lambda f: f.predict(0.05, 0.06), "wheelbase"),  # Δθ = Δs/b is inf
    ({"k_r": 1e200}, lambda f: f.update(1, 1.0, 0.3), "k_r"),               # Q of a re-observation overflows
    ({"k_r": 1e200}, lambda f: f.update(9, 1.0, 0.3), "k_r"),               # … and of a new landmark
    ({}, lambda f: f.update(1, 1.0, 1e300), "phi"),                         # a bearing with no digits left
    ({}, lambda f: f.update(9, 1e300, 0.1), "r=1e"),                        # the new landmark overflows
])
@pytest.mark.parametrize("cls", [EKFSLAM, TextbookEKFSLAM])
def test_overflowing_input_is_named_and_state_bit_identical(cls, params, call, match):
    f = cls(pose_cov=np.eye(3) * 1e-3, **PARAMS)
    f.update(1, 1.0, 0.3)
    f.predict(0.05, 0.06)
    for name, value in params.items():        # the extreme constant, on a filter that already has a map
        setattr(f, name, value)
    mu, P, ids = f.mean, f.cov, f.landmark_ids
    with pytest.raises(ValueError, match=match):
        call(f)
    assert_unchanged(f, mu, P, ids)


@pytest.mark.parametrize("params", [{"k": 1e200}, {"wheelbase": 1e-320}, {"k_r": 1e200}])
def test_extreme_but_finite_constants_are_accepted_and_fail_named_on_use(params):
    f = EKFSLAM(**{**PARAMS, **params})                        # finite and positive: a valid constructor call
    with pytest.raises(ValueError, match=next(iter(params))):
        f.predict(0.05, 0.06) if "k_r" not in params else f.update(1, 1.0, 0.3)
    assert f.state_dim == 3 and np.array_equal(f.pose, np.zeros(3))


@pytest.mark.parametrize("cls", [EKFSLAM, TextbookEKFSLAM])
def test_huge_initial_covariance_is_rejected_not_stored_as_inf(cls):
    with pytest.raises(ValueError, match="pose_cov"):
        cls(pose_cov=1.7e308 * np.eye(3), **PARAMS)


@pytest.mark.parametrize("kwargs, match", [
    (dict(pose=("0", 0.0, 0.0)), "pose"),
    (dict(pose=(True, 0.0, 0.0)), "pose"),
    (dict(pose=(0.0, 0.0, 1j)), "pose"),
    (dict(pose=np.array([0.0, 0.0, 1j])), "pose"),
    (dict(pose_cov=[[1e-3, 0, 0], [0, 1e-3, 0], [0, 0, True]]), "pose_cov"),
    (dict(pose_cov=np.eye(3).astype(str)), "pose_cov"),
    (dict(joseph="no"), "joseph"),
    (dict(joseph=1), "joseph"),
    (dict(k=1 + 0j), "k"),
])
def test_non_numeric_contents_and_non_bool_flags_are_type_errors(kwargs, match):
    with pytest.raises(TypeError, match=match):
        EKFSLAM(**{**PARAMS, **kwargs})


@pytest.mark.parametrize("Q", [[[1e-3, 0], [0, True]], [[1e-3, 0], [0, "1e-3"]], np.eye(2) * (1e-3 + 0j)])
def test_non_numeric_Q_is_a_type_error_and_state_unchanged(Q):
    f = mapped_filter()
    mu, P, ids = f.mean, f.cov, f.landmark_ids
    with pytest.raises(TypeError, match="Q"):
        f.update(1, 1.0, 0.3, Q=Q)
    assert_unchanged(f, mu, P, ids)


@pytest.mark.parametrize("cls", [EKFSLAM, TextbookEKFSLAM])
def test_new_landmark_closer_than_the_minimum_range_is_rejected(cls):
    f = cls(pose_cov=np.eye(3) * 1e-3, **PARAMS)
    f.update(1, 1.0, 0.3)
    mu, P, ids = f.mean, f.cov, f.landmark_ids
    r = 0.5 * cls.MIN_LANDMARK_RANGE
    with pytest.raises(ValueError, match="min_landmark_range"):
        f.update(2, r, 0.1)
    assert_unchanged(f, mu, P, ids)
    near = cls(pose_cov=np.eye(3) * 1e-3, min_landmark_range=0.1 * r, **PARAMS)
    assert near.update(2, r, 0.1).new_landmark                  # the limit is the constructor's to set
    with pytest.raises(ValueError, match="min_landmark_range"):
        cls(min_landmark_range=0.0, **PARAMS)


@pytest.mark.parametrize("cls", [EKFSLAM, TextbookEKFSLAM])
def test_bearing_and_the_same_bearing_plus_a_turn_give_the_same_state(cls):
    """eq. 10's σ_φ = k_φ|φ| is taken at the wrapped φ: −0.3 and −0.3 + 2π are one direction."""
    runs = []
    for turn in (0.0, 2 * np.pi, -4 * np.pi):
        f = cls(pose_cov=np.eye(3) * 1e-3, **{**PARAMS, "sigma_phi_min": 0.0})
        f.update(1, 1.5, -0.3 + turn)                           # a new landmark (eq. 17-20)
        f.predict(0.05, 0.06)
        res = f.update(1, 1.45, -0.32 + turn)                   # a re-observation (eq. 14-15)
        runs.append((f.mean, f.cov, res.S))
    for mean, cov, S in runs[1:]:
        np.testing.assert_allclose(mean, runs[0][0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(cov, runs[0][1], rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(S, runs[0][2], rtol=1e-9)
    assert runs[0][2][1, 1] > 0.05 ** 2 * 0.3 ** 2 * 0.9        # σ_φ from |φ| ≈ 0.3, not from |φ + 2π|


def test_textbook_filter_has_the_same_public_face_and_imports_nothing_from_slam():
    fast, book = EKFSLAM(pose_cov=np.eye(3) * 1e-3, **PARAMS), TextbookEKFSLAM(pose_cov=np.eye(3) * 1e-3, **PARAMS)
    drive([fast, book], seed=4, steps=30, n_landmarks=6)
    assert book.n_landmarks == fast.n_landmarks == 6 and book.landmark_ids == fast.landmark_ids
    assert book.state_dim == fast.state_dim
    for mid in fast.landmark_ids:
        assert book.index(mid) == fast.index(mid)
        np.testing.assert_allclose(book.landmark_cov(mid), fast.landmark_cov(mid), rtol=0, atol=1e-12)
        np.testing.assert_allclose(book.landmarks[mid], fast.landmarks[mid], rtol=0, atol=1e-12)
    res_f, res_b = fast.update(fast.landmark_ids[0], 1.0, 0.2), book.update(book.landmark_ids[0], 1.0, 0.2)
    assert type(res_f) is type(res_b)                               # both return UpdateResult
    assert res_b.accepted and not res_b.new_landmark and res_b.nis == pytest.approx(res_f.nis, rel=1e-9)
    with pytest.raises(KeyError, match="marker 4242"):
        book.index(4242)
    for view in (book.mean, book.cov, book.pose, book.pose_cov, book.landmark_cov(book.landmark_ids[0])):
        view[...] = 99.0                                            # views are copies
    assert not np.any(book.mean == 99.0) and not np.any(book.cov == 99.0)
    imported = {n.module for n in ast.walk(ast.parse(inspect.getsource(textbook))) if isinstance(n, ast.ImportFrom)}
    assert "ekfslam_edu.filter.slam" not in imported and "ekfslam_edu.filter.numerics" not in imported
