"""The χ² distribution, written once: the gate of the filter, of data association and of the consistency tests.

A correct innovation's normalised square (NIS, Mahalanobis distance) is χ²-distributed, so every gate
and every consistency bound is a χ² quantile. It lives here, in the lowest layer of math, because the
filter (its innovation gate) is the lowest layer that needs it, and association and evaluation use it too.
``χ²(k)`` is the gamma distribution of shape ``k/2`` and scale 2, so its distribution function is the
regularised incomplete gamma function ``P(k/2, x/2)``: evaluated by its series below ``x/2 < k/2 + 1`` and
by its continued fraction above (Numerical Recipes, 6.2), and inverted by Newton's method on ``log P`` or
``log(1 − P)``, whichever is the smaller tail. Plain floats, so no command pays SciPy's import (about
0.25 s); tests/models/test_chi2.py checks both against ``scipy.stats.chi2`` to 1e-12.
"""

from __future__ import annotations

import math
from statistics import NormalDist

_EPS = 1e-17
_TINY = 1e-300


def _check(probability: float, dof: float) -> None:
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must lie in (0, 1), got {probability}")
    if not dof > 0:
        raise ValueError(f"dof must be > 0, got {dof}")


def _log_tails(a: float, x: float) -> tuple[float, float]:
    """``(log P(a, x), log Q(a, x))`` of the regularised incomplete gamma function, ``x > 0``."""
    log_front = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:                                   # the series of P
        term = total = 1.0 / a
        n = a
        while True:
            n += 1.0
            term *= x / n
            total += term
            if term < total * _EPS:
                break
        log_p = log_front + math.log(total)
        return log_p, math.log1p(-math.exp(log_p)) if log_p < -1e-300 else -math.inf
    b = x + 1.0 - a                                   # the continued fraction of Q (modified Lentz)
    c, d = 1.0 / _TINY, 1.0 / b
    h, i = d, 0
    while True:
        i += 1
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = _TINY if abs(d) < _TINY else d
        c = b + an / c
        c = _TINY if abs(c) < _TINY else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS or i > 10000:
            break
    log_q = log_front + math.log(h)
    return math.log1p(-math.exp(log_q)), log_q


def chi2_cdf(x: float, dof: float) -> float:
    """``P(X ≤ x)`` for ``X ~ χ²(dof)`` (``scipy.stats.chi2.cdf``); ``dof`` must be > 0."""
    if not dof > 0:
        raise ValueError(f"dof must be > 0, got {dof}")
    if math.isnan(x):
        return math.nan
    if x <= 0:
        return 0.0
    if math.isinf(x):
        return 1.0
    return math.exp(_log_tails(0.5 * dof, 0.5 * x)[0])


def chi2_ppf(probability: float, dof: float) -> float:
    """The χ²(``dof``) quantile at ``probability``: a correct innovation stays below it that often.

    ``probability`` must lie in (0, 1) and ``dof`` be > 0 (else a ``ValueError`` naming it).
    """
    _check(probability, dof)
    a = 0.5 * dof
    upper = probability > 0.5                         # solve on the smaller tail, in logs
    target = math.log1p(-probability) if upper else math.log(probability)
    z = NormalDist().inv_cdf(probability)             # Wilson–Hilferty's start, for the gamma's x = χ²/2
    x = a * max(1.0 - 1.0 / (9.0 * a) + z * math.sqrt(1.0 / (9.0 * a)), 1e-3) ** 3
    if not upper and z < 0:                           # deep in the lower tail: P ≈ x^a / Γ(a + 1)
        x = min(x, math.exp((target + math.lgamma(a + 1.0)) / a))
    lo, hi = 0.0, math.inf
    for _ in range(200):
        log_p, log_q = _log_tails(a, x)
        f = (log_q if upper else log_p) - target
        if (f > 0) != upper:                          # x too large for the lower tail, too small for the upper
            hi = x
        else:
            lo = x
        log_density = (a - 1.0) * math.log(x) - x - math.lgamma(a)
        # d log P / dx = density / P, d log Q / dx = −density / Q
        slope = math.exp(log_density - (log_q if upper else log_p)) * (-1.0 if upper else 1.0)
        step = f / slope if slope != 0 else math.inf
        new = x - step
        if not (lo < new < hi) or not math.isfinite(new):
            new = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * x
        if abs(new - x) <= 1e-16 * x:
            x = new
            break
        x = new
    return 2.0 * x
