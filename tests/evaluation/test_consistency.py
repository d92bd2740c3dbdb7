"""Is EKFSLAM consistent on its own noise model? NEES/NIS over seeded Monte Carlo runs.

The acceptance test of the core issue: on the pure-model simulation (:mod:`ekfslam_edu.evaluation.monte_carlo`),
50 runs of 300 steps, the run-averaged pose NEES lies inside its 95 % χ² band on at least 90 % of the
steps and the averaged NIS likewise. The tests after it show the criterion has teeth (an overconfident
filter and eq. 10 without floors fail it), that the statistics are the textbook ones, and that the
world really is drawn from the filter's own model.
"""

import math

import numpy as np
import pytest
import scipy.stats

from ekfslam_edu import EKFSLAM
from ekfslam_edu.models import measurement, motion
from ekfslam_edu.evaluation import metrics
from ekfslam_edu.evaluation import monte_carlo as mc
from ekfslam_edu.exercises import ExerciseFailed
from ekfslam_edu.exercises import ch07_consistency as ch07
from ekfslam_edu.models.geometry import wrap_angle


@pytest.fixture(scope="module")
def baseline():
    return mc.monte_carlo(n_runs=50, n_steps=300, seed=0)


@pytest.fixture(scope="module")
def small():
    """5 runs of 100 steps: enough for the bookkeeping (some steps without a sighting, NEES inside its band on
    some steps only), far too few for the averages, which the slow tests check on ``baseline``."""
    return mc.monte_carlo(n_runs=5, n_steps=100, seed=0)


# ------------------------------------------------------------------------------- the acceptance test
SEEDS = range(20)
# The averaged NEES is strongly correlated in time (docs/consistency_monte_carlo.md), so a correct filter fails the
# 90 % criterion on some seeds by chance. The claim tested: it passes with probability >= 0.75. Under
# that claim, fewer than 10 passes in 20 seeds has probability 0.4 % (binomial); a filter that passed
# with probability 0.5 or more would show 4 or fewer passes with probability 0.6 %.
MIN_PASSES = int(scipy.stats.binom.ppf(0.01, len(SEEDS), 0.75))          # 10
MAX_PASSES_MISMATCHED = int(scipy.stats.binom.ppf(0.01, len(SEEDS), 0.5)) - 1   # 4


@pytest.mark.slow
def test_acceptance_a_correct_filter_passes_on_most_seeds():
    results = [mc.monte_carlo(n_runs=50, n_steps=300, seed=s) for s in SEEDS]
    passes = sum(r.passed for r in results)
    print(f"\ncorrect filter: consistent on {passes} of {len(SEEDS)} seeds (50 runs x 300 steps each)")
    assert passes >= MIN_PASSES, [r.summary() for r in results if not r.passed]
    # pooled over seeds the averages sit where χ² puts them: 3 per pose, 2 per observation
    assert abs(np.mean([np.mean(r.nees) for r in results]) - 3.0) < 0.15
    assert abs(np.mean([np.nanmean(r.nis) for r in results]) - 2.0) < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("name, filter_kwargs", [
    ("k x 0.3", {"k": 0.3 * mc.WorldConfig().k}),
    ("eq. 10 with floors 0", {"sigma_r_min": 0.0, "sigma_phi_min": 0.0}),
])
def test_mismatched_filters_fail_on_most_seeds(name, filter_kwargs):
    passes = sum(mc.monte_carlo(n_runs=20, n_steps=150, seed=s, filter_kwargs=filter_kwargs).passed for s in SEEDS)
    print(f"\n{name}: consistent on {passes} of {len(SEEDS)} seeds")
    assert passes <= MAX_PASSES_MISMATCHED


def test_the_statistics_are_the_textbook_ones_on_a_small_run(small):
    res = small
    lo, hi = metrics.chi2_bounds(3, 5, 0.95)
    assert res.nees_bounds == pytest.approx((lo, hi))
    assert res.nees.shape == (100,) and res.n_runs == 5
    inside = (res.nees >= lo) & (res.nees <= hi)
    assert 0 < inside.sum() < inside.size                     # so the fraction below can come out wrong
    assert res.nees_fraction == pytest.approx(np.mean(inside))
    assert res.passed == (res.nees_fraction >= 0.9 and res.nis_fraction >= 0.9)


def test_nis_bounds_are_per_step_bounds_of_the_pooled_mean_on_a_small_run(small):
    res = small
    assert (res.nis_count == 0).any() and (res.nis_count > 1).any()
    for t in np.flatnonzero(res.nis_count > 0):
        m = int(res.nis_count[t])
        assert (res.nis_lower[t], res.nis_upper[t]) == pytest.approx(metrics.chi2_bounds(2, m, 0.95))
    assert np.all(np.isnan(res.nis[res.nis_count == 0]))


# Slow (full test command only): the averages' bands, the SLAM targets and the tight NIS band hold for 50 runs
# of 300 steps; a smaller run's averages spread past them. The bookkeeping is checked on ``small`` above.
@pytest.mark.slow
def test_baseline_statistics_are_the_textbook_ones(baseline):
    res = baseline
    print("\n" + res.summary())
    lo, hi = metrics.chi2_bounds(3, 50, 0.95)
    assert res.nees_bounds == pytest.approx((lo, hi))
    assert res.nees.shape == (300,) and res.n_runs == 50
    assert res.nees_fraction == pytest.approx(np.mean((res.nees >= lo) & (res.nees <= hi)))
    assert res.passed == (res.nees_fraction >= 0.9 and res.nis_fraction >= 0.9)
    # the averages themselves sit where χ² puts them: 3 for a pose, 2 per observation
    assert 2.7 < float(np.mean(res.nees)) < 3.3
    assert 1.9 < float(np.nanmean(res.nis)) < 2.1
    # the filter actually did SLAM: many re-observations, one loop closed, better than dead reckoning
    assert res.nis_count.sum() > 5000
    assert res.config.loops > 1.0
    assert np.mean(res.rmse) < np.mean(res.dr_rmse)


@pytest.mark.slow
def test_nis_bounds_are_per_step_bounds_of_the_pooled_mean(baseline):
    res = baseline
    t = int(np.flatnonzero(res.nis_count > 0)[10])
    m = int(res.nis_count[t])
    assert (res.nis_lower[t], res.nis_upper[t]) == pytest.approx(metrics.chi2_bounds(2, m, 0.95))
    assert np.all(np.isnan(res.nis[res.nis_count == 0]))
    # with hundreds of observations per step pooled the band is tight around 2
    assert res.nis_upper[t] - res.nis_lower[t] < 1.5


# ------------------------------------------------------------------------------- the test has teeth
def test_overconfident_odometry_fails_the_nees_test():
    """The filter believes the wheels are 3x better than they are (k scaled by 0.3). 10 runs of 100 steps show
    it: over seeds 0-11 the averaged NEES is 2.9-6.4 times its band's upper end, inside it on at most 5 % of
    the steps."""
    k_true = mc.WorldConfig().k
    res = mc.monte_carlo(n_runs=10, n_steps=100, seed=0, filter_kwargs={"k": 0.3 * k_true})
    assert res.nees_fraction < 0.5, res.summary()
    assert float(np.mean(res.nees)) > res.nees_bounds[1]
    assert not res.passed
    assert res.nees_horizon is not None and res.nees_horizon <= res.window


def test_eq10_without_floors_is_overconfident():
    """Floors 0: σ_φ = k_φ|φ| vanishes straight ahead, the filter trusts those bearings completely."""
    res = mc.monte_carlo(n_runs=20, n_steps=150, seed=0, filter_kwargs={"sigma_r_min": 0.0, "sigma_phi_min": 0.0})
    assert not res.passed, res.summary()
    assert res.nis_fraction < 0.9
    assert float(np.nanmean(res.nis)) > 3.0                 # innovations far larger than the filter expects
    assert float(np.mean(res.nees)) > res.nees_bounds[1]


def test_underconfident_filter_fails_too():
    """The band is two-sided: a filter that inflates its noise (k x 3, Q x 4) is caught below it. 10 runs of
    100 steps show it: over seeds 0-11 the averaged NEES is at most 0.38 of its band's lower end and the NIS
    at most 0.52."""
    cfg = mc.WorldConfig()
    fk = dict(k=3 * cfg.k, sigma_r_min=2 * cfg.sigma_r_min, sigma_phi_min=2 * cfg.sigma_phi_min,
              k_r=2 * cfg.k_r, k_phi=2 * cfg.k_phi)
    res = mc.monte_carlo(n_runs=10, n_steps=100, seed=0, filter_kwargs=fk)
    assert float(np.mean(res.nees)) < res.nees_bounds[0]
    assert float(np.nanmean(res.nis)) < 1.0
    assert not res.passed


# ------------------------------------------------------------------------------- the statistics
def test_nees_of_a_known_gaussian_has_the_chi2_mean_and_band():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    P = 0.01 * (A @ A.T + 0.1 * np.eye(3))          # small enough that no heading wraps
    e = rng.multivariate_normal(np.zeros(3), P, size=4000)
    vals = np.array([metrics.nees(x, P) for x in e])
    assert abs(vals.mean() - 3.0) < 4 * math.sqrt(6.0 / vals.size)
    lo, hi = metrics.chi2_bounds(3, 1, 0.95)
    assert 0.93 < metrics.fraction_inside(vals, lo, hi) < 0.97
    # the batched NEES (one function for one pose or a stack) is the same number
    batched = metrics.pose_nees(e, np.broadcast_to(P, (e.shape[0], 3, 3)), np.zeros_like(e))
    np.testing.assert_allclose(batched, vals, rtol=1e-10)
    np.testing.assert_allclose(metrics.nees(e, np.broadcast_to(P, (e.shape[0], 3, 3))), vals, rtol=1e-10)


def test_single_step_filter_nees_and_nis_match_chi2_means():
    """One predict from a known prior, one sighting, one re-observation: NEES ~ χ²(3), NIS ~ χ²(2).

    The noise is small, so the linearisation is exact to well below the Monte Carlo error.
    """
    rng = np.random.default_rng(2)
    b, k = 0.2, 0.01
    params = dict(wheelbase=b, k=k, k_r=0.01, k_phi=0.01, sigma_r_min=0.005, sigma_phi_min=0.005)
    P0 = np.diag([0.01, 0.02, 0.01]) ** 2
    landmark = np.array([1.5, 0.4])
    ds_l, ds_r = 0.09, 0.11
    n = 1500
    nees, nis = np.empty(n), np.empty(n)
    for j in range(n):
        truth = rng.multivariate_normal(np.zeros(3), P0)
        f = EKFSLAM(np.zeros(3), P0, **params)
        u_true = np.array([ds_l, ds_r]) + rng.normal(size=2) * k * np.array([ds_l, ds_r])
        truth = motion.odometry_step(truth, u_true[0], u_true[1], b)[0]
        f.predict(ds_l, ds_r)
        nees[j] = metrics.nees(metrics.pose_error(f.pose, truth), f.pose_cov)
        for _ in range(2):
            z = measurement.observe(truth, landmark)[0]
            Q = measurement.measurement_noise(z[0], z[1], params["k_r"], params["k_phi"],
                                              params["sigma_r_min"], params["sigma_phi_min"])
            z = z + np.sqrt(np.diag(Q)) * rng.normal(size=2)
            res = f.update(7, z[0], wrap_angle(z[1]))
        nis[j] = res.nis
    assert abs(nees.mean() - 3.0) < 4 * math.sqrt(6.0 / n)
    assert abs(nis.mean() - 2.0) < 4 * math.sqrt(4.0 / n)


def test_chi2_bounds_of_the_average_shrink_like_one_over_sqrt_runs():
    lo1, hi1 = metrics.chi2_bounds(3, 1)
    lo50, hi50 = metrics.chi2_bounds(3, 50)
    assert lo1 == pytest.approx(0.2158, abs=1e-4) and hi1 == pytest.approx(9.3484, abs=1e-4)
    assert lo50 == pytest.approx(2.3597, abs=1e-3) and hi50 == pytest.approx(3.7160, abs=1e-3)
    lo200, hi200 = metrics.chi2_bounds(3, 200)
    assert (hi200 - lo200) == pytest.approx(0.5 * (hi50 - lo50), rel=0.03)


def test_horizon_is_the_first_step_whose_trailing_window_drops_below_90_percent():
    inside = np.ones(200, dtype=bool)
    assert metrics.horizon(inside, window=50) is None
    inside[120:] = False                            # consistency lost at step 121 (1-based)
    # the trailing window ending at step s holds s-120 bad steps; 6 of 50 first drops below 90 %
    assert metrics.horizon(inside, window=50) == 126
    scattered = np.ones(200, dtype=bool)
    scattered[::25] = False                         # 2 of 50 outside everywhere: still consistent
    assert metrics.horizon(scattered, window=50) is None
    with_gaps = np.ones(100)
    with_gaps[::2] = np.nan                         # steps without data are skipped, not counted as bad
    assert metrics.horizon(with_gaps, window=20) is None
    assert metrics.horizon(np.ones(10, dtype=bool), window=50) is None


# ------------------------------------------------------------------------------- the world is the filter's model
def test_vectorised_models_equal_the_package_models():
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-2, 2, 20), rng.uniform(-2, 2, 20), rng.uniform(-np.pi, np.pi, 20)])
    poses[0, 2] = np.pi - 1e-3
    ds_l, ds_r = rng.uniform(-0.1, 0.1, 20), rng.uniform(-0.1, 0.1, 20)
    batch = motion.odometry_step_batch(poses, ds_l, ds_r, 0.2)
    for i in range(20):
        np.testing.assert_allclose(batch[i], motion.odometry_step(poses[i], ds_l[i], ds_r[i], 0.2)[0], atol=1e-12)
    lms = rng.uniform(-3, 3, (5, 2))
    r, phi = measurement.observe_batch(poses, lms)
    s_r, s_phi = measurement.noise_std_batch(r, phi, 0.02, 0.05, 0.01, 0.02)
    for i in range(20):
        for j in range(5):
            z = measurement.observe(poses[i], lms[j])[0]
            assert r[i, j] == pytest.approx(z[0], abs=1e-12)
            assert wrap_angle(phi[i, j] - z[1]) == pytest.approx(0.0, abs=1e-12)
            Q = measurement.measurement_noise(z[0], z[1], 0.02, 0.05, 0.01, 0.02)
            np.testing.assert_allclose([s_r[i, j] ** 2, s_phi[i, j] ** 2], np.diag(Q), rtol=1e-9)


def test_world_truth_is_drawn_from_the_filters_noise_model():
    w = mc.simulate_world(seed=5, n_steps=200, n_runs=30)
    cfg = w.config
    assert w.true_poses.shape == (30, 201, 3) and w.seen.shape == (30, 200, cfg.n_landmarks)
    # true wheel displacements = measured + N(0, diag((kΔs_l)², (kΔs_r)²))
    white = (w.true_controls - w.controls) / (cfg.k * np.abs(w.controls))
    assert abs(white.mean()) < 0.02 and abs(white.std() - 1.0) < 0.02
    # the truth moves by eq. 1 with the true displacements
    j, t = 7, 123
    np.testing.assert_allclose(
        w.true_poses[j, t + 1],
        motion.odometry_step(w.true_poses[j, t], w.true_controls[j, t, 0], w.true_controls[j, t, 1], cfg.wheelbase)[0],
        atol=1e-12)
    # observations: h(truth) + N(0, Q(truth)), only inside range and field of view
    r, phi = measurement.observe_batch(w.true_poses[:, 1:], w.landmarks)
    s_r, s_phi = measurement.noise_std_batch(r, phi, cfg.k_r, cfg.k_phi, cfg.sigma_r_min, cfg.sigma_phi_min)
    nr = (w.z[..., 0] - r)[w.seen] / s_r[w.seen]
    nphi = wrap_angle(w.z[..., 1] - phi)[w.seen] / s_phi[w.seen]
    assert nr.size > 3000
    for x in (nr, nphi):
        assert abs(x.mean()) < 0.05 and abs(x.std() - 1.0) < 0.05
    assert np.all(r[w.seen] <= cfg.max_range) and np.all(np.abs(phi[w.seen]) <= cfg.fov / 2)
    assert np.all(np.isnan(w.z[~w.seen]))
    # the start is drawn from the filter's prior
    e0 = w.true_poses[:, 0] - w.pose0
    assert np.all(np.abs(e0) < 5 * np.sqrt(np.diag(w.P0)))


def test_same_seed_same_world_and_result():
    a = mc.simulate_world(seed=11, n_steps=40, n_runs=3)
    b = mc.simulate_world(seed=11, n_steps=40, n_runs=3)
    np.testing.assert_array_equal(a.true_poses, b.true_poses)
    np.testing.assert_array_equal(a.z, b.z)
    c = mc.simulate_world(seed=12, n_steps=40, n_runs=3)
    assert not np.array_equal(a.true_poses, c.true_poses)
    r1 = mc.run_filter(a, 1)
    r2 = mc.run_filter(b, 1)
    np.testing.assert_array_equal(r1.poses, r2.poses)
    assert r1.nis.size == r1.nis_step.size


def test_bad_configuration_is_rejected():
    with pytest.raises(ValueError, match="n_steps"):
        mc.simulate_world(0, n_steps=0)
    with pytest.raises(ValueError, match="floors"):
        mc.simulate_world(0, n_steps=5, sigma_phi_min=0.0)
    with pytest.raises(ValueError, match="n_runs"):
        mc.simulate_world(0, n_steps=5, n_runs=0)
    with pytest.raises(ValueError, match="window"):
        metrics.horizon(np.ones(5, dtype=bool), window=0)


def test_cli_documented_defaults_are_the_world_config(capsys):
    with pytest.raises(SystemExit) as done:
        mc.cli(["--help"])
    assert done.value.code == 0
    helps = " ".join(capsys.readouterr().out.split())          # argparse wraps the help at the terminal width
    cfg, hard = mc.WorldConfig(), mc.WorldConfig(**mc.HARD_CONFIG)
    assert f"odometry error growth of the world (default {cfg.k:g}; {hard.k:g} with --hard)" in helps
    assert f"steps per run (default {cfg.n_steps}; {hard.n_steps} with --hard)" in helps
    assert f"number of landmarks (default {cfg.n_landmarks};" in helps


def test_cli_prints_fractions_horizon_and_how_to_rerun(capsys):
    code = mc.cli(["--runs", "5", "--steps", "60", "--seed", "3", "--no-progress"])
    out = capsys.readouterr().out
    verdict = "consistent (both >= 90%): " + ("yes" if code == 0 else "NO")
    assert code in (0, 1) and verdict in out                 # the exit status is the printed verdict
    assert "inside on" in out and "horizon" in out
    assert "rerun: python -m ekfslam_edu consistency --runs 5 --steps 60 --seed 3" in out
    assert mc.cli(["--runs", "5", "--steps", "60", "--filter-k-scale", "0.3"]) == 1
    assert "--filter-k-scale 0.3" in capsys.readouterr().out


# ------------------------------------------------------------------------------- notebook 07's exercises
def _good_nees(est, truth, cov):
    return metrics.nees(metrics.pose_error(est, truth), cov)


def test_ch07_pose_nees_check_passes_the_package(capsys):
    ch07.check_pose_nees(_good_nees)
    assert capsys.readouterr().out.startswith("✓")


@pytest.mark.parametrize("wrong, hint", [
    (lambda est, truth, cov: float((est - truth) @ np.linalg.solve(cov, est - truth)), "not wrapped"),
    (lambda est, truth, cov: float(metrics.pose_error(est, truth) @ cov @ metrics.pose_error(est, truth)), "instead of Σ⁻¹"),
    (lambda est, truth, cov: math.sqrt(_good_nees(est, truth, cov)), "Mahalanobis"),
    (lambda est, truth, cov: float(np.sum(metrics.pose_error(est, truth) ** 2 / np.diag(cov))), "diagonal"),
    (lambda est, truth, cov: _good_nees(est, truth, cov) * 1.01, "NEES"),
    (lambda est, truth, cov: 1 / 0, "ZeroDivisionError"),
])
def test_ch07_pose_nees_check_names_typical_mistakes(wrong, hint):
    with pytest.raises(ExerciseFailed, match=hint):
        ch07.check_pose_nees(wrong)


def test_ch07_chi2_bounds_check_passes_the_package(capsys):
    ch07.check_chi2_bounds(lambda *a: metrics.chi2_bounds(*a))
    ch07.check_chi2_bounds(lambda dof, runs, conf: (metrics.chi2_ppf((1 - conf) / 2, dof * runs) / runs,
                                                    metrics.chi2_ppf((1 + conf) / 2, dof * runs) / runs))
    assert capsys.readouterr().out.count("✓") == 2


@pytest.mark.parametrize("wrong, hint", [
    (lambda d, n, c: (metrics.chi2_ppf((1 - c) / 2, d) / n, metrics.chi2_ppf((1 + c) / 2, d) / n), "runs·dof"),
    (lambda d, n, c: (metrics.chi2_ppf((1 - c) / 2, d * n), metrics.chi2_ppf((1 + c) / 2, d * n)), "divide by runs"),
    (lambda d, n, c: (metrics.chi2_ppf((1 - c) / 2, d), metrics.chi2_ppf((1 + c) / 2, d)), "single value"),
    (lambda d, n, c: (metrics.chi2_ppf(1 - c, d * n) / n, metrics.chi2_ppf(c, d * n) / n), "two-sided"),
    (lambda d, n, c: metrics.chi2_bounds(d, n, c)[::-1], "order"),
    (lambda d, n, c: metrics.chi2_bounds(d, n, c)[0], r"return \(lower, upper\)"),
])
def test_ch07_chi2_bounds_check_names_typical_mistakes(wrong, hint):
    with pytest.raises(ExerciseFailed, match=hint):
        ch07.check_chi2_bounds(wrong)


# ------------------------------------------------------------------------------- the known long-run inconsistency
@pytest.mark.slow
def test_long_run_ekf_slam_becomes_overconfident_and_nis_does_not_notice():
    """Bailey et al. 2006, Huang et al. 2008: with large heading uncertainty and many loops the EKF's
    linearisation gains information it does not have; the NEES climbs out of its band for good."""
    res = mc.monte_carlo(n_runs=20, seed=0, **mc.HARD_CONFIG)
    lo, hi = res.nees_bounds
    early, late = res.nees[:150], res.nees[-200:]
    assert np.mean(early) < hi < np.mean(late)
    assert res.nees_horizon is not None and res.nees_horizon > 150
    assert np.mean(late > hi) > 0.8
    # the filter's own heading σ falls behind the actual heading error
    assert np.mean(res.heading_err[-200:]) > 1.3 * np.mean(res.heading_std[-200:])
    # the innovations look fine all along: only the truth reveals the problem
    assert res.nis_fraction >= 0.9
    # with the same world and 20x smaller noise the linearisation is good and the NEES stays in the band
    cfg = mc.WorldConfig(**mc.HARD_CONFIG)
    small = {name: getattr(cfg, name) / 20 for name in ("k", "k_r", "k_phi", "sigma_r_min", "sigma_phi_min")}
    calm = mc.monte_carlo(n_runs=20, seed=0, config=cfg, pose0_std=(5e-5,) * 3, **small)
    assert np.mean(calm.nees[-200:]) < hi
