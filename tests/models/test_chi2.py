"""models/chi2: the χ² distribution function and quantile on plain floats, against scipy.stats.chi2."""

from __future__ import annotations

import math

import pytest

from ekfslam_edu.models import chi2

stats = pytest.importorskip("scipy.stats")

DOFS = (0.5, 1, 2, 3, 4, 6, 10, 20, 50, 300, 3000)
PROBABILITIES = (1e-12, 1e-6, 0.001, 0.025, 0.3, 0.5, 0.95, 0.975, 0.99, 0.999, 1 - 1e-6, 1 - 1e-12)


@pytest.mark.parametrize("dof", DOFS)
def test_the_quantile_is_scipys(dof):
    for p in PROBABILITIES:
        assert chi2.chi2_ppf(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-12), (p, dof)


@pytest.mark.parametrize("dof", DOFS)
def test_the_distribution_function_is_scipys_and_inverts_the_quantile(dof):
    for x in (1e-6, 0.1, 1.0, 2.0, 9.0, 100.0, 5000.0):
        assert chi2.chi2_cdf(x, dof) == pytest.approx(stats.chi2.cdf(x, dof), rel=1e-12, abs=1e-300), (x, dof)
    for p in PROBABILITIES[1:-1]:
        assert chi2.chi2_cdf(chi2.chi2_ppf(p, dof), dof) == pytest.approx(p, rel=1e-11)


def test_two_degrees_of_freedom_has_its_closed_form():
    for p in (0.5, 0.99, 0.999):
        assert chi2.chi2_ppf(p, 2) == pytest.approx(-2.0 * math.log1p(-p), rel=1e-14)


def test_edges_and_bad_arguments():
    assert chi2.chi2_cdf(0.0, 3) == 0.0 and chi2.chi2_cdf(-1.0, 3) == 0.0 and chi2.chi2_cdf(float("inf"), 3) == 1.0
    for p in (0.0, 1.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="probability"):
            chi2.chi2_ppf(p, 2)
    for dof in (0, -1, float("nan")):
        with pytest.raises(ValueError, match="dof"):
            chi2.chi2_ppf(0.5, dof)
        with pytest.raises(ValueError, match="dof"):
            chi2.chi2_cdf(1.0, dof)
