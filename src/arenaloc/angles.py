"""Angles wrapped to (-pi, pi], the package's one convention (arrays; the compiled filter's scalar
form is :func:`arenaloc.estimator.rules.wrap_angle`, the same rule).

An angle already in range is returned as it is, bit for bit, so that wrapping a yaw twice, or a
yaw the filter kept in range, changes nothing; outside, ``pi - mod(pi - a, 2 pi)`` (numpy's
``mod`` takes the divisor's sign, so the result is in (-pi, pi]).
"""

from __future__ import annotations

import numpy as np

__all__ = ["wrap_deg", "wrap_rad"]


def wrap_rad(a: np.ndarray | float) -> np.ndarray:
    """Angles in radians wrapped to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore"):  # inf and NaN stay NaN
        w = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
        # Just above pi, mod rounds up to 2 pi and gives -pi: that is pi.
        return np.where((a > -np.pi) & (a <= np.pi), a, np.where(w == -np.pi, np.pi, w))


def wrap_deg(a: np.ndarray | float) -> np.ndarray:
    """Angles in degrees wrapped to (-180, 180]."""
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore"):
        w = 180.0 - np.mod(180.0 - a, 360.0)
        return np.where((a > -180.0) & (a <= 180.0), a, np.where(w == -180.0, 180.0, w))
