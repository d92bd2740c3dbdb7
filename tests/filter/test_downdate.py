"""The update's Σ pass, ``Σ ← Σ − W Wᵀ``: exactly symmetric, plain numpy's result, whatever the BLAS threads."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ekfslam_edu import EKFSLAM
from ekfslam_edu.filter import numerics
from ekfslam_edu.models import measurement

PARAMS = dict(wheelbase=0.3, k=0.05, k_r=0.02, k_phi=0.05, sigma_r_min=0.01, sigma_phi_min=0.01)


def plain_downdate(P, W):
    """The two rank-1 updates written with numpy's elementwise operations."""
    w0, w1 = W[:, 0], W[:, 1]
    return (P - np.multiply.outer(w0, w0)) - np.multiply.outer(w1, w1)


@pytest.mark.parametrize("n, ld", [(3, 3), (5, 13), (64, 64), (257, 300), (403, 403), (1003, 1010)])
def test_downdate_gives_plain_numpy_bits_and_leaves_the_padding_zero(n, ld):
    rng = np.random.default_rng(n)
    A = rng.standard_normal((n, n))
    S = A @ A.T
    S = 0.5 * (S + S.T)
    P = np.zeros((ld, ld))
    P[:n, :n] = S
    W = rng.standard_normal((n, 2))
    numerics.symmetric_downdate(P, W, n)
    np.testing.assert_array_equal(P[:n, :n], plain_downdate(S, W))     # bit for bit, so symmetric too
    assert (P[:n, :n] == P[:n, :n].T).all()
    assert not P[n:].any() and not P[:, n:].any()


def test_downdate_refuses_a_layout_blas_would_update_in_a_copy():
    W = np.ones((5, 2))
    for P in (np.zeros((8, 10))[:, :8], np.zeros((8, 8), order="F"), np.zeros((4, 4)), np.zeros((8, 8), np.float32)):
        with pytest.raises(ValueError, match="C-contiguous"):
            numerics.symmetric_downdate(P, W, 5)


def seeded_run(n_landmarks=60, updates=150, seed=7, joseph=False, check=None):
    """A filter grown from ``capacity=1`` (so Σ is re-laid and its store doubled many times), then
    ``updates`` predict + update steps of random known landmarks, one landmark removed and one added midway.
    ``check(f, cov_before, mean_before, result, r, phi)`` is called after every update."""
    rng = np.random.default_rng(seed)
    f = EKFSLAM(pose_cov=np.diag([1e-4, 1e-4, 1e-5]), joseph=joseph, capacity=1, **PARAMS)
    for mid in range(n_landmarks):
        f.update(mid, rng.uniform(0.5, 5.0), rng.uniform(-np.pi, np.pi))
    for step in range(updates):
        if step == updates // 2:
            f.remove_landmark(3)
            f.update(10_000, 2.0, 0.3)
        f.predict(rng.normal(0.02, 0.01), rng.normal(0.02, 0.01))
        mid = f.landmark_ids[int(rng.integers(f.n_landmarks))]
        before, mean = f.cov, f.mean
        i = f.index(mid)
        z, _ = measurement.observe(mean[:3], mean[i:i + 2])
        r, phi = z[0] + rng.normal(0, 0.02), z[1] + rng.normal(0, 0.02)
        res = f.update(mid, r, phi)
        if check is not None:
            check(f, before, mean, res, r, phi)
    return f


def fingerprint(n_landmarks=250, updates=20) -> str:
    """sha256 of Σ and μ after :func:`seeded_run`, standard and Joseph form, at a size where BLAS threads,
    and of the downdate alone on random matrices (built without BLAS: ``A @ A.T`` is thread-dependent).
    The state's size (3 + 2 × 250) is what makes BLAS thread; 20 updates (5 in Joseph form) pass through
    every step of the update and the removal midway, as 100 did."""
    h = hashlib.sha256()
    for n in (101, 403, 1003):
        rng = np.random.default_rng(n)
        A = rng.standard_normal((n, n))
        P = A + A.T
        numerics.symmetric_downdate(P, rng.standard_normal((n, 2)), n)
        h.update(P.tobytes())
    for joseph, steps in ((False, updates), (True, updates // 4)):      # the Joseph form's passes cost more
        f = seeded_run(n_landmarks, steps, joseph=joseph)
        h.update(f.cov.tobytes())
        h.update(f.mean.tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("joseph", [False, True])
def test_seeded_updates_keep_cov_exactly_symmetric_and_equal_to_plain_numpy(joseph):
    def check(f, P, mean, res, r, phi):
        n, i = P.shape[0], f.index(res.marker_id)
        _, H_nu = measurement.observe(mean[:3], mean[i:i + 2])
        H = np.zeros((2, n))
        H[:, [0, 1, 2, i, i + 1]] = H_nu                              # H_t = H_ν F_i (eq. 14)
        S = H @ P @ H.T + f.noise(r, phi)
        K = P @ H.T @ np.linalg.inv(S)
        cov = f.cov
        assert (cov == cov.T).all(), "Σ must stay exactly symmetric"
        np.testing.assert_allclose(cov, P - K @ S @ K.T, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.S, S, rtol=0, atol=1e-12)

    f = seeded_run(joseph=joseph, check=check)
    assert f.n_landmarks == 60


def test_filter_outputs_are_the_same_bits_with_one_blas_thread_or_two():
    code = f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import test_downdate as t; " \
           "print(t.fingerprint())"
    outputs = set()
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        outputs.add(done.stdout.strip())
    assert len(outputs) == 1, f"Σ and μ differ between 1 and 2 BLAS threads: {outputs}"


def test_rows_are_a_little_longer_than_the_state_and_an_odd_number_of_cache_lines():
    lengths = [numerics.row_length(n) for n in range(1, 5000)]
    assert all(n + 8 <= ld <= n + max(8, n // 16) + 16 for n, ld in enumerate(lengths, start=1))
    assert all(ld % 8 == 0 and (ld // 8) % 2 == 1 for ld in lengths)      # never 1024 doubles (8 kB) apart
    assert lengths == sorted(lengths)                                     # so a store sized for the capacity fits
