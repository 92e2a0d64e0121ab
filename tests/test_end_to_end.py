"""End-to-end cost: what a command imports, and the pieces that replace heavy imports stay exact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.estimator.common import bounded_scalar_minimum


def test_bounded_scalar_minimum_is_scipys_bounded_search_to_the_bit():
    """Brent's bounded search gives scipy's ``minimize_scalar(method="bounded")`` result exactly,
    on rough functions (kinks, several minima, flat parts) and tolerances from 1e-9 to 1e-5."""
    from scipy.optimize import minimize_scalar

    rng = np.random.default_rng(0)
    for k in range(600):
        c = rng.normal(size=6)

        def f(x: float, c: np.ndarray = c) -> float:
            return float(c[0] * np.sin(3 * c[1] * x) + c[2] * x * x + c[3] * abs(x - c[4]) + c[5] * x**3)

        lo = float(rng.uniform(-2, 0))
        hi = lo + float(rng.uniform(1e-4, 3))
        tol = (1e-6, 1e-5, 1e-9)[k % 3]
        ref = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": tol})
        assert bounded_scalar_minimum(f, lo, hi, xatol=tol) == (float(ref.x), float(ref.fun)), k
    # A flat function and a degenerate interval, where the steps fall back to tol1.
    assert bounded_scalar_minimum(lambda x: 1.0, 0.0, 1.0) == (float(minimize_scalar(
        lambda x: 1.0, bounds=(0.0, 1.0), method="bounded").x), 1.0)
    assert bounded_scalar_minimum(lambda x: (x - 2.0) ** 2, 2.0, 2.0)[0] == 2.0


def test_bounded_scalar_minimum_refuses_bad_bounds():
    with pytest.raises(ValueError):
        bounded_scalar_minimum(math.sin, 1.0, 0.0)
    with pytest.raises(ValueError):
        bounded_scalar_minimum(math.sin, 0.0, math.inf)
