"""The fast pieces of chapter 08's noise fit are the slow ones they replaced: same objective, same optimiser."""

import math

import numpy as np
import pytest
from scipy import optimize

from ekfslam_edu.evaluation import mrclam_fit


def _residuals(seed, n=600, zeros=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 1.5, n)
    x[:zeros] = 0.0                                   # bearings of exactly 0 sit on the floor
    e = rng.normal(0, np.maximum(0.03 * x, 0.01)) + (rng.random(n) < 0.01) * 0.2
    return x, e


@pytest.mark.parametrize("seed,zeros", [(1, 0), (2, 5)])
def test_floor_model_nll_is_the_elementwise_nll(seed, zeros):
    x, e = _residuals(seed, zeros=zeros)
    fast = mrclam_fit._FloorModelNll(x, e)
    for k, s in ((0.03, 0.01), (0.3, 0.001), (1e-4, 0.05), (0.03, 1e-6), (5.0, 0.2)):
        slow = mrclam_fit._nll(np.maximum(k * x, s), e)
        assert fast(np.log([k, s])) == pytest.approx(slow, rel=1e-12, abs=1e-9), (k, s)


def _rosenbrock(p):
    return (1 - p[0]) ** 2 + 100 * (p[1] - p[0] ** 2) ** 2


def _kinked(p):                                       # non-smooth, with steps
    return max(abs(p[0] - 0.3), 2 * abs(p[1] + 0.1)) + 0.1 * math.floor(4 * abs(p[0]))


def _terraces(p):                                     # plateaus: every comparison meets ties
    return math.floor(8 * abs(p[0] - 0.3)) + math.floor(8 * abs(p[1] + 0.1)) + 0.01 * math.floor(3 * p[0])


def _staircase(p):
    return math.floor(2 * abs(p[0])) + math.floor(2 * abs(p[1]))


def _recorded(f):
    calls = []

    def g(p):
        calls.append((float(p[0]), float(p[1])))
        return f(p)
    return g, calls


def _cases():
    x, e = _residuals(10)
    nll = mrclam_fit._FloorModelNll(x, e)
    return [(nll, np.log([0.03, 0.005]), 1e-6, 1e-9), (nll, np.log([0.003, 0.02]), 1e-6, 1e-9),
            (_rosenbrock, [-1.2, 1.0], 1e-8, 1e-10), (_rosenbrock, [0.0, 0.0], 1e-4, 1e-4),
            (_kinked, [2.0, -3.0], 1e-6, 1e-9), (_kinked, [0.0, 0.5], 1e-6, 1e-9),
            (_terraces, [2.0, -3.0], 1e-6, 1e-9), (_terraces, [0.0, 0.5], 1e-6, 1e-9),
            (_terraces, [-1.0, 1.0], 1e-6, 1e-9), (_staircase, [3.0, -4.0], 1e-6, 1e-9)]


@pytest.mark.parametrize("case", range(10))
def test_nelder_mead_2d_takes_scipys_steps(case):
    """Every point evaluated, in order, and the vertex returned: bit for bit SciPy's (ties included)."""
    f, x0, xatol, fatol = _cases()[case]
    g, ref_calls = _recorded(f)
    ref = optimize.minimize(g, x0, method="Nelder-Mead", options={"xatol": xatol, "fatol": fatol, "maxiter": 4000})
    g, calls = _recorded(f)
    got, fun = mrclam_fit._nelder_mead_2d(g, x0, xatol=xatol, fatol=fatol, maxiter=4000)
    assert calls == ref_calls
    assert list(got) == list(ref.x) and fun == ref.fun


def test_nelder_mead_2d_stops_at_maxiter_like_scipy():
    ref = optimize.minimize(_rosenbrock, [-1.2, 1.0], method="Nelder-Mead",
                            options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 25})
    got, fun = mrclam_fit._nelder_mead_2d(_rosenbrock, [-1.2, 1.0], xatol=1e-12, fatol=1e-14, maxiter=25)
    assert ref.nit == 25 and list(got) == list(ref.x) and fun == ref.fun
