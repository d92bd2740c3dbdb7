"""The fast objective of chapter 08's noise fit is the element-wise one it replaced."""

import numpy as np
import pytest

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
