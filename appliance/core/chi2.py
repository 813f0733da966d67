"""Chi-square quantiles from the regularised incomplete gamma function (series and continued
fraction, Numerical Recipes 6.2), so that the appliance and its screen need no scipy: the
evaluation's NEES band and the screen's NIS band."""

from __future__ import annotations

import math


def gamma_p(a: float, x: float) -> float:
    """The regularised lower incomplete gamma function P(a, x)."""
    if x <= 0:
        return 0.0
    if x < a + 1:  # the series
        term = total = 1.0 / a
        n = a
        for _ in range(1000):
            n += 1
            term *= x / n
            total += term
            if abs(term) < abs(total) * 1e-15:
                break
        return total * math.exp(-x + a * math.log(x) - math.lgamma(a))
    # the continued fraction for Q = 1 - P (modified Lentz)
    tiny = 1e-300
    b = x + 1 - a
    c, d = 1 / tiny, 1 / b
    h = d
    for i in range(1, 1000):
        an = -i * (i - a)
        b += 2
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1 / d
        delta = d * c
        h *= delta
        if abs(delta - 1) < 1e-15:
            break
    return 1.0 - math.exp(-x + a * math.log(x) - math.lgamma(a)) * h


def chi2_ppf(q: float, dof: int) -> float:
    """The q-quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    if not 0 < q < 1:
        raise ValueError(f"a quantile needs 0 < q < 1, got {q}")
    lo, hi = 0.0, max(1.0, dof + 20 * math.sqrt(2 * dof))
    while gamma_p(dof / 2, hi / 2) < q:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if gamma_p(dof / 2, mid / 2) < q:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
