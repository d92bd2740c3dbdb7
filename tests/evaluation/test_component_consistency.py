"""Honesty by component (evaluation.component_consistency): on samples drawn from the claimed covariance every
statistic is at its honest value within a bound derived from the sample size; the gauge leaves the map's
shape NEES alone while the world-frame NEES grows; an overconfident covariance shows up."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ekfslam_edu.evaluation import component_consistency as cc
from ekfslam_edu.evaluation import metrics
from ekfslam_edu.evaluation.summary import well_conditioned

TRIALS = 400
N = 8


def _map(rng, gauge=True):
    """A 4 × 6 m map of N landmarks and a joint covariance with a large gauge part (drift of the whole map:
    0.3 m in x and y, 3° about a point off the map; ``gauge=False``: none) on top of 3-8 cm of correlated
    shape error."""
    m = rng.uniform([0.0, 0.0], [4.0, 6.0], size=(N, 2))
    A = rng.normal(scale=0.03, size=(2 * N, 2 * N))
    shape = A @ A.T / (2 * N) + np.diag(rng.uniform(0.03, 0.08, 2 * N) ** 2)
    pivot = np.array([-1.0, 2.0])
    G = np.zeros((2 * N, 3))
    G[0::2, 0] = G[1::2, 1] = 1.0
    G[0::2, 2], G[1::2, 2] = -(m[:, 1] - pivot[1]), m[:, 0] - pivot[0]
    drift = G @ np.diag([0.3, 0.3, math.radians(3.0)]) ** 2 @ G.T
    return m, shape + drift if gauge else shape


def _rotation(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _mean_bounds(dof, runs):
    """Two-sided 99.9 % bounds on the mean over ``runs`` of χ²(dof)/dof values."""
    lo, hi = metrics.chi2_bounds(dof, runs, 0.999)
    return lo / dof, hi / dof


def _draws(scale=1.0, seed=1):
    """(shape NEES per dof, pairs inside 3σ) of TRIALS estimates drawn from cov, judged against scale · cov."""
    rng = np.random.default_rng(seed)
    m, P = _map(rng)
    L = np.linalg.cholesky(P)
    shape, pairs = [], []
    for _ in range(TRIALS):
        est = m + (L @ rng.standard_normal(2 * N)).reshape(N, 2)
        value, dof = cc.shape_nees(est, m, scale * P)
        shape.append(value)
        pairs.append(np.mean(cc.pair_nees(est, m, scale * P) <= cc.PAIR_THRESHOLD))
    return np.array(shape), np.array(pairs), dof


def test_gauge_basis_and_its_complement_are_orthonormal_and_orthogonal():
    m, _ = _map(np.random.default_rng(0))
    G, U = cc.gauge_basis(m), cc.shape_complement(m)
    assert U.shape == (2 * N, 2 * N - 3)
    np.testing.assert_allclose(U.T @ U, np.eye(2 * N - 3), atol=1e-12)
    np.testing.assert_allclose(U.T @ G, 0.0, atol=1e-12)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_an_honest_map_has_shape_nees_one_and_pairs_at_98_9_percent(seed):
    shape, pairs, dof = _draws(seed=seed)
    assert dof == 2 * N - 3
    lo, hi = _mean_bounds(dof, TRIALS)
    assert lo <= shape.mean() <= hi
    # a trial's pairs are correlated: their share's variance is at most p(1 - p), so 4 of its σ over TRIALS
    p = cc.PAIR_EXPECTED
    assert abs(pairs.mean() - p) <= 4 * math.sqrt(p * (1 - p) / TRIALS)


def test_an_overconfident_map_shows_up_in_shape_and_pairs():
    shape, pairs, dof = _draws(scale=0.25)           # the claim: σ half the truth's
    lo, hi = _mean_bounds(dof, TRIALS)
    assert shape.mean() > 3 * hi
    p = cc.PAIR_EXPECTED
    assert pairs.mean() < p - 8 * math.sqrt(p * (1 - p) / TRIALS)


def test_the_gauge_leaves_the_shape_nees_unchanged_while_the_world_frame_nees_grows():
    rng = np.random.default_rng(4)
    m, P = _map(rng, gauge=False)          # a covariance that does not cover the drift below
    est = m + (np.linalg.cholesky(P) @ rng.standard_normal(2 * N)).reshape(N, 2)
    before, _ = cc.shape_nees(est, m, P)
    R, t = _rotation(math.radians(6.8)), np.array([0.53, -0.2])
    moved_truth = m @ R.T + t                          # the whole map drifted: the filter's frame moved
    after, _ = cc.shape_nees(est, moved_truth, P)
    assert after == pytest.approx(before, rel=1e-9)
    # the world-frame landmark NEES (each landmark against its own 2 × 2 block) grows
    blocks = np.stack([P[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(N)])
    world = lambda truth: metrics.nees(est - truth, blocks).mean()  # noqa: E731
    assert world(moved_truth) > 5 * world(m)
    # the estimate moved instead, its covariance with it: the same shape NEES
    big_R = np.kron(np.eye(N), R)
    moved_est, moved_P = est @ R.T + t, big_R @ P @ big_R.T
    assert cc.shape_nees(moved_est, m @ R.T + t, moved_P)[0] == pytest.approx(before, rel=1e-9)
    assert cc.pair_nees(moved_est, m @ R.T + t, moved_P) == pytest.approx(cc.pair_nees(est, m, P), rel=1e-9)


def _trajectory(rng, K=2000, scale=1.0):
    """K true poses, covariances and estimates drawn from them (heading σ 1-10°, position σ 2-20 cm)."""
    truth = np.column_stack([rng.uniform(0, 4, K), rng.uniform(0, 6, K), rng.uniform(-math.pi, math.pi, K)])
    covs = np.empty((K, 3, 3))
    for k in range(K):
        A = rng.normal(size=(3, 3)) * [0.1, 0.1, math.radians(4)]
        covs[k] = A.T @ A + np.diag([0.02, 0.02, math.radians(1)]) ** 2
    est = truth + np.einsum("kij,kj->ki", np.linalg.cholesky(covs), rng.standard_normal((K, 3)))
    return est, scale * covs, truth


@pytest.mark.parametrize("seed", [5, 6])
def test_an_honest_trajectory_has_heading_nees_one_and_position_nees_two(seed):
    est, covs, truth = _trajectory(np.random.default_rng(seed))
    s = cc.summarize_components(poses=est, pose_covs=covs, truth=truth)
    K = len(est)
    lo, hi = _mean_bounds(1, K)
    assert lo <= s["heading_nees_mean"] <= hi
    lo, hi = _mean_bounds(2, K)
    assert 2 * lo <= s["position_nees_mean"] <= 2 * hi
    assert s["heading_vacuous_fraction"] == 0.0


def test_an_overconfident_heading_shows_up_and_a_vacuous_one_is_counted():
    est, covs, truth = _trajectory(np.random.default_rng(7))
    K = len(est)
    sharp = covs.copy()
    sharp[:, 2, :] *= 0.5                            # σ_θ halved, the position block as it was
    sharp[:, :, 2] *= 0.5
    s = cc.summarize_components(poses=est, pose_covs=sharp, truth=truth)
    assert s["heading_nees_mean"] > 3 * _mean_bounds(1, K)[1]
    assert 2 * _mean_bounds(2, K)[0] <= s["position_nees_mean"] <= 2 * _mean_bounds(2, K)[1]
    wide = covs.copy()
    wide[: K // 4, 2, 2] = math.radians(61.0) ** 2         # 3σ = 183° on a quarter of the samples
    wide[: K // 4, 2, :2] = wide[: K // 4, :2, 2] = 0.0
    assert cc.summarize_components(poses=est, pose_covs=wide, truth=truth)["heading_vacuous_fraction"] == 0.25


def test_undefined_numbers_are_null_with_a_reason_and_json_is_strict():
    s = cc.summarize_components(landmarks=np.zeros((1, 2)), true_landmarks=np.zeros((1, 2)),
                                landmark_cov=np.eye(2))
    assert all(s[k] is None for k in cc.KEYS)
    assert set(s["components_undefined"]) == set(cc.KEYS)
    assert "at least 2" in s["components_undefined"]["map_shape_nees_per_dof"]
    json.dumps(s, allow_nan=False)
    same = cc.summarize_components(poses=np.zeros((2, 3)), pose_covs=np.zeros((2, 3, 3)), truth=np.zeros((2, 3)),
                                   landmarks=np.ones((2, 2)), true_landmarks=np.ones((2, 2)),
                                   landmark_cov=np.eye(4))
    assert same["heading_vacuous_fraction"] == 0.0 and same["heading_nees_mean"] is None
    assert "coincide" in same["components_undefined"]["map_shape_nees_per_dof"]


def test_bad_shapes_and_non_finite_input_name_the_field():
    with pytest.raises(ValueError, match="cov must be the joint"):
        cc.shape_nees(np.zeros((3, 2)), np.zeros((3, 2)), np.eye(4))
    with pytest.raises(ValueError, match="landmarks contains NaN"):
        cc.pair_nees(np.full((2, 2), np.nan), np.zeros((2, 2)), np.eye(4))
    with pytest.raises(ValueError, match="pose_covs must have shape"):
        cc.heading_nees(np.zeros((2, 3)), np.zeros((3, 3, 3)), np.zeros((2, 3)))


def test_well_conditioned_agrees_with_eigvalsh_on_every_kind_of_covariance():
    """The closed-form screen of :func:`summary.well_conditioned` gives eigvalsh's answer on well and badly
    conditioned, singular, zero, indefinite and negative definite 3×3 covariances, near the 1e-9 boundary too."""
    rng = np.random.default_rng(7)
    Q = np.linalg.qr(rng.normal(size=(3000, 3, 3)))[0]
    lam = 10.0 ** rng.uniform(-14, 2, size=(3000, 3))
    lam[:500, 0] = lam[:500, 2] * 10.0 ** rng.uniform(-9.3, -8.7, 500)       # around the boundary
    lam[500:600, 0] = 0.0                                                    # singular
    lam[600:700, 0] *= -1.0                                                  # indefinite
    lam[700:800] *= -1.0                                                     # negative definite
    covs = np.einsum("nij,nj,nkj->nik", Q, lam, Q)
    covs[800:850] = 0.0                                                      # the exactly known start
    covs[850:900] = np.diag([1e-2, 1e-2, 0.0])                               # heading exactly known
    eig = np.linalg.eigvalsh(covs)
    expected = eig[:, 0] > 1e-9 * np.maximum(eig[:, -1], 1e-300)
    got = well_conditioned(covs)
    assert got.dtype == bool and 0 < expected.sum() < expected.size
    np.testing.assert_array_equal(got, expected)
    assert well_conditioned(np.zeros((0, 3, 3))).shape == (0,)
